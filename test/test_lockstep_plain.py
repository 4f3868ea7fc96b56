"""The lockstep run's fast paths change no result: a run with every one of them swapped for
its plain form (the runtime's publish(), the input checks' field walk, the attribute walk for
a message's scalars, a header per message, every topic taken apart, _fmt_cell per CSV cell,
the plant's first RK4 slope computed afresh each tick rather than taken from its publish,
scipy.linalg.expm itself in the discretisation, numpy.linalg.inv itself in the filter) writes
the same timeseries.csv and the same metrics as the run as it is."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from vshp_ros import messages as m
from vshp_ros import results
from vshp_ros.config import resolve
from vshp_ros.control import discretise, kalman
from vshp_ros.msg_scalars import scalars_plain
from vshp_ros.nodes import base
from vshp_ros.nodes import base as topics
from vshp_ros.nodes.input_checks import check_message
from vshp_ros.nodes.plant_simulator import PlantSimulator
from vshp_ros.nodes.registry import create_nodes
from vshp_ros.orchestrator import hard_limits
from vshp_ros.transport.inproc import LockstepRuntime

SECONDS = 3.0
TIMING = ("mpc_solve_ms",)  # wall-clock figures: differ between any two runs


class _EveryTopicButClock:
    def __contains__(self, topic: str) -> bool:
        return topic != topics.CLOCK


def _plain_run(self, n_ticks, progress=None):
    """LockstepRuntime.run as it was written first: publish() per message."""
    for k in range(n_ticks + 1):
        t = k * self.tick_s
        for node in self.nodes:
            if k % node.period_ticks == 0:
                for topic, out in node.tick(t).items():
                    for msg in out if isinstance(out, list) else (out,):
                        self.publish(topic, msg)


def _run(path):
    scenario, cfg = resolve("load-step-1pct")
    nodes = create_nodes(cfg, scenario)
    produced = {p.topic for n in nodes for p in n.outputs}
    stream = results.ResultStream(hard_limits(cfg, nodes), produced, path)
    LockstepRuntime(nodes, nodes[0].tick_s, stream).run(int(round(SECONDS / nodes[0].tick_s)))
    metrics = stream.metrics()
    metrics.pop("mpc", None)  # its solve and step times are wall clock
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    drop = [i for i, c in enumerate(rows[0]) if c in TIMING]
    return [[v for i, v in enumerate(r) if i not in drop] for r in rows], metrics, stream.mpc_steps


@pytest.fixture
def plain(monkeypatch):
    monkeypatch.setattr(LockstepRuntime, "run", _plain_run)
    monkeypatch.setattr(base, "message_check", lambda cls, limits: lambda msg: check_message(msg, limits))
    monkeypatch.setattr(results, "_scalars", scalars_plain)
    monkeypatch.setattr(results, "_RESULT_TOPIC_SET", _EveryTopicButClock())
    monkeypatch.setattr(results, "_cells", lambda row: [results._fmt_cell(v) for v in row])
    monkeypatch.setattr(m, "_header_at", m.header)
    monkeypatch.setattr(PlantSimulator, "_first_slope", lambda self: None)
    monkeypatch.setattr(discretise, "expm_dense", discretise.expm)
    monkeypatch.setattr(kalman, "inverse", np.linalg.inv)
    m._maker.cache_clear()  # the makers take the header function when they are generated
    yield
    m._maker.cache_clear()


def test_the_fast_paths_give_the_plain_paths_results(tmp_path, request):
    fast_rows, fast_metrics, mpc_steps = _run(tmp_path / "fast.csv")
    request.getfixturevalue("plain")
    plain_rows, plain_metrics, _ = _run(tmp_path / "plain.csv")
    assert len(fast_rows) == int(SECONDS / 0.01) + 2 and mpc_steps > 0  # header, every tick; the MPC ran
    assert fast_rows == plain_rows
    assert fast_metrics == plain_metrics

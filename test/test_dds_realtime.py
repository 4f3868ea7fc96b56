"""Realtime mode over DDS behaves like the plant controller it mirrors (docs/architecture.md §4):
a 1 % load step at factor 1 tracks the lockstep run (vshp_ros/tracking.py), a plant process
stopped for seconds resumes without blowing up, and a foreign Setpoints publisher cannot make
the plant apply g* or P_g* outside its limits."""

from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from diagnostics_support import check_final_arrays
from test_dds_support import Background, dds_environment, start_run

from vshp_ros.bag import read_messages
from vshp_ros.config import resolve
from vshp_ros.nodes import base as topics
from vshp_ros.nodes.registry import create_nodes
from vshp_ros.orchestrator import RunRequest, run
from vshp_ros.results import Timeseries
from vshp_ros.tracking import compare
from vshp_ros.transport.diagnostics import TOPIC as DIAGNOSTICS
from vshp_ros.transport.realtime import MISS_CAUSES

PROBE = "vshp_ros.transport.dds.probe"


@pytest.fixture(scope="module", autouse=True)
def _env():
    with dds_environment() as env:
        yield env


def _wait_running(out: Path, timeout_s: float = 120.0) -> dict[str, int]:
    """The node pids, once the run is past start-up (the launcher writes logs/running)."""
    logs = out.with_name(out.name + ".partial") / "logs"
    deadline = time.monotonic() + timeout_s
    while not (logs / "running").exists():
        assert time.monotonic() < deadline, "the run did not start"
        time.sleep(0.05)
    return json.loads((logs / "pids.json").read_text())


def _finish(thread: threading.Thread, result: dict, timeout_s: float = 240.0):
    thread.join(timeout_s)
    assert not thread.is_alive(), "the run did not end"
    assert "error" not in result, result.get("error")
    return result["run"]


def test_realtime_load_step_tracks_lockstep(tmp_path):
    """6 s covers the fall of P_g (ΔP_g at 2 s) and the peak of Δf (at 3.6 s)."""
    duration = 6.0
    lock = run(RunRequest("load-step-1pct", tmp_path / "lock", duration_s=duration, plots=False))
    rt = run(RunRequest("load-step-1pct", tmp_path / "rt", backend="dds", clock="realtime", duration_s=duration,
                        plots=False))
    tr = compare(lock.timeseries, rt.timeseries)
    assert tr.common_ticks > 0.9 * len(lock.timeseries.t)
    assert not tr.failures(), f"{tr.failures()} (load average {os.getloadavg()[0]:.1f})"
    pll = rt.metrics["nodes"]["pll_estimator"]
    assert "held_steps" in pll and pll["relocks"] == 0  # counted, and no gap long enough to relock
    assert rt.metrics["violations"]["applied"]["g_ref_rate_per_s"] == 0.0
    # issue 19: each missed deadline has its cause; garbage collection ran only in idle time
    for name, node in rt.metrics["nodes"].items():
        assert sum(node["miss_causes"].values()) == node["missed_deadlines"], name
        assert set(node["miss_causes"]) <= set(MISS_CAUSES), name
        assert node["gc"]["mode"] == "idle" and node["gc"]["collections"] == node["gc"]["idle_collections"], name
    # issue 16: every node's /diagnostics (about 1 Hz) is in the bag, its counters never ahead of the end
    arrays = [msg for _, msg in read_messages(rt.out / "bag", [DIAGNOSTICS])]
    by_node = {}
    for arr in arrays:
        timing = next(s for s in arr.status if s.name.endswith(": timing"))
        by_node.setdefault(timing.name.split(":")[0], []).append(dict((kv.key, kv.value) for kv in timing.values))
    assert by_node.keys() == rt.metrics["nodes"].keys()
    for name, seen in by_node.items():
        assert len(seen) >= duration / 2, name  # about once a second of the run
    # and each node's final array, after its last tick: the counters of its report
    n = int(round(duration / 0.01))
    scenario, cfg = resolve("load-step-1pct")
    check_final_arrays(rt.out / "bag", rt.metrics["nodes"],
                       {node.name: n // node.period_ticks * node.period_ticks for node in create_nodes(cfg, scenario)},
                       0.01)


def test_a_stopped_plant_resumes_without_blowing_up(tmp_path):
    """SIGSTOP of the plant process for 2 s in a realtime run, then SIGCONT (this used to end in
    an OverflowError in turbine.flow_rate): the plant catches up the gap in bounded steps,
    says so, and the run completes with finite values and the plant's limits kept."""
    out = tmp_path / "stall"
    thread, result = start_run(RunRequest("load-step-1pct", out, backend="dds", clock="realtime", duration_s=10.0,
                                       plots=False))
    plant_pid = _wait_running(out)["plant_simulator"]
    time.sleep(3.0)
    os.kill(plant_pid, signal.SIGSTOP)
    try:
        time.sleep(2.0)
    finally:
        os.kill(plant_pid, signal.SIGCONT)
    res = _finish(thread, result)
    plant = res.metrics["nodes"]["plant_simulator"]
    assert plant["catch_ups"] >= 1 and plant["longest_catch_up_s"] >= 1.5
    assert plant["caught_up_ticks"] >= 150
    ts = res.timeseries
    for col in ("p_g", "omega", "delta_f", "q", "g", "h_st"):
        assert np.all(np.isfinite(ts[col])), col
    # the held commands over 2 s move the plant little (lockstep: omega in [0.956, 1.052]); the
    # single 2 s RK4 step of the old code took omega to 0.77 or overflowed
    assert np.min(ts["omega"]) > 0.9 and np.max(ts["omega"]) < 1.1
    applied = res.metrics["violations"]["applied"]
    assert applied["g_ref_range"] == applied["g_ref_rate_per_s"] == applied["p_g_cmd_range"] == 0.0
    log = (out / "logs" / "plant_simulator.log").read_text()
    assert "stalled or late" in log


def foreign_setpoints(count: int, run_id: str) -> int:
    """In a child process: a rogue Setpoints writer at 50 Hz, stamped with the plant's time (so
    the stamps look current), asking for g* = P_g* = 2.9 (inside the nodes' input limits). It
    claims the run's id, as a faulty or hostile writer inside the run could (an outsider is
    rejected before the plant: test_dds_faults), so only the plant's guard stands between it
    and the actuators."""
    from vshp_ros.transport.dds import probe

    return probe.publish(topics.SETPOINTS, {"g_ref": 2.9, "p_g_ref": 2.9, "source": "mpc"}, count=count,
                         period_s=0.02, stamp_from=topics.MEASUREMENT, min_matched=3, run_id=run_id)


def test_a_foreign_setpoints_publisher_cannot_drive_the_plant_past_its_limits(tmp_path):
    out = tmp_path / "foreign"
    thread, result = start_run(RunRequest("load-step-1pct", out, backend="dds", clock="realtime", duration_s=10.0,
                                       plots=False))
    try:
        _wait_running(out)
        run_id = json.loads((out.with_name(out.name + ".partial") / "schedule.json").read_text())["run_id"]
        sent = Background(f"{__name__}.foreign_setpoints", 250, run_id).result(timeout_s=120.0)
    finally:
        thread.join(240.0)
    assert not thread.is_alive(), "the run did not end"
    assert sent == 250
    # g* = 1.3 with P_g* = 1 speeds the rotor up past the overspeed relay (issue 14): the unit trips
    # and the run fails, with the whole run's metrics kept
    err = result.get("error")
    assert err is not None and "protection trip: overspeed" in str(err), err
    partial = out.with_name(out.name + ".partial")
    metrics = json.loads((partial / "metrics.json").read_text())
    res = SimpleNamespace(metrics=metrics, timeseries=Timeseries.read_csv(partial / "timeseries.csv"))
    v = res.metrics["violations"]
    # what the rogue writer commanded broke the limits, but it is a second writer on a topic
    # with one producer: kept apart in the bag, so timeseries.csv (the run's own governor) shows
    # no commanded violation (issue 14 item 7) ...
    assert v["commanded"]["g_ref_range"] == 0.0 and v["commanded"]["p_g_ref_range"] == 0.0
    writers = json.loads((partial / "logs" / "recorder.json").read_text())["writers"][topics.SETPOINTS]
    (second,) = writers["second_writers"].values()
    assert second["messages"] > 0 and second["topic"] == topics.SETPOINTS + "/second_writer_1"
    # ... what the plant applied did not, by construction
    applied = v["applied"]
    assert applied == {**applied, "g_ref_range": 0.0, "g_ref_rate_per_s": 0.0, "p_g_range": 0.0,
                       "p_g_ref_range": 0.0, "p_g_cmd_range": 0.0}
    ts = res.timeseries
    assert np.max(ts["g_ref"]) <= 1.3 and np.max(ts["p_g_ref"]) <= 1.0
    # (the guard keeps the actuators in their limits, not the physics: g* = 1.3 with P_g* = 1
    # from a rogue writer still speeds the rotor up, until the overspeed relay trips the unit)
    assert all(math.isfinite(x) for x in ts["omega"])
    plant = res.metrics["nodes"]["plant_simulator"]
    assert plant["servo_range_limited"] > 0 and plant["servo_rate_limited"] > 0

"""The distributed sync run (every node its own process over DDS, a recorder writing the bag)
equals the in-process lockstep run, and its bag holds every topic with the expected counts,
decodable with the definitions it embeds."""

from __future__ import annotations

import numpy as np
import pytest
from diagnostics_support import check_final_arrays
from test_dds_support import dds_environment

from vshp_ros import bag
from vshp_ros.config import resolve
from vshp_ros.nodes.registry import create_nodes
from vshp_ros.orchestrator import RunRequest, run

DURATION = 3.0
#: wall-clock measurements, not simulation results: they differ between any two runs
TIMING_COLUMNS = {"mpc_solve_ms"}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("sync")
    with dds_environment():
        dds = run(RunRequest("load-step-1pct", out / "dds", backend="dds", clock="sync", duration_s=DURATION,
                             plots=False))
    ref = run(RunRequest("load-step-1pct", out / "inproc", duration_s=DURATION, plots=False))
    return dds, ref


def test_sync_run_equals_lockstep(runs):
    dds, ref = runs
    a, b = dds.timeseries.cols, ref.timeseries.cols
    assert list(a) == list(b)
    assert len(a["t"]) == len(b["t"]) == int(DURATION / 0.01) + 1
    for name in a:
        if name in TIMING_COLUMNS:
            continue
        if isinstance(b[name], list):
            assert a[name] == b[name], name
        else:
            x, y = np.asarray(a[name], float), np.asarray(b[name], float)
            assert np.array_equal(np.isnan(x), np.isnan(y)), name
            assert np.nanmax(np.abs(x - y)) <= 1e-9, name


def test_sync_run_reports_no_timeouts_and_its_measurements(runs):
    dds, _ = runs
    t = dds.metrics["transport"]
    assert dds.metrics["clock"] == "sync"
    assert set(t["sync_timeouts"].values()) == {0}
    assert t["recorder"]["lost"] == {}
    for name, node in dds.metrics["nodes"].items():
        assert node["step_time_ms"]["n"] == node["steps"] > 0, name
        assert node["rejected"] == 0 and node["stale_steps"] == 0, name
        assert "inputs" in node  # the node's own diagnostics
    assert dds.metrics["nodes"]["pll_estimator"]["latency_ms"]["/vshp/plant/measurement"]["n"] > 0


def test_bag_holds_every_nodes_final_diagnostics(runs):
    """However short the run, each node's last array is in the bag: after its last tick,
    stamped with it, counting all its steps."""
    dds, _ = runs
    n = int(round(DURATION / 0.01))
    scenario, cfg = resolve("load-step-1pct")
    last = {node.name: n // node.period_ticks * node.period_ticks for node in create_nodes(cfg, scenario)}
    check_final_arrays(dds.out / "bag", dds.metrics["nodes"], last, 0.01)


def test_bag_holds_every_topic_with_the_expected_counts(runs):
    dds, _ = runs
    path = dds.out / "bag"
    counts = bag.message_counts(path)
    scenario, cfg = resolve("load-step-1pct")
    n = int(round(DURATION / 0.01))
    expected = {}
    nodes = create_nodes(cfg, scenario)
    for node in nodes:
        for port in node.outputs:
            if port.qos != "latched":
                expected[port.topic] = n // node.period_ticks + 1
    expected["/vshp/plant/events"] = 1  # the load step at t = 0 (the second is at 60 s)
    expected["/vshp/governor/events"] = expected["/vshp/plant/protection"] = 0  # no transfer, no trip
    diagnostics = counts.pop("/diagnostics")  # about 1 Hz of wall time: each node's first at least
    assert diagnostics >= len(nodes)
    assert counts == expected
    expected["/diagnostics"] = diagnostics
    decoded: dict[str, int] = {}
    for topic, msg in bag.read_messages(path):  # with the definitions the bag embeds
        decoded[topic] = decoded.get(topic, 0) + 1
        assert hasattr(msg, "header") or topic == "/clock"
    assert decoded == {t: n for t, n in expected.items() if n}  # (a topic without messages decodes to none)
    text = bag.info(path)
    assert "mcap" in text.lower()

"""Every backend writes the same metrics.json schema (same keys for the same things); a
process-based backend adds its own "transport" section. The rclpy run is compared in
test_rclpy_node.py (the ROS job), with `assert_same_schema` from here."""

from __future__ import annotations

import json

from test_dds_support import dds_environment

from vshp_ros.orchestrator import RunRequest, run
from vshp_ros.stats import NODE_METRIC_KEYS, TRANSPORT_METRIC_KEYS, summary

#: the backends' own sections of metrics.json (every other top-level key is common; every
#: backend writes "transport", with the keys of transport/backend.py TRANSPORT_KEYS)
OWN_SECTIONS = {"transport"}


def assert_same_schema(inproc: dict, other: dict) -> None:
    """`other` (a dds or rclpy run's metrics.json) has inproc's keys, at the top and for every
    node, plus its own sections; the shared per-node and transport keys are there."""
    assert set(other) - set(inproc) <= OWN_SECTIONS, set(other) - set(inproc)
    assert set(inproc) <= set(other), set(inproc) - set(other)
    assert set(other["nodes"]) == set(inproc["nodes"])
    summary_keys = set(summary([]))
    for name, mine in inproc["nodes"].items():
        theirs = other["nodes"][name]
        assert set(NODE_METRIC_KEYS) <= set(mine), (name, set(NODE_METRIC_KEYS) - set(mine))
        assert set(mine) <= set(theirs), (name, set(mine) - set(theirs))
        for entry in (mine, theirs):
            assert set(entry["step_time_ms"]) == summary_keys, (name, entry["step_time_ms"])
            assert entry["step_time_ms"]["n"] == entry["steps"] > 0, name
            assert set(entry["inputs"]) == set(mine["inputs"]), name
    if "transport" in other:
        missing = set(TRANSPORT_METRIC_KEYS) - set(other["transport"])
        assert not missing, missing
        assert set(other["transport"]["step_time_ms"]) == set(inproc["nodes"])


def test_inproc_and_dds_runs_write_the_same_metrics_schema(tmp_path):
    common = dict(scenario="load-step-1pct", duration_s=1.0, plots=False)
    run(RunRequest(out=tmp_path / "inproc", backend="inproc", **common))
    with dds_environment():
        run(RunRequest(out=tmp_path / "dds", backend="dds", clock="sync", **common))
    inproc = json.loads((tmp_path / "inproc" / "metrics.json").read_text())
    dds = json.loads((tmp_path / "dds" / "metrics.json").read_text())
    assert inproc["backend"] == "inproc" and dds["backend"] == "dds"
    assert inproc["clock"] == "lockstep" and dds["clock"] == "sync"  # lockstep: sync's numbers in one loop
    assert_same_schema(inproc, dds)
    # the same things counted the same way: lockstep, so the same steps and inputs per node
    for name, node in inproc["nodes"].items():
        assert dds["nodes"][name]["steps"] == node["steps"], name
        assert dds["nodes"][name]["rejected"] == node["rejected"], name

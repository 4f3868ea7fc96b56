"""The run spec (transport/spec.py): a run resolved once, written as run.json, read by every
process of the run; the schedule comes from the node classes' declared ports."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from vshp_ros.config import list_scenarios, resolve
from vshp_ros.errors import InputError
from vshp_ros.nodes import registry
from vshp_ros.nodes.registry import create_nodes
from vshp_ros.orchestrator import RunRequest, hard_limits, plan
from vshp_ros.transport.schedule import Schedule
from vshp_ros.transport.spec import RUN_SPEC, RunSpec, build_spec


@pytest.mark.parametrize("name", list_scenarios())
def test_the_schedule_from_the_classes_equals_the_one_from_built_nodes(name):
    scenario, cfg = resolve(name)
    spec = build_spec(name, scenario, cfg)
    nodes = create_nodes(cfg, scenario)
    assert spec.schedule == Schedule.from_nodes(nodes, nodes[0].tick_s)
    assert spec.n_ticks == round(scenario.duration_s / nodes[0].tick_s)
    # and the run's hard limits, from the settings through the classes, equal the built nodes'
    assert hard_limits(cfg, spec.node_names) == hard_limits(cfg, nodes)


def test_a_spec_survives_its_file_exactly(tmp_path):
    scenario, cfg = resolve("load-step-1pct", {"vsg.droop": 0.05})
    spec = build_spec("load-step-1pct", scenario, cfg, duration_s=3.0, clock="realtime", rtf=2.0,
                      run_id="abc123", namespace="plant2", backend="dds")
    back = RunSpec.read(spec.write(tmp_path / RUN_SPEC))
    assert back == spec
    assert back.scenario_settings() == scenario
    assert back.config().sections == cfg.sections
    assert back.config().origin("vsg.droop") == "--set"
    assert (back.run_id, back.namespace, back.n_ticks, back.clock, back.rtf) == ("abc123", "/plant2", 300,
                                                                                 "realtime", 2.0)
    # the nodes built from the spec are the nodes built from the resolved inputs
    for a, b in zip(back.create_nodes(), create_nodes(cfg, scenario), strict=True):
        assert (a.name, a.period_ticks, a.stale_after_s, a.inputs, a.outputs) == \
               (b.name, b.period_ticks, b.stale_after_s, b.inputs, b.outputs)


def test_a_damaged_spec_is_an_input_error_naming_the_file(tmp_path):
    bad = tmp_path / "run.json"
    bad.write_text(json.dumps({"version": 1, "scenario_name": "x"}))
    with pytest.raises(InputError, match=r"--spec .*run.json: not a run spec"):
        RunSpec.read(bad)
    with pytest.raises(InputError, match="no such file"):
        RunSpec.read(tmp_path / "missing.json")
    bad.write_text(json.dumps({"version": 99}))
    with pytest.raises(InputError, match="version 99"):
        RunSpec.read(bad)


def test_planning_a_distributed_run_builds_no_node(tmp_path, monkeypatch):
    def refuse(*_a, **_k):
        raise AssertionError("a node was built outside the process that runs it")

    monkeypatch.setattr(registry.NodeEntry, "create", refuse)
    monkeypatch.delenv("CYCLONEDDS_URI", raising=False)
    p = plan(RunRequest("load-step-1pct", tmp_path / "out", backend="dds", duration_s=1.0))
    assert p.nodes is None and p.spec.n_ticks == 100 and len(p.spec.run_id) == 12
    assert p.spec.node_names == ["plant_simulator", "pll_estimator", "kalman_filter", "mpc_controller",
                                 "pid_governor", "vsg_controller"]  # the local governor beside the MPC
    with pytest.raises(AssertionError, match="outside the process"):  # inproc builds them, here
        plan(RunRequest("load-step-1pct", tmp_path / "out2", duration_s=1.0))


def test_the_launcher_gives_each_node_the_spec_and_nothing_to_re_resolve(tmp_path):
    from vshp_ros.transport.dds.launcher import node_command

    cmd = node_command("kalman_filter", tmp_path / RUN_SPEC, tmp_path / "kf.json")
    assert cmd[cmd.index("--spec") + 1] == str(tmp_path / RUN_SPEC)
    for flag in ("--params-file", "--scenario", "--duration", "--clock", "--schedule"):
        assert flag not in cmd


def test_vshp_node_refuses_a_spec_with_flags_it_already_holds(tmp_path):
    scenario, cfg = resolve("steady")
    path = build_spec("steady", scenario, cfg, duration_s=1.0).write(tmp_path / RUN_SPEC)
    res = subprocess.run([sys.executable, "-m", "vshp_ros.cli", "node", "plant_simulator", "--spec", str(path),
                          "--scenario", "steady"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    assert "already holds what --scenario would give" in res.stderr

"""Restarting a node that died (transport/restart.py, issue 14 item 3), with real processes
under the launchers' supervisor: a node that dies once is started again with the same command
and gets the run's start time; one that keeps dying fails the run after max_restarts; a sync
run, the plant and a node not in the list are never restarted; the policy is validated."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import pytest

from vshp_ros.config import Config
from vshp_ros.settings.base import SettingsError, build
from vshp_ros.settings.transport import SECTION, DdsTransportSettings
from vshp_ros.transport.restart import Restarter
from vshp_ros.transport.supervisor import Exit, LaunchError, Supervisor

# dies (exit 1) on its first run; on the next it waits for GO, writes it down and ends as a node does
DIES_ONCE = """
import pathlib, sys
mark = pathlib.Path(sys.argv[1])
if not mark.exists():
    mark.write_text("died once")
    sys.exit(1)
print("VSHP_READY", flush=True)
line = sys.stdin.readline()
mark.with_suffix(".go").write_text(line)
print("VSHP_DONE", flush=True)
"""
ALWAYS_DIES = "import sys; sys.exit(1)"


def _policy(**kw):
    return replace(Config.load().node(SECTION, DdsTransportSettings).restart, delay_s=0.2, **kw)


def _follow(tmp_path: Path, code: str, clock: str, name: str = "mpc_controller", **policy) -> Restarter:
    with Supervisor() as sup:
        child = sup.start(name, [sys.executable, "-c", code, str(tmp_path / "mark")], tmp_path / f"{name}.log",
                          protocol=True, stop_request="STOP", expect_exit=Exit.AFTER_DONE)
        children = [child]
        restarter = Restarter(sup, children, _policy(**policy), clock, 1234.5, tmp_path, lambda _t: None)
        sup.follow(lambda: all(c.finished() for c in children), 30.0, recover=restarter)
    return restarter


def test_a_node_that_died_is_restarted_with_the_same_command_and_the_run_start(tmp_path):
    r = _follow(tmp_path, DIES_ONCE, "realtime")
    assert r.counts == {"mpc_controller": 1}
    ev = r.events[0]
    assert ev["reason"] == "exited early" and ev["exit_status"] == 1 and ev["restart"] == 1
    assert ev["restarted_t"] > ev["t"]  # (wall times since the given start, here long ago)
    assert (tmp_path / "mark.go").read_text() == "GO 1234.5\n"  # the run's own start time
    assert (tmp_path / "mpc_controller.restart1.log").exists() and (tmp_path / "pids.json").exists()


def test_a_node_that_keeps_dying_fails_the_run_after_max_restarts(tmp_path):
    with pytest.raises(LaunchError, match="mpc_controller exited early"):
        _follow(tmp_path, ALWAYS_DIES, "realtime", max_restarts=2)
    assert len(list(tmp_path.glob("mpc_controller.restart*.log"))) == 2


@pytest.mark.parametrize(("clock", "name", "policy"), [
    ("sync", "mpc_controller", {}),  # lockstep must stay deterministic: a death fails it
    ("realtime", "pid_governor", {}),  # not in the default list
    ("realtime", "mpc_controller", {"enabled": False}),
])
def test_no_restart_where_the_policy_says_none(tmp_path, clock, name, policy):
    with pytest.raises(LaunchError, match=f"{name} exited early"):
        _follow(tmp_path, DIES_ONCE, clock, name=name, **policy)
    assert not list(tmp_path.glob("*.restart*.log"))


def test_the_restart_policy_is_validated():
    section = dict(Config.load().get(SECTION))  # run.dds_transport (its old name resolves)
    for nodes, problem in ((["plant_simulator"], "the unit itself"), (["nobody"], "unknown node")):
        bad = {**section, "restart": {**section["restart"], "nodes": nodes}}
        with pytest.raises(SettingsError, match=problem):
            build(DdsTransportSettings, bad, SECTION)
    with pytest.raises(SettingsError, match="delay_s"):
        build(DdsTransportSettings, {**section, "restart": {**section["restart"], "delay_s": -1.0}}, SECTION)

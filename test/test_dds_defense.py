"""Defense in depth on real DDS processes, the faults injected by the test (issue 14 item 8):
the MPC stopped (SIGSTOP) for 5 s and killed (SIGKILL) in realtime, the local governor taking
over; a spoofer that claims the run id tripping the unit's protection."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_dds_support import REPO, Background, NodeProcess, dds_env, dds_environment, start_run, wait_for, wait_until

from vshp_ros import messages as m
from vshp_ros.nodes import base as topics
from vshp_ros.nodes.registry import node_names
from vshp_ros.orchestrator import RunRequest, run

TIMEOUT_S = 0.5  # pid_governor.fallback: 2.5 MPC periods
HEALTHY_S = 5.0
#: the governor notices a stale MPC at its first step past the timeout: one 20 ms period,
#: plus what realtime scheduling adds on a loaded machine (measured: up to 0.04 s at load 10)
TAKEOVER_SLACK_S = 0.15


@pytest.fixture(scope="module", autouse=True)
def _env():
    with dds_environment() as env:
        yield env


def _events(fallback: dict) -> list[tuple[str, str]]:
    return [(e["to"], e["reason"]) for e in fallback["events"]]


def _launched(out: Path, clock: str, duration_s: float):
    """A launched run in a thread (test_dds_support.start_run), past its start-up: (thread,
    result, the nodes' pids, the wall time of tick 0)."""
    thread, result = start_run(RunRequest("load-step-1pct", out, backend="dds", clock=clock, duration_s=duration_s,
                                          plots=False))
    logs = out.with_name(out.name + ".partial") / "logs"
    pids = wait_for(logs / "pids.json")
    wait_until(lambda: (logs / "running").exists(), what="run started")
    return thread, result, pids, float((logs / "running").read_text())


def test_mpc_stopped_for_5_s_in_realtime_the_governor_takes_over_and_hands_back(tmp_path):
    out = tmp_path / "stop"
    thread, result, pids, t0 = _launched(out, "realtime", 24.0)
    time.sleep(3.0)
    os.kill(pids["mpc_controller"], signal.SIGSTOP)
    t_stop = time.time() - t0
    try:
        time.sleep(5.0)
    finally:
        os.kill(pids["mpc_controller"], signal.SIGCONT)
    t_cont = time.time() - t0
    thread.join(240.0)
    assert not thread.is_alive() and "error" not in result, result.get("error")
    res = result["run"]
    fb = res.metrics["nodes"]["pid_governor"]["fallback"]
    assert _events(fb)[0][0] == "fallback" and _events(fb)[0][1] in ("setpoints_stale", "diagnostics_stale"), fb
    first = fb["events"][0]
    # within the configured time of the MPC's last setpoint (its age at the transfer)
    assert TIMEOUT_S < first["value"] <= TIMEOUT_S + TAKEOVER_SLACK_S, first
    assert t_stop - 0.3 <= first["t"] <= t_stop + TIMEOUT_S + TAKEOVER_SLACK_S + 0.3, (t_stop, first)
    # back to the MPC only once it has been healthy for 5 s after SIGCONT
    assert _events(fb)[-1] == ("mpc", "healthy"), fb
    assert fb["events"][-1]["t"] >= t_cont + HEALTHY_S - 0.3, (t_cont, fb)
    assert fb["in_control_at_end"] == "mpc"
    ts = res.timeseries
    in_fallback = np.array([s == "fallback" for s in ts["setpoint_source"]])
    assert in_fallback.any() and not in_fallback[-1]
    # omega stays within [0.9, 1.1]; P_g keeps following the VSG (its command stays fresh and moves)
    assert np.min(ts["omega"]) >= 0.9 and np.max(ts["omega"]) <= 1.1
    plant = res.metrics["nodes"]["plant_simulator"]
    assert plant["inputs"][topics.VSG_COMMAND]["stale_steps"] == 0
    assert plant["inputs"][topics.SETPOINTS]["stale_steps"] == 0  # the governor kept the setpoint alive
    assert np.ptp(ts["p_g_cmd"][in_fallback]) > 1e-3
    assert np.max(np.abs(ts["p_g"] - ts["p_g_cmd"])[in_fallback]) < 0.05
    # the g* rate limit held across both switches, commanded and applied (the commanded check's
    # 1e-9 pu/s of slack: in realtime the MPC's first step is 0.04 from the Kalman filter's g,
    # which differs from the plant's by ~1e-10, as before the governor existed)
    v = res.metrics["violations"]
    assert v["applied"]["g_ref_rate_per_s"] == 0.0 and v["commanded"]["g_ref_rate_per_s"] < 1e-6, v


def test_a_killed_mpc_is_restarted_rejoins_the_run_and_takes_control_back(tmp_path):
    """A launched realtime run, the MPC killed (SIGKILL) by the test: the launcher restarts it
    (dds_transport.restart) with the run's clock and run id; the governor holds the unit
    meanwhile and hands control back once the new MPC has been healthy for its time."""
    out = tmp_path / "restart"
    # long enough for the hand-back on a loaded machine: a new node process took up to 20 s to
    # start and join at load 20, then 5 s healthy
    thread, result, pids, t0 = _launched(out, "realtime", 40.0)
    time.sleep(3.0)
    os.kill(pids["mpc_controller"], signal.SIGKILL)
    t_kill = time.time() - t0
    thread.join(240.0)
    assert not thread.is_alive() and "error" not in result, result.get("error")
    res = result["run"]
    restarts = res.metrics["transport"]["restarts"]
    assert restarts["count"] == {"mpc_controller": 1}, restarts
    ev = restarts["events"][0]
    assert ev["node"] == "mpc_controller" and ev["reason"] == "died" and ev["exit_status"] == -signal.SIGKILL
    assert ev["pid"] != pids["mpc_controller"] and ev["restarted_t"] >= ev["t"] + 1.0 - 0.05, ev  # delay_s
    # the new MPC joined the running run at the tick then due, on the run's clock and id
    logs = res.out / "logs"  # the run completed: its folder is final
    mpc = json.loads((logs / "mpc_controller.json").read_text())
    assert mpc["completed"] and mpc["run_id"] == res.metrics["transport"]["run_id"]
    assert mpc["realtime"]["joined_at_tick"] * 0.01 >= ev["restarted_t"] - 0.5, (mpc["realtime"], ev)
    fb = res.metrics["nodes"]["pid_governor"]["fallback"]
    assert _events(fb)[0][0] == "fallback" and fb["events"][0]["t"] <= t_kill + TIMEOUT_S + TAKEOVER_SLACK_S + 0.3
    assert _events(fb)[-1] == ("mpc", "healthy") and fb["in_control_at_end"] == "mpc", fb
    back = fb["events"][-1]["t"]
    assert back >= mpc["realtime"]["joined_at_tick"] * 0.01 + HEALTHY_S - 0.1, (back, mpc["realtime"])
    ts = res.timeseries
    assert ts["setpoint_source"][-1] == "mpc"
    assert np.min(ts["omega"]) >= 0.9 and np.max(ts["omega"]) <= 1.1
    assert res.metrics["violations"]["applied"]["g_ref_rate_per_s"] == 0.0
    assert (logs / "mpc_controller.restart1.log").exists()


def test_a_sync_run_is_not_restarted_a_node_death_fails_it(tmp_path):
    out = tmp_path / "sync-kill"
    thread, result, pids, _ = _launched(out, "sync", 600.0)
    time.sleep(1.0)
    os.kill(pids["mpc_controller"], signal.SIGKILL)
    thread.join(240.0)
    assert not thread.is_alive()
    err = result.get("error")
    assert err is not None and "mpc_controller died" in str(err), err
    assert not (out.with_name(out.name + ".partial") / "logs" / "mpc_controller.restart1.log").exists()


class HandNode(NodeProcess):
    """`vshp node NAME` started by the test with `--control stdin`: the test gives every node
    one start time (GO), as a launcher does, but no launcher watches them."""

    def __init__(self, name: str, tmp: Path, *args: str):
        env = {**os.environ, **dds_env(), "PYTHONPATH": str(REPO)}
        self.name = name
        self.report = tmp / f"{name}.json"
        self.log = tmp / f"{name}.log"
        self._log = open(self.log, "wb")  # noqa: SIM115 - open for the child's lifetime
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "vshp_ros.cli", "node", name, "--backend", "dds", "--report", str(self.report),
             "--control", "stdin", *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._log,
            env=env, start_new_session=True)

    def go(self, t0: float) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(f"GO {t0!r}\n".encode())
        self.proc.stdin.flush()


def test_mpc_killed_the_governor_keeps_the_unit_in_control(tmp_path):
    """Every node started by hand (`vshp node`, realtime, one start time), the MPC killed: the
    others run on and the governor holds the unit. (A launched run fails when a node dies:
    restarting it is the launchers' part, not in this test.)"""
    from vshp_ros.config import resolve

    duration = 18.0
    sc, _ = resolve("load-step-1pct")
    names = node_names(sc)
    procs = {n: HandNode(n, tmp_path, "--scenario", "load-step-1pct", "--clock", "realtime",
                         "--duration", str(duration), "--discovery-timeout", "60") for n in names}
    try:
        for p in procs.values():
            p.wait_ready(120.0)
        t0 = time.time() + 0.5
        for p in procs.values():
            p.go(t0)
        time.sleep(0.5 + 4.0)
        os.kill(procs["mpc_controller"].proc.pid, signal.SIGKILL)
        t_kill = time.time() - t0
        for n, p in procs.items():
            if n not in ("mpc_controller", "pid_governor"):
                # the plant healthy (0); an estimator may end degraded (4): a 10 ms node's input
                # 0.02-0.03 s past its 0.1 s limit now and then on a loaded machine (seen in CI)
                ok = (0,) if n == "plant_simulator" else (0, 4)
                assert p.wait(120.0) in ok, p.log.read_text()[-2000:]
        # the governor ended in control: `vshp node` exits 4 (degraded), as `vshp run` would
        gov = procs["pid_governor"]
        assert gov.wait(120.0) == 4, gov.log.read_text()[-2000:]
        assert "the local governor was in control at the end of the run" in gov.log.read_text()
        reports = {n: p.read_report() for n, p in procs.items() if n != "mpc_controller"}
    finally:
        for p in procs.values():
            p.stop()
    fb = reports["pid_governor"]["diagnostics"]["fallback"]
    assert _events(fb)[0][0] == "fallback" and fb["in_control_at_end"] == "fallback", fb
    assert reports["pid_governor"]["degraded"]["degraded"] and "degraded" not in reports["plant_simulator"]
    first = fb["events"][0]
    assert TIMEOUT_S < first["value"] <= TIMEOUT_S + TAKEOVER_SLACK_S, fb
    assert t_kill - 0.3 <= first["t"] <= t_kill + TIMEOUT_S + TAKEOVER_SLACK_S + 0.3, (t_kill, fb)
    assert fb["time_in_fallback_s"] >= duration - t_kill - 1.0
    plant = reports["plant_simulator"]["diagnostics"]
    ex = plant["extremes"]
    assert ex["p_g"]["min"] < 0.5  # the load step happened: P_g fell, following the VSG
    assert ex["omega"]["min"] >= 0.9 and ex["omega"]["max"] <= 1.1, ex
    assert plant["inputs"][topics.VSG_COMMAND]["stale_steps"] == 0
    assert plant["inputs"][topics.SETPOINTS]["stale_steps"] == 0
    assert plant["protection_trip"] is None


def spoof(run_id: str, seconds: float, g_ref: float = 1.3, p_g_ref: float = 1.0, command: bool = True) -> int:
    """In a child process: the issue's spoofer. It claims the run id and stamps one tick ahead
    of the plant's newest measurement: g* = 1.3 and P_g* = 1 on /vshp/setpoints, a converter
    command of 0 on /vshp/vsg/command (unless not `command`), every 10 ms; how many it sent."""
    from vshp_ros.transport.dds.participant import RosParticipant

    p = RosParticipant("vshp_spoofer", run_id=run_id)
    try:
        w_sp = p.writer(topics.SETPOINTS, m.SETPOINTS)
        w_cmd = p.writer(topics.VSG_COMMAND, m.CONVERTER_COMMAND) if command else None
        src = p.reader(topics.MEASUREMENT, m.PLANT_MEASUREMENT)
        p.announce()
        p.wait_matched({w: 1 for w in (w_sp, w_cmd) if w is not None}, 30.0)
        sent, t, heard = 0, None, time.monotonic()
        end = time.monotonic() + seconds
        while time.monotonic() < end and time.monotonic() - heard < 2.0:
            got = src.take()
            if got:
                t, heard = m.stamp_ns(got[-1]) * 1e-9, time.monotonic()
            if t is not None:
                w_sp.publish(m.make(m.SETPOINTS, t + 0.01, g_ref=g_ref, p_g_ref=p_g_ref, source="mpc"))
                if w_cmd is not None:
                    w_cmd.publish(m.make(m.CONVERTER_COMMAND, t + 0.01, p_g_cmd=0.0))
                sent += 1
            time.sleep(0.01)
        return sent
    finally:
        p.close()


def _spoofed_run(out: Path, flags: list[str], *spoofer: object) -> tuple[subprocess.Popen, int, str, Path]:
    """`vshp run` (dds, realtime) in a child with `flags`, and `spoof(run_id, *spoofer)` once it
    runs: (the finished process, messages the spoofer sent, its stderr, the partial folder)."""
    env = {**os.environ, **dds_env(), "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-m", "vshp_ros.cli", "run", "load-step-1pct", "--backend", "dds",
                             "--clock", "realtime", "--out", str(out), "-q", "--no-plots", *flags],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    try:
        partial = out.with_name(out.name + ".partial")
        wait_until(lambda: (partial / "logs" / "running").exists(), 120.0, "run started")
        run_id = json.loads((partial / "schedule.json").read_text())["run_id"]
        sent = Background(f"{__name__}.spoof", run_id, *spoofer).result(timeout_s=120.0)
        _, err = proc.communicate(timeout=120.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc, sent, err.decode(errors="replace"), partial


def test_the_spoofer_s_runaway_trips_the_overspeed_protection_and_fails_the_run(tmp_path):
    out = tmp_path / "spoof"
    proc, sent, err, partial = _spoofed_run(out, ["--duration", "30"], 25.0)
    assert sent > 100
    assert proc.returncode == 1, err
    assert "protection trip: overspeed (omega = 1.3" in err and "plant_simulator" in err, err
    failure = json.loads((partial / "failure.json").read_text())
    assert "ProtectionTrip" in failure["message"] or "protection trip" in failure["message"]
    ts_path = partial / "timeseries.csv"  # the data up to the stop is kept
    assert ts_path.exists() and ts_path.stat().st_size > 0
    # the plant's own report: the trip, its time and state
    rep = json.loads((partial / "logs" / "plant_simulator.json").read_text())
    trip = rep["diagnostics"]["protection_trip"]
    assert trip["relay"] == "overspeed" and trip["value"] > 1.3 and trip["state"]["omega"] > 1.3


def test_the_dds_run_with_a_healthy_mpc_has_no_transfer(tmp_path):
    res = run(RunRequest("load-step-1pct", tmp_path / "sync", backend="dds", clock="sync", duration_s=3.0,
                         plots=False))
    fb = res.metrics["nodes"]["pid_governor"]["fallback"]
    assert fb["transfers"] == 0 and fb["in_control_at_end"] == "mpc"
    assert set(res.timeseries["setpoint_source"]) == {"mpc"}
    assert not res.metrics["degraded"]["degraded"], res.metrics["degraded"]
    assert Path(res.out / "metrics.json").exists()


def test_a_second_writer_claiming_the_run_is_detected_kept_apart_and_fails_the_run_when_asked(tmp_path):
    """A spoofer with the run id on /vshp/setpoints (one producer: the governor), plausible
    values this time (no trip): the recorder counts it as a second writer and keeps its
    messages apart; the run's own setpoints are all in the bag; with
    dds_transport.foreign_inputs = fail the run fails naming it."""
    from vshp_ros import bag

    out = tmp_path / "second"
    proc, sent, err, partial = _spoofed_run(out, ["--duration", "12", "--set", "dds_transport.foreign_inputs=fail"],
                                            3.0, 0.76, 0.8, False)
    assert sent > 50
    assert proc.returncode == 1, err
    assert "a second writer claimed this run" in err and "/vshp/setpoints (1 writer(s)" in err, err
    assert "foreign_inputs = fail" in err
    metrics = json.loads((partial / "failure.json").read_text())["metrics"]
    tr = metrics["transport"]
    assert tr["second_writers"] == {topics.SETPOINTS: 1}, tr["second_writers"]
    w = tr["recorder"]["writers"][topics.SETPOINTS]
    (guid, second), = w["second_writers"].items()
    assert guid != w["own"] and second["messages"] == sent, w
    # every message the run's own governor sent is in the bag, on the topic itself
    assert tr["recorder"]["lost"] == {}, tr["recorder"]
    counts = bag.message_counts(partial / "bag")
    assert counts[topics.SETPOINTS] == tr["recorder"]["sent"][topics.SETPOINTS]
    # the spoofer's, apart (less those it stamped twice: it re-stamps the newest measurement)
    twice = sum(tr["recorder"]["rejected"].get(topics.SETPOINTS, {}).values())
    assert counts[topics.SETPOINTS + "/second_writer_1"] == sent - twice and twice < sent / 2

"""Faults and hostile inputs on the real DDS transport (issue 8, items 1-5): two runs on one
domain, foreign and spoofed publishers started by the test, a far-future and a t = 0 stamp,
interrupts and killed processes, a stalled recorder and a stalled node in a sync run.

Each case fails on the code before the fix: cross-talk corrupted both runs, foreign inputs
were used, one future stamp blocked an input queue, a failed run's folder was deleted, the
recorder kept up to 1 MiB unflushed, and stalls passed silently with exit status 0.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from test_dds_support import REPO, Background, alive, dds_env, dds_environment, wait_for, wait_until

from vshp_ros import bag
from vshp_ros import messages as m
from vshp_ros.nodes import base as topics
from vshp_ros.orchestrator import RunRequest, run
from vshp_ros.results import Timeseries

#: wall-clock measurements, not simulation results: they differ between any two runs
TIMING_COLUMNS = {"mpc_solve_ms"}
JAZZY = Path("/opt/ros/jazzy/env.sh")


@pytest.fixture(scope="module", autouse=True)
def _env():
    with dds_environment() as env:
        yield env




def assert_same_run(cols: dict, ref: dict) -> None:
    """The dds sync run equals the in-process lockstep run (as test_dds_sync)."""
    assert list(cols) == list(ref)
    assert len(cols["t"]) == len(ref["t"])
    for name in cols:
        if name in TIMING_COLUMNS:
            continue
        if isinstance(ref[name], list) and ref[name] and isinstance(ref[name][0], str):
            assert cols[name] == ref[name], name
        else:
            x, y = np.asarray(cols[name], float), np.asarray(ref[name], float)
            assert np.array_equal(np.isnan(x), np.isnan(y)), name
            assert np.nanmax(np.abs(x - y)) <= 1e-9, name


def inproc(scenario: str, out: Path, duration_s: float) -> dict:
    return run(RunRequest(scenario, out, duration_s=duration_s, plots=False)).timeseries.cols


def cli(*args: str) -> subprocess.Popen:
    env = {**os.environ, **dds_env(), "PYTHONPATH": str(REPO)}
    return subprocess.Popen([sys.executable, "-m", "vshp_ros.cli", "run", *args, "-q", "--no-plots"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)


def finish(proc: subprocess.Popen, timeout_s: float = 240.0) -> tuple[int, str]:
    try:
        _, err = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, err.decode(errors="replace")


def bag_stamps(path: Path, topic: str) -> list[float]:
    return [m.stamp_ns(msg) * 1e-9 for t, msg in bag.read_messages(path, [topic]) if t == topic]


# -- 1. cross-talk -----------------------------------------------------------------------------
def test_two_runs_on_one_domain_never_mix(tmp_path):
    duration = 12.0  # started together, long enough for their running phases to overlap
    results: dict = {}

    def go(name: str, scenario: str) -> None:
        try:
            results[name] = run(RunRequest(scenario, tmp_path / name, backend="dds", clock="sync",
                                           duration_s=duration, plots=False))
        except BaseException as err:
            results[name] = err

    threads = [threading.Thread(target=go, args=a) for a in (("a", "load-step-1pct"), ("b", "load-step-4pct"))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(300.0)
    assert not any(t.is_alive() for t in threads)
    a, b = results["a"], results["b"]
    assert not isinstance(a, BaseException), a
    assert not isinstance(b, BaseException), b
    # each equals its own run alone, and its bag holds only its own messages
    assert_same_run(a.timeseries.cols, inproc("load-step-1pct", tmp_path / "ref-a", duration))
    assert_same_run(b.timeseries.cols, inproc("load-step-4pct", tmp_path / "ref-b", duration))
    for res in (a, b):
        tr = res.metrics["transport"]
        assert bag.message_counts(res.out / "bag") == {t: n for t, n in tr["recorder"]["sent"].items()}
        assert tr["recorder"]["foreign"] == {} and tr["recorder"]["lost"] == {}
        # they did overlap: each saw (and rejected, counted) the other's messages
        assert sum(tr["foreign"].values()) > 0, tr["foreign"]
        assert sum(tr["recorder"]["rejected_foreign"].values()) > 0
        assert all(by.get("foreign", 0) == tr["foreign"][n] for n, by in tr["rejected_by_reason"].items())
    assert a.metrics["transport"]["run_id"] != b.metrics["transport"]["run_id"]


def test_namespaced_run_uses_its_own_topics(tmp_path):
    res = run(RunRequest("load-step-1pct", tmp_path / "ns", backend="dds", clock="sync", duration_s=0.5,
                         plots=False, namespace="plant2"))
    counts = bag.message_counts(res.out / "bag")
    assert "/plant2/plant/measurement" in counts and "/clock" in counts
    assert not any(t.startswith("/vshp/") for t in counts)
    assert res.metrics["transport"]["namespace"] == "/plant2"
    assert_same_run(res.timeseries.cols, inproc("load-step-1pct", tmp_path / "ref", 0.5))


# -- 2. foreign and spoofed publishers, far-future and t = 0 stamps --------------------------
def intrude(schedule_path: str, after_s: float) -> dict:
    """In a probe process: once the run's plant is past `after_s`, publish as an outsider (no
    run id) Setpoints that would take control and a GridEvent with h_grid = 1, and as a
    spoofer with the run's id one Setpoints stamped 1e6 s ahead and one stamped t = 0."""
    from vshp_ros.transport.dds.participant import RosParticipant

    run_id = json.loads(Path(schedule_path).read_text())["run_id"]
    outsider = RosParticipant("intruder")
    spoofer = RosParticipant("spoofer", run_id=run_id)
    try:
        sp = outsider.writer(topics.SETPOINTS, m.SETPOINTS)
        ev = outsider.writer(topics.EVENTS, m.GRID_EVENT, "latched")
        fake = spoofer.writer(topics.SETPOINTS, m.SETPOINTS)
        meas = outsider.reader(topics.MEASUREMENT, m.PLANT_MEASUREMENT, depth=1000)
        outsider.announce()
        spoofer.announce()
        # matched by every reader (plant, Kalman filter, VSG, PLL, recorder) before after_s
        outsider.wait_matched({sp: 4, ev: 2, meas: 1}, 60.0)
        spoofer.wait_matched({fake: 4}, 60.0)
        t, deadline = -1.0, time.monotonic() + 120.0
        while t < after_s and time.monotonic() < deadline:
            outsider.wait(0.05)
            for msg in meas.take():
                t = max(t, m.stamp_ns(msg) * 1e-9)
        if t < after_s:
            raise TimeoutError(f"the plant did not reach {after_s} s")
        fake.publish(m.make(m.SETPOINTS, t + 1e6, p_g_ref=0.7, g_ref=0.6, source="mpc"))
        fake.publish(m.make(m.SETPOINTS, 0.0, p_g_ref=0.7, g_ref=0.6, source="mpc"))
        for _ in range(20):
            sp.publish(m.make(m.SETPOINTS, t, p_g_ref=0.7, g_ref=0.6, source="mpc"))
            time.sleep(0.002)
        ev.publish(m.make(m.GRID_EVENT, t, kind="load_step", target="bus7", value=100.0, fraction=0.0,
                          h_grid=1.0))
        for w in (sp, ev, fake):
            w.wait_for_acks(5.0)
        return {"t": t, "run_id": run_id}
    finally:
        outsider.close()
        spoofer.close()


def test_foreign_and_badly_stamped_inputs_change_nothing(tmp_path):
    # long enough that the run is still going when the intruder has matched every reader and
    # the plant is past 2 s, however fast the machine (an idle one runs sync at ~5x)
    duration = 30.0
    out = tmp_path / "run"
    result: dict = {}

    def go() -> None:
        try:
            result["run"] = run(RunRequest("load-step-1pct", out, backend="dds", clock="sync", duration_s=duration,
                                           plots=False))
        except BaseException as err:
            result["error"] = err

    thread = threading.Thread(target=go)
    thread.start()
    try:
        schedule = out.with_name("run.partial") / "schedule.json"
        wait_for(schedule)
        # past the VSG staleness window (0.5 s; the MPC period 0.2 s plus a tick is less)
        seen = Background(f"{__name__}.intrude", str(schedule), 2.0).result(timeout_s=180.0)
    finally:
        thread.join(300.0)
    assert not thread.is_alive()
    assert "error" not in result, result.get("error")
    res = result["run"]
    # nothing changed: the run equals the in-process one, without a stall
    assert_same_run(res.timeseries.cols, inproc("load-step-1pct", tmp_path / "ref", duration))
    tr = res.metrics["transport"]
    assert set(tr["sync_timeouts"].values()) == {0}
    assert seen["run_id"] == tr["run_id"]
    # and every message was rejected, counted per node and reason
    vsg = res.metrics["nodes"]["vsg_controller"]["inputs"][topics.SETPOINTS]["rejected_by_reason"]
    assert vsg.get("foreign") == 20 and vsg.get("future") == 1 and vsg.get("stale") == 1, vsg
    pll = res.metrics["nodes"]["pll_estimator"]["inputs"][topics.EVENTS]["rejected_by_reason"]
    assert pll.get("foreign") == 1, pll
    assert tr["rejected_by_reason"]["vsg_controller"]["foreign"] == 20
    assert tr["recorder"]["rejected_foreign"][topics.SETPOINTS] == 20
    # the recorder keeps the spoofed stamps out of the run's topic: the far-future one is
    # refused, and the writer claiming the run id beside the governor (the topic's one
    # producer) is a second writer, kept apart with its stamp-0 message (issue 14 item 7)
    assert tr["recorder"]["rejected"][topics.SETPOINTS] == {"future": 1}
    assert tr["second_writers"] == {topics.SETPOINTS: 1}
    stamps = bag_stamps(res.out / "bag", topics.SETPOINTS)
    assert max(stamps) <= duration + 1e-9 and stamps.count(0.0) == 1 and stamps == sorted(stamps)
    assert bag_stamps(res.out / "bag", topics.SETPOINTS + "/second_writer_1") == [0.0]


# -- 3. nothing lost ---------------------------------------------------------------------------
def _start_realtime(tmp_path: Path, duration: str = "60") -> tuple[subprocess.Popen, Path, dict]:
    out = tmp_path / "run"
    proc = cli("open-loop-load-step", "--backend", "dds", "--clock", "realtime", "--duration", duration,
               "--out", str(out))
    partial = out.with_name("run.partial")
    pids = wait_for(partial / "logs" / "pids.json")
    wait_until(lambda: (partial / "logs" / "running").exists(), what="run started")
    return proc, partial, pids


@pytest.mark.parametrize("how", ["SIGINT", "SIGTERM", "node killed"])
def test_interrupt_or_node_death_keeps_a_readable_bag(tmp_path, how):
    proc, partial, pids = _start_realtime(tmp_path)
    time.sleep(2.0)
    if how == "node killed":
        os.kill(pids["plant_simulator"], signal.SIGKILL)
    else:
        proc.send_signal(getattr(signal, how))
    rc, err = finish(proc)
    wait_until(lambda: not any(alive(p) for p in pids.values()), 30.0, "all children gone")
    assert rc == (1 if how == "node killed" else 130), err
    assert "Traceback" not in err and f"kept in {partial}/" in err and "closed bag" in err, err
    failure = json.loads((partial / "failure.json").read_text())
    assert failure["status"] == ("failed" if how == "node killed" else "interrupted")
    assert failure["bag_closed"] is True
    if how == "node killed":
        assert "plant_simulator" in failure["message"] and "died" in failure["message"]
        assert failure["processes"]["plant_simulator"]["exit_status"] == -9
    else:
        assert how in failure["message"]
    stamps = bag_stamps(partial / "bag", topics.MEASUREMENT)
    assert len(stamps) > 50 and stamps == sorted(stamps)
    assert (partial / "logs" / "plant_simulator.log").exists()


def test_killed_recorder_loses_at_most_about_a_second_and_the_bag_is_recovered(tmp_path):
    proc, partial, pids = _start_realtime(tmp_path)
    t0 = float((partial / "logs" / "running").read_text())
    time.sleep(4.0)
    killed_at = time.time()
    os.kill(pids["recorder"], signal.SIGKILL)
    rc, err = finish(proc)
    assert rc == 1 and "recorder died" in err and "--recover" in err, err
    bag_dir = partial / "bag"
    assert not (bag_dir / "metadata.yaml").exists() and (bag_dir / "bag.mcap").stat().st_size > 0
    if JAZZY.exists():  # ros2 bag reindex wants rosbag2's file name, <folder>_0.mcap
        copy = tmp_path / "reindexed"
        shutil.copytree(bag_dir, copy)
        (copy / "bag.mcap").rename(copy / "reindexed_0.mcap")
        res = subprocess.run(["bash", "-c", f"set +u; source {JAZZY}; ros2 bag reindex {copy} && ros2 bag info {copy}"],
                             capture_output=True, text=True, timeout=120)
        assert res.returncode == 0 and "/vshp/plant/measurement" in res.stdout, res.stdout + res.stderr
    cli_res = subprocess.run([sys.executable, "-m", "vshp_ros.cli", "bag-info", "--recover", str(bag_dir)],
                             capture_output=True, text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert cli_res.returncode == 0, cli_res.stderr
    assert (partial / "bag.unclosed" / "bag.mcap").exists()
    stamps = bag_stamps(bag_dir, topics.MEASUREMENT)
    assert stamps == sorted(stamps) and stamps[0] == 0.0
    assert stamps[-1] >= (killed_at - t0) - 1.5, (stamps[-1], killed_at - t0)  # flushed every 0.5 s


# -- 4. a stalled recorder in sync ---------------------------------------------------------------
def test_stalled_recorder_in_sync_is_waited_for_or_fails_the_run(tmp_path):
    out = tmp_path / "run"
    # long enough for the writers' unacknowledged data to pass Cyclone's writer-history limit
    # while the recorder is stopped (the code before lost ~240 messages per topic here)
    proc = cli("load-step-1pct", "--backend", "dds", "--clock", "sync", "--duration", "20", "--out", str(out))
    partial = out.with_name("run.partial")
    pids = wait_for(partial / "logs" / "pids.json")
    wait_until(lambda: (partial / "logs" / "running").exists(), what="run started")
    time.sleep(0.3)  # early: an idle machine runs the 20 s in a few seconds
    os.kill(pids["recorder"], signal.SIGSTOP)
    time.sleep(4.0)
    os.kill(pids["recorder"], signal.SIGCONT)
    rc, err = finish(proc)
    if rc == 0:  # waited for: nothing lost, no gap
        metrics = json.loads((out / "metrics.json").read_text())
        rec = metrics["transport"]["recorder"]
        assert rec["lost"] == {} and rec["recorded"] == rec["sent"], rec
        t = Timeseries.read_csv(out / "timeseries.csv").cols["t"]
        assert len(t) == 2001 and np.max(np.diff(t)) < 0.0101
    else:
        assert rc == 1 and "lost" in err and f"kept in {partial}/" in err, err


# -- 5. a stall longer than the sync timeout -----------------------------------------------------
def test_stall_beyond_the_sync_timeout_is_loud_and_fails_the_run(tmp_path):
    out = tmp_path / "run"
    # long enough that an idle machine (sync runs at several times real time) is still running
    # when the VSG is stopped: the failure must come from the stall, whatever the load
    proc = cli("load-step-1pct", "--backend", "dds", "--clock", "sync", "--duration", "60", "--out", str(out),
               "--set", "dds_transport.sync_timeout_s=0.5")
    partial = out.with_name("run.partial")
    pids = wait_for(partial / "logs" / "pids.json")
    wait_until(lambda: (partial / "logs" / "running").exists(), what="run started")
    time.sleep(0.2)
    os.kill(pids["vsg_controller"], signal.SIGSTOP)
    time.sleep(2.5)
    os.kill(pids["vsg_controller"], signal.SIGCONT)
    rc, err = finish(proc)
    assert rc == 1, err
    assert "warning:" in err and "sync timeout" in err, err
    assert "max_sync_timeouts" in err and f"kept in {partial}/" in err, err
    assert not out.exists()
    failure = json.loads((partial / "failure.json").read_text())
    assert failure["status"] == "failed" and failure["bag_closed"]


def test_a_bad_namespace_is_refused_before_anything_runs(tmp_path):
    out = tmp_path / "run"
    rc, err = finish(cli("load-step-1pct", "--backend", "dds", "--namespace", "9plants", "--out", str(out)))
    assert rc == 2 and "--namespace '9plants'" in err and "Traceback" not in err, err
    assert not out.exists() and not out.with_name("run.partial").exists()


def publish_around_a_future_stamp() -> int:
    """In a probe process claiming the lone node's run id "": 5 Setpoints at the plant's time,
    one 1e6 s ahead, 5 more; how many were sent."""
    from vshp_ros.transport.dds.participant import RosParticipant

    p = RosParticipant("vshp_probe", run_id="")
    try:
        w = p.writer(topics.SETPOINTS, m.SETPOINTS)
        meas = p.reader(topics.MEASUREMENT, m.PLANT_MEASUREMENT, depth=100)
        p.announce()
        p.wait_matched({w: 1, meas: 1}, 30.0)
        sent = 0
        for offset in [0.0] * 5 + [1e6] + [0.0] * 5:
            got: list = []
            deadline = time.monotonic() + 5.0
            while not got and time.monotonic() < deadline:
                p.wait(0.05)
                got = meas.take()
            if not got:
                raise TimeoutError("no measurement from the plant")
            w.publish(m.make(m.SETPOINTS, m.stamp_ns(got[-1]) * 1e-9 + offset, g_ref=0.7, p_g_ref=0.8,
                             source="test"))
            sent += 1
            time.sleep(0.02)
        w.wait_for_acks(5.0)
        return sent
    finally:
        p.close()


def test_a_node_started_by_hand_rejects_a_far_future_stamp(tmp_path):
    """Without the launcher's common start, the node checks stamps against its own clock plus
    the offset its input's first message showed: a far-future message (claiming the lone
    node's run id "") is rejected and the good ones around it are taken."""
    from test_dds_support import NodeProcess, in_child

    plant = NodeProcess("plant_simulator", tmp_path, "--scenario", "steady-open-loop", "--clock", "realtime",
                        "--duration", "15", "--discovery-timeout", "0")
    try:
        plant.wait_ready()
        assert in_child(f"{__name__}.publish_around_a_future_stamp", timeout_s=120.0) == 11
        # the probe's setpoints stop: stale past the plant's limit, so `vshp node` exits 4
        assert plant.wait(90.0) == 4
        rep = plant.read_report()
        assert any(topics.SETPOINTS in r for r in rep["degraded"]["reasons"]), rep["degraded"]
    finally:
        plant.stop()
    inputs = rep["diagnostics"]["inputs"][topics.SETPOINTS]
    assert inputs["rejected_by_reason"] == {"future": 1}, inputs
    assert inputs["received"] == 10

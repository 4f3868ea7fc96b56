"""The process supervisor of the launchers (transport/supervisor.py), with real processes: small
`python -c` children that obey STOP or SIGINT, ignore SIGINT and SIGTERM, fork grandchildren,
exit early or die; and a supervisor process that is itself SIGKILLed. The tests check what
happened to the processes (exit statuses, who is still running, messages), not how long it took;
their waits are bounded only so that a defect fails instead of hanging."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import vshp_ros
from vshp_ros.transport import supervisor as sv
from vshp_ros.transport.supervisor import ChildProcess, Exit, LaunchError, Supervisor, Terminated, child_env

PY = sys.executable
FAST = {"sigterm_timeout_s": 0.3, "sigkill_timeout_s": 0.3}  # escalate quickly where a test wants it to

# exits 0 on a STOP line; 5 if stdin closes without one
OBEYS_STOP = """
import sys
print("VSHP_READY", flush=True)
for line in sys.stdin:
    if line.strip() == "STOP":
        print("stopping on STOP", file=sys.stderr, flush=True)
        sys.exit(0)
sys.exit(5)
"""
# exits 0 on SIGINT
OBEYS_SIGINT = """
import signal, sys, time
def on_int(*_):
    print("stopping on SIGINT", file=sys.stderr, flush=True)
    sys.exit(0)
signal.signal(signal.SIGINT, on_int)
print("VSHP_READY", flush=True)
while True:
    time.sleep(0.05)
"""
# says so on SIGINT and SIGTERM, and carries on: only SIGKILL ends it
STUBBORN = """
import signal, sys, time
for sig in (signal.SIGINT, signal.SIGTERM):
    signal.signal(sig, lambda s, _f: print(f"ignored {signal.Signals(s).name}", file=sys.stderr, flush=True))
print("VSHP_READY", flush=True)
while True:
    time.sleep(0.05)
"""
# ignores SIGINT; SIGTERM ends it (the default action)
ENDS_ON_SIGTERM = """
import signal, time
signal.signal(signal.SIGINT, signal.SIG_IGN)
print("VSHP_READY", flush=True)
while True:
    time.sleep(0.05)
"""
# starts a stubborn grandchild in its own process group, then obeys SIGINT (Python's default)
WITH_GRANDCHILD = f"""
import subprocess, sys, time
gc = subprocess.Popen([sys.executable, "-c", {STUBBORN!r}], stdout=subprocess.PIPE)
assert gc.stdout.readline().strip() == b"VSHP_READY"
print("GRANDCHILD", gc.pid, flush=True)
print("VSHP_READY", flush=True)
while True:
    time.sleep(0.05)
"""


def alive(pid: int) -> bool:
    """Whether process `pid` exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[1].split()[0] != b"Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


def wait_until(cond, timeout_s: float = 30.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} not reached within {timeout_s} s")
        time.sleep(0.02)


def grandchild_pid(child: ChildProcess) -> int:
    return next(int(line.split()[1]) for line in child.status_lines if line.startswith("GRANDCHILD"))


def start(tmp_path: Path, name: str, script: str, **options) -> ChildProcess:
    return ChildProcess(name, [PY, "-c", script], tmp_path / f"{name}.log", protocol=True, **options)


# -- stopping one child ----------------------------------------------------------------------------
def test_a_child_that_obeys_stop_exits_by_itself(tmp_path):
    c = start(tmp_path, "node", OBEYS_STOP, stop_request="STOP")
    c.ready.wait(60)
    assert c.ready.is_set()
    c.stop()
    assert c.returncode == 0  # the STOP line, not a signal, ended it
    assert "stopping on STOP" in (tmp_path / "node.log").read_text()
    assert c.closed and c.gone()


def test_a_child_that_obeys_sigint_exits_by_itself(tmp_path):
    c = start(tmp_path, "node", OBEYS_SIGINT)  # SIGINT is the default polite request, as in ros2/launch
    c.ready.wait(60)
    c.stop()
    assert c.returncode == 0
    assert "stopping on SIGINT" in (tmp_path / "node.log").read_text()


def test_sigterm_follows_when_the_polite_request_is_ignored(tmp_path):
    c = start(tmp_path, "node", ENDS_ON_SIGTERM, **FAST)
    c.ready.wait(60)
    c.stop()
    assert c.returncode == -signal.SIGTERM


def test_without_a_polite_request_stop_starts_with_sigterm(tmp_path):
    c = start(tmp_path, "node", ENDS_ON_SIGTERM, stop_request=None, sigterm_timeout_s=60.0)
    c.ready.wait(60)
    c.stop()  # with a polite request this would wait sigterm_timeout_s first; the status shows SIGTERM ended it
    assert c.returncode == -signal.SIGTERM


def test_a_child_that_ignores_sigint_and_sigterm_is_sigkilled(tmp_path):
    c = start(tmp_path, "node", STUBBORN, **FAST)
    c.ready.wait(60)
    assert c.stop() == []
    assert c.returncode == -signal.SIGKILL
    assert not alive(c.pid)
    text = (tmp_path / "node.log").read_text()
    assert text.index("ignored SIGINT") < text.index("ignored SIGTERM")  # polite, then SIGTERM, then SIGKILL


def test_a_grandchild_in_the_process_group_is_stopped_too(tmp_path):
    c = start(tmp_path, "launcher_of_two", WITH_GRANDCHILD, **FAST)
    c.ready.wait(60)
    gc = grandchild_pid(c)
    assert alive(gc)
    c.stop()  # the child exits on SIGINT; its grandchild ignores SIGINT and SIGTERM
    assert c.returncode is not None
    assert not alive(gc)
    assert "ignored SIGTERM" in (tmp_path / "launcher_of_two.log").read_text()


def test_stop_is_idempotent_and_closes_the_log(tmp_path):
    c = start(tmp_path, "node", OBEYS_STOP, stop_request="STOP")
    c.ready.wait(60)
    c.stop()
    c.stop()
    assert c.closed and c._log.closed
    assert c.returncode == 0


def test_a_command_that_cannot_start_names_the_process(tmp_path):
    with pytest.raises(LaunchError, match="kalman_filter could not be started"):
        ChildProcess("kalman_filter", [str(tmp_path / "no-such-program")], tmp_path / "kf.log")


# -- the line protocol -------------------------------------------------------------------------------
def test_the_line_protocol_sets_the_fields_and_other_lines_go_to_the_log(tmp_path):
    script = ("import sys\nfor line in ('VSHP_READY', 'VSHP_PROGRESS 1 2', 'plant says hello', 'VSHP_PROGRESS 2 2', "
              "'VSHP_DONE'):\n    print(line, flush=True)\nprint('to stderr', file=sys.stderr, flush=True)\n"
              "assert sys.stdin.readline() == 'GO 1.5\\n'\n")
    c = start(tmp_path, "plant_simulator", script, expect_exit=Exit.AFTER_DONE)
    c.send("GO 1.5")
    assert c.wait(60) == 0
    assert c.finished()
    assert c.ready.is_set() and c.done and c.progress == (2, 2)
    assert list(c.status_lines) == ["plant says hello"]
    c.stop()
    text = (tmp_path / "plant_simulator.log").read_text()
    assert "plant says hello" in text and "to stderr" in text and "VSHP_PROGRESS" not in text


def test_without_the_protocol_stdout_goes_to_the_log(tmp_path):
    c = ChildProcess("vshp_recorder", [PY, "-c", "print('hello from stdout')"], tmp_path / "rec.log")
    assert c.wait(60) == 0
    c.stop()
    assert "hello from stdout" in (tmp_path / "rec.log").read_text()
    assert not c.ready.is_set() and list(c.status_lines) == []


# -- failures of the run -------------------------------------------------------------------------------
def test_an_early_exit_fails_the_run_with_the_name_and_log_tail(tmp_path):
    with Supervisor() as sup:
        sup.start("plant_simulator", [PY, "-c", STUBBORN], tmp_path / "plant.log", protocol=True, **FAST)
        sup.start("kalman_filter", [PY, "-c", "import sys; print('boom: bad input', file=sys.stderr); sys.exit(3)"],
                  tmp_path / "kf.log")
        with pytest.raises(LaunchError, match=r"(?s)kalman_filter exited early \(exit status 3\).*kf\.log.*boom"):
            sup.follow(lambda: False, limit_s=60.0)
        failed, why = sup.first_failure()
        assert failed.name == "kalman_filter" and why == "exited early"
    assert all(not alive(p) for p in sup.pids().values())


def test_a_killed_child_died(tmp_path):
    with Supervisor() as sup:
        c = sup.start("plant_simulator", [PY, "-c", STUBBORN], tmp_path / "plant.log", protocol=True, **FAST)
        sup.wait_ready()
        os.kill(c.pid, signal.SIGKILL)
        wait_until(lambda: c.returncode is not None, what="the child's exit")
        assert sup.first_failure() == (c, "died")


def test_exit_zero_without_done_is_a_stop_before_the_end(tmp_path):
    with Supervisor() as sup:
        sup.start("vsg_controller", [PY, "-c", "print('VSHP_PROGRESS 1 9', flush=True)"], tmp_path / "vsg.log",
                  protocol=True, expect_exit=Exit.AFTER_DONE)
        with pytest.raises(LaunchError, match=r"vsg_controller stopped before the end of the run \(exit status 0\)"):
            sup.follow(lambda: False, limit_s=60.0)


def test_a_recorder_that_exits_before_stop_fails_the_run_and_not_after(tmp_path):
    with Supervisor() as sup:
        rec = sup.start("recorder", [PY, "-c", OBEYS_STOP], tmp_path / "rec.log", protocol=True, stop_request="STOP",
                        expect_exit=Exit.NEVER)
        sup.wait_ready()
        rec._close_stdin()  # it exits 5: the launcher did not ask it to
        wait_until(lambda: rec.returncode is not None, what="the recorder's exit")
        assert sup.first_failure() == (rec, "exited early")
    with Supervisor() as sup:
        rec = sup.start("recorder", [PY, "-c", OBEYS_STOP], tmp_path / "rec2.log", protocol=True, stop_request="STOP",
                        expect_exit=Exit.NEVER)
        sup.wait_ready()
        rec.request_stop()
        assert rec.wait(60) == 0
        assert sup.first_failure() is None


def test_follow_relays_progress_and_returns_when_the_run_is_done(tmp_path):
    script = ("import time\nfor k in (1, 2):\n    print(f'VSHP_PROGRESS {k} 2', flush=True)\n    time.sleep(0.1)\n"
              "print('VSHP_DONE', flush=True)\n")
    seen: list[tuple[int, int]] = []
    with Supervisor() as sup:
        plant = sup.start("plant_simulator", [PY, "-c", script], tmp_path / "plant.log", protocol=True,
                          expect_exit=Exit.AFTER_DONE)
        sup.follow(plant.finished, limit_s=60.0, progress=lambda k, n: seen.append((k, n)), source=plant)
    assert seen[-1] == (2, 2) and set(seen) <= {(1, 2), (2, 2)}


def test_follow_names_who_is_still_running_at_its_limit(tmp_path):
    with Supervisor(**FAST) as sup:
        sup.start("mpc_controller", [PY, "-c", STUBBORN], tmp_path / "mpc.log", protocol=True)
        with pytest.raises(LaunchError, match="the run did not end within 0 s; still running: mpc_controller"):
            sup.follow(lambda: False, limit_s=0.2)


def test_wait_ready_names_who_is_not_ready(tmp_path):
    with Supervisor(**FAST) as sup:
        sup.start("pll_estimator", [PY, "-c", OBEYS_SIGINT], tmp_path / "pll.log", protocol=True)
        sup.start("slowpoke", [PY, "-c", "import sys, time; print('still discovering', file=sys.stderr, "
                               "flush=True); time.sleep(60)"], tmp_path / "slow.log", protocol=True)
        with pytest.raises(LaunchError, match=r"(?s)not ready after 1 s: slowpoke;.*still discovering"):
            sup.wait_ready(timeout_s=1.0)


def test_wait_ready_fails_on_an_exit_during_start_up(tmp_path):
    with Supervisor() as sup:
        sup.start("kalman_filter", [PY, "-c", "import sys; sys.exit(1)"], tmp_path / "kf.log", protocol=True)
        with pytest.raises(LaunchError, match=r"kalman_filter exited during start-up \(exit status 1\)"):
            sup.wait_ready()


# -- the context manager and signals -----------------------------------------------------------------
def test_the_context_manager_leaves_no_process_behind_on_an_exception(tmp_path):
    with pytest.raises(RuntimeError, match="launcher bug"), Supervisor(**FAST) as sup:
        sup.start("stubborn", [PY, "-c", STUBBORN], tmp_path / "a.log", protocol=True)
        parent = sup.start("parent", [PY, "-c", WITH_GRANDCHILD], tmp_path / "b.log", protocol=True)
        sup.start("obedient", [PY, "-c", OBEYS_STOP], tmp_path / "c.log", protocol=True, stop_request="STOP")
        sup.wait_ready()
        pids = [*sup.pids().values(), grandchild_pid(parent)]
        assert all(alive(p) for p in pids)
        raise RuntimeError("launcher bug")
    assert not any(alive(p) for p in pids)
    assert sup["stubborn"].returncode == -signal.SIGKILL and sup["obedient"].returncode == 0
    assert all(c.closed for c in sup.children)


def test_sigterm_inside_the_context_manager_stops_every_child(tmp_path):
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Terminated), Supervisor(**FAST) as sup:
        c = sup.start("node", [PY, "-c", STUBBORN], tmp_path / "a.log", protocol=True)
        sup.wait_ready()
        assert signal.getsignal(signal.SIGTERM) not in (signal.SIG_DFL, before)  # or the kill below ends pytest
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(30)  # interrupted by the handler
    assert not alive(c.pid)
    assert signal.getsignal(signal.SIGTERM) == before


def test_an_interrupt_while_stopping_sigkills_at_once(tmp_path):
    c = start(tmp_path, "node", STUBBORN, sigterm_timeout_s=120.0, sigkill_timeout_s=120.0)
    c.ready.wait(60)

    def second_ctrl_c(_signum, _frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGALRM, second_ctrl_c)
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.5)  # while stop() waits for the polite request
        with pytest.raises(KeyboardInterrupt):
            c.stop()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    assert c.returncode == -signal.SIGKILL
    assert not alive(c.pid) and c.closed


def test_stop_all_stops_every_child_of_a_mixed_set(tmp_path):
    sup = Supervisor(**FAST)
    sup.start("recorder", [PY, "-c", OBEYS_STOP], tmp_path / "r.log", protocol=True, stop_request="STOP")
    sup.start("plant_simulator", [PY, "-c", STUBBORN], tmp_path / "p.log", protocol=True)
    sup.start("vsg_controller", [PY, "-c", ENDS_ON_SIGTERM], tmp_path / "v.log", protocol=True)
    sup.wait_ready()
    assert sup.stop_all() == {}
    assert [c.returncode for c in sup.children] == [0, -signal.SIGKILL, -signal.SIGTERM]
    assert not any(alive(p) for p in sup.pids().values())


# reads no stdin: only PR_SET_PDEATHSIG can end it
SLEEPER = "import time; print('VSHP_READY', flush=True); time.sleep(120)"
# ignores SIGTERM, the death signal: only its stdin closing can end it
READS_STDIN = ("import signal, sys; signal.signal(signal.SIGTERM, signal.SIG_IGN); print('VSHP_READY', flush=True); "
               "sys.stdin.read()")


@pytest.mark.parametrize("orphan", [SLEEPER, READS_STDIN], ids=["pdeathsig", "stdin-closing"])
def test_a_child_dies_with_its_supervisor_when_that_is_sigkilled(tmp_path, orphan):
    script = ("import sys, time\nfrom pathlib import Path\nfrom vshp_ros.transport.supervisor import ChildProcess\n"
              "c = ChildProcess('orphan', [sys.executable, '-c', sys.argv[2]], Path(sys.argv[1]), protocol=True)\n"
              "assert c.ready.wait(60)\nprint(c.pid, flush=True)\ntime.sleep(120)\n")
    boss = subprocess.Popen([PY, "-c", script, str(tmp_path / "orphan.log"), orphan], stdout=subprocess.PIPE,
                            env=child_env())
    try:
        pid = int(boss.stdout.readline())
        assert alive(pid)
        boss.kill()
        boss.wait(30)
        wait_until(lambda: not alive(pid), what="the orphan's end")
    finally:
        if boss.poll() is None:
            boss.kill()
            boss.wait()
    assert not alive(pid)


# -- the environment and the timeouts ------------------------------------------------------------------
def test_child_env_puts_the_package_root_first_and_one_blas_thread(monkeypatch):
    monkeypatch.setenv("PYTHONPATH", "/somewhere/else")
    monkeypatch.delenv("MKL_NUM_THREADS", raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")  # an explicit setting wins
    env = child_env({"ROS_DOMAIN_ID": "177"})
    root = Path(vshp_ros.__file__).resolve().parent.parent
    assert env["PYTHONPATH"].split(os.pathsep) == [str(root), "/somewhere/else"]
    assert env["MKL_NUM_THREADS"] == "1" and env["OMP_NUM_THREADS"] == "3" and env["ROS_DOMAIN_ID"] == "177"


def test_stop_timeouts_default_to_ros2_launch_and_are_validated(tmp_path):
    c = ChildProcess("node", [PY, "-c", "pass"], tmp_path / "n.log")
    c.stop()
    assert (c.sigterm_timeout_s, c.sigkill_timeout_s) == (sv.SIGTERM_TIMEOUT_S, sv.SIGKILL_TIMEOUT_S) == (5.0, 5.0)
    with pytest.raises(ValueError, match="node: stop timeouts must be >= 0"):
        ChildProcess("node", [PY, "-c", "pass"], tmp_path / "n.log", sigterm_timeout_s=-1.0)


# -- with a real dds node (`vshp node ... --control stdin`), as the dds launcher will run it ----------
def dds_node(sup: Supervisor, tmp_path: Path, clock: str) -> ChildProcess:
    from test_dds_support import dds_env

    report = tmp_path / "plant_simulator.json"
    return sup.start("plant_simulator", [PY, "-m", "vshp_ros.cli", "node", "plant_simulator", "--backend", "dds",
                                         "--scenario", "steady-open-loop", "--clock", clock, "--duration", "2",
                                         "--discovery-timeout", "0", "--control", "stdin", "--report", str(report)],
                     tmp_path / "plant_simulator.log", child_env(dds_env()), protocol=True, stop_request="STOP",
                     expect_exit=Exit.AFTER_DONE, report_path=report)


def test_a_dds_node_runs_to_its_end_under_the_supervisor(tmp_path):
    seen: list[tuple[int, int]] = []
    with Supervisor() as sup:
        plant = dds_node(sup, tmp_path, "sync")
        sup.wait_ready()
        plant.send(f"GO {time.time()!r}")
        sup.follow(plant.finished, limit_s=120.0, progress=lambda k, n: seen.append((k, n)), source=plant)
    assert plant.returncode == 0 and plant.done and plant.report()["completed"] is True
    k, n = seen[-1]
    assert k == n > 0  # the last tick's progress is relayed


def test_a_dds_node_stops_cleanly_on_stop_mid_run(tmp_path):
    with Supervisor() as sup:
        plant = dds_node(sup, tmp_path, "realtime")
        sup.wait_ready()
        plant.send(f"GO {time.time()!r}")
        wait_until(lambda: plant.progress[0] > 0, what="the first ticks")
    assert plant.returncode == 0  # the STOP line, not a signal, ended it
    assert plant.report()["completed"] is False


def test_status_lines_reach_on_status_and_the_reports_error_is_quoted(tmp_path):
    """The dds launcher shows a node's VSHP_WARN lines on stderr through on_status, and a
    failure message quotes the error the child's report names."""
    script = ("import json, sys; print('VSHP_WARN 3 sync timeouts', flush=True); print('plain', flush=True); "
              f"open({str(tmp_path / 'rep.json')!r}, 'w')"
              ".write(json.dumps({'error': 'SyncTimeoutsExceeded: 3 > 0'})); "
              "sys.exit(1)")
    seen: list[str] = []
    with Supervisor(handle_sigterm=False) as sup:
        c = sup.start("vsg_controller", [PY, "-c", script], tmp_path / "vsg.log", protocol=True,
                      expect_exit=Exit.AFTER_DONE, report_path=tmp_path / "rep.json", on_status=seen.append)
        with pytest.raises(LaunchError, match=r"vsg_controller exited early \(exit status 1\): SyncTimeoutsExceeded"):
            sup.follow(lambda: False, 60.0)
    assert seen == ["VSHP_WARN 3 sync timeouts", "plain"]
    assert "VSHP_WARN 3 sync timeouts" in c.log_path.read_text()

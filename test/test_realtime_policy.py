"""Realtime hygiene of a node process (issue 19 item 1, transport/realtime.py): the garbage
collector only in idle time, the causes a missed deadline is put down to, and `--rt-priority N`:
SCHED_FIFO and mlockall where the OS allows, a one-line refusal (exit 2) where it does not."""

from __future__ import annotations

import gc
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from vshp_ros.errors import InputError
from vshp_ros.transport import realtime as rt

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def policy():
    p = rt.GcPolicy("idle")
    yield p
    p.stop()
    gc.unfreeze()


def test_idle_mode_turns_automatic_collection_off_and_collects_only_with_time_to_spare(policy):
    policy.start()
    assert not gc.isenabled()
    junk = []
    for _ in range(5 * gc.get_threshold()[0]):  # container objects: a young collection is due
        a = []
        a.append(a)  # a cycle only the collector frees
        junk.append(a)
    del junk, a
    assert gc.get_count()[0] >= gc.get_threshold()[0]
    policy.idle(rt.IDLE_GC_MIN_S / 2)  # the next step is too close
    assert policy.idle_collections == 0 and policy.pauses_ms.total == 0
    policy.idle(0.05)
    assert policy.idle_collections == 1 and policy.pauses_ms.total == 1 and policy.total_ms > 0
    assert gc.get_count()[0] < gc.get_threshold()[0]
    policy.idle(0.05)  # nothing due now
    assert policy.idle_collections == 1
    rep = policy.report()
    assert rep["mode"] == "idle" and rep["collections"] == 1 and rep["pause_ms"]["n"] == 1


def test_auto_mode_leaves_python_collecting_and_times_it():
    p = rt.GcPolicy("auto")
    try:
        p.start()
        assert gc.isenabled()
        p.idle(1.0)
        assert p.idle_collections == 0
        gc.collect()
        assert p.pauses_ms.total == 1
    finally:
        p.stop()
        gc.unfreeze()
    with pytest.raises(InputError, match="gc mode 'sometimes'"):
        rt.GcPolicy("sometimes")


@pytest.mark.parametrize(("late_ms", "gc_ms", "preempted", "cause"), [
    (0.1, 2.0, True, "gc_pause"),
    (6.0, 0.0, True, "late_wakeup"),
    (1.0, 0.0, True, "preempted"),
    (1.0, 0.0, False, "long_step"),
])
def test_a_missed_deadline_is_put_down_to_its_cause(late_ms, gc_ms, preempted, cause):
    assert rt.miss_cause(late_ms, gc_ms, preempted, period_ms=10.0) == cause
    assert cause in rt.MISS_CAUSES


@pytest.mark.parametrize("bad", [-1, 100, 2.5, True, "50"])
def test_a_priority_outside_sched_fifo_is_refused(bad):
    with pytest.raises(InputError, match="--rt-priority"):
        rt.check_rt_priority(bad)
    assert rt.check_rt_priority(0) == 0 and rt.check_rt_priority(50) == 50


ENV = {**os.environ, "PYTHONPATH": str(REPO)}


def _python(code: str, prefix: list[str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([*(prefix or []), sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, cwd=REPO, env=ENV)


#: root without CAP_SYS_NICE and CAP_IPC_LOCK (an unprivileged container, a plain user)
NO_RT = ["setpriv", "--bounding-set", "-sys_nice,-ipc_lock", "--inh-caps", "-sys_nice,-ipc_lock", "--"]
needs_setpriv = pytest.mark.skipif(shutil.which("setpriv") is None or os.geteuid() != 0,
                                   reason="needs root and setpriv to drop CAP_SYS_NICE")


def test_where_the_os_allows_it_the_process_runs_sched_fifo_with_locked_memory():
    res = _python("import os\nfrom vshp_ros.transport.realtime import apply_rt_priority\n"
                  "apply_rt_priority(10)\nprint(os.sched_getscheduler(0) == os.SCHED_FIFO, "
                  "os.sched_getparam(0).sched_priority)\n"
                  "print([l for l in open('/proc/self/status') if l.startswith('VmLck')][0].split()[1])")
    if res.returncode != 0:
        pytest.skip(f"this OS refuses SCHED_FIFO here: {res.stderr.strip().splitlines()[-1]}")
    fifo, locked = res.stdout.splitlines()
    assert fifo == "True 10"
    assert int(locked) > 0  # kB locked by mlockall


@needs_setpriv
def test_where_the_os_refuses_it_is_one_line_and_exit_2():
    res = _python("import sys\nfrom vshp_ros.transport.realtime import apply_rt_priority\n"
                  "from vshp_ros.errors import InputError\ntry:\n    apply_rt_priority(50)\n"
                  "except InputError as e:\n    print(e)\n    sys.exit(2)\n", NO_RT)
    assert res.returncode == 2, res.stderr
    assert res.stdout.count("\n") == 1 and "--rt-priority 50: the OS refused SCHED_FIFO" in res.stdout


@needs_setpriv
def test_vshp_run_refuses_before_any_node_starts(tmp_path):
    res = subprocess.run([*NO_RT, sys.executable, "-m", "vshp_ros.cli", "run", "steady", "--backend", "dds",
                          "--clock", "realtime", "--duration", "1", "--rt-priority", "50",
                          "--out", str(tmp_path / "r")],
                         capture_output=True, text=True, timeout=120, cwd=REPO, env=ENV)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "--rt-priority 50: the OS refused SCHED_FIFO" in lines[0], res.stderr
    assert not (tmp_path / "r").exists() and not (tmp_path / "r.partial").exists()


def test_vshp_run_refuses_rt_priority_in_process(tmp_path):
    res = subprocess.run([sys.executable, "-m", "vshp_ros.cli", "run", "steady", "--duration", "1",
                          "--rt-priority", "50", "--out", str(tmp_path / "r")],
                         capture_output=True, text=True, timeout=120, cwd=REPO, env=ENV)
    assert res.returncode == 2 and "for the distributed backends" in res.stderr

"""One process supervisor for the launchers of the dds and the rclpy transports.

A launcher runs every node (and a recorder) as its own OS process (docs/architecture.md §2).
`ChildProcess` is one of them: started with an environment in its own process group (a new
session), dying with its parent (PR_SET_PDEATHSIG, and its stdin closing), its stderr in its
log, its stdout either in the log too or read as the launcher's line protocol:

    VSHP_READY           peers matched, ready for "GO <t0>"        -> .ready (an Event)
    VSHP_PROGRESS k n    tick k of n done                          -> .progress == (k, n)
    VSHP_DONE            the last tick is done                     -> .done
    anything else        a status line                             -> .status_lines and the log

`stop()` ends it as ros2/launch ends a process (`ExecuteLocal._shutdown_process`): a polite
request first (a STOP line on stdin or SIGINT to the process, configurable), SIGTERM after
`sigterm_timeout_s`, SIGKILL after `sigkill_timeout_s` more. Unlike ros2/launch, which signals
the process alone, SIGTERM and SIGKILL go to the whole process group, so grandchildren end too.
It returns once nothing of the group is left (or, for a process that even SIGKILL does not end,
says so), and closes the log. A second interrupt while stopping SIGKILLs at once.

`Supervisor` holds a run's children: start, wait until all are ready (naming who is not),
follow the run (relaying progress, failing on the first child that exits early, with its name
and log tail), and stop them all on the way out, in reverse start order and concurrently, so
stopping N children takes the timeouts once, not N times. As a context manager it also turns
SIGTERM into KeyboardInterrupt, so the children are stopped on every way out. Every failure is
a `LaunchError` whose message names the process and quotes its log.

Linux only (prctl, /proc). Timeout defaults: `transport/timeouts.py`.
"""

from __future__ import annotations

import contextlib
import ctypes
import enum
import functools
import json
import logging
import os
import signal
import subprocess
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import vshp_ros

from ..errors import RunError
from .logs import log_tail
from .timeouts import (
    KILL_REAP_TIMEOUT_S,
    POLL_S,
    READY_TIMEOUT_S,
    SIGKILL_TIMEOUT_S,
    SIGTERM_TIMEOUT_S,
)

log = logging.getLogger("vshp_ros.supervisor")

READY, PROGRESS, DONE = "VSHP_READY", "VSHP_PROGRESS", "VSHP_DONE"
#: the polite request of a dds process (`vshp node --control stdin`, the dds recorder)
STOP_LINE = "STOP"
#: status lines kept in memory per child (all of them also go to its log)
STATUS_LINES_KEPT = 1000
_PR_SET_PDEATHSIG = 1  # linux/prctl.h

__all__ = [
    "STOP_LINE", "ChildProcess", "Exit", "LaunchError", "Supervisor", "Terminated", "child_env", "sigterm_raises",
    "stop_together",
]


class LaunchError(RunError):
    """A process-based run failed; the message names the process and quotes its log.
    `failure`: what the launcher knows of it (phase, each process's exit status and report,
    the bag's state), for the orchestrator's failure.json, the only one written."""

    def __init__(self, message: str, failure: dict[str, Any] | None = None):
        super().__init__(message)
        self.failure: dict[str, Any] = dict(failure or {})


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled like Ctrl-C: every child is stopped on the way out."""


class Exit(enum.Enum):
    """How a child is expected to end; decides whether its exit is a failure of the run."""

    #: runs until stopped (a recorder): any exit before stop() fails the run
    NEVER = "never"
    #: ends by itself with status 0 after printing VSHP_DONE (a dds node)
    AFTER_DONE = "after_done"
    #: ends by itself with status 0 (an rclpy node or recorder)
    ZERO = "zero"


def child_env(extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """This process's environment for a child: PYTHONPATH starts with the folder that holds
    the vshp_ros package (so a child imports the same code, also from a source checkout), and
    BLAS/OpenMP use one thread (one process per node already; thread pools in each would only
    fight for the cores; an explicit setting in the environment wins); then `extra`."""
    env = os.environ.copy()
    root = str(Path(vshp_ros.__file__).resolve().parent.parent)
    env["PYTHONPATH"] = os.pathsep.join([root] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    env.update(extra or {})
    return env


@functools.lru_cache(maxsize=1)
def _prctl() -> Callable[..., int] | None:
    """libc's prctl, looked up in the parent: the child, between fork and exec, only calls it."""
    try:
        return ctypes.CDLL("libc.so.6", use_errno=True).prctl
    except (OSError, AttributeError):
        return None


def _dies_with_parent(death_signal: int) -> Callable[[], None]:
    """A preexec_fn: the child gets `death_signal` when the thread that started it ends."""
    prctl = _prctl()
    parent = os.getpid()

    def setup() -> None:  # pragma: no cover - runs in the child, between fork and exec
        if prctl is not None:
            prctl(_PR_SET_PDEATHSIG, death_signal)
        if os.getppid() != parent:  # the parent died before prctl took effect
            os.kill(os.getpid(), death_signal)

    return setup


def _group_alive(pgid: int) -> bool:
    """Whether any process of group `pgid` is still running. Zombies do not count: an orphan's
    zombie waits for PID 1, which in a container may never reap it."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return bool(_group_pids(pgid))


def _group_pids(pgid: int) -> list[int]:
    """The running (not zombie) processes of group `pgid`, from /proc."""
    out = []
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            with open(f"/proc/{entry.name}/stat", "rb") as f:
                fields = f.read().rsplit(b")", 1)[1].split()  # after "pid (comm)": state ppid pgrp
        except (OSError, IndexError):
            continue  # gone meanwhile
        if int(fields[2]) == pgid and fields[0] != b"Z":
            out.append(int(entry.name))
    return out


class ChildProcess:
    """One child process: its process group, its log, its status lines, its report.

    Parameters
    ----------
    name: the process's name in messages (the node's name).
    cmd, env: the command and its environment (`child_env()` by default).
    log_path: the log (stderr, and stdout unless `protocol`); truncated at start.
    protocol: read stdout as the line protocol (see the module's docstring).
    stop_request: the polite request: a line for stdin (str: STOP_LINE for dds processes), or a
        signal to the process (SIGINT, the default, as ros2/launch sends), or None: stop()
        starts with SIGTERM.
    sigterm_timeout_s, sigkill_timeout_s: polite request -> SIGTERM -> SIGKILL (ros2/launch's
        `sigterm_timeout`, `sigkill_timeout`).
    death_signal: what the child gets when the thread that started it ends (PR_SET_PDEATHSIG).
        Start children from a thread that lives as long as the run, e.g. the main thread.
    expect_exit: how the child is expected to end (`Exit`), for `failure_reason()`.
    ok_exit: the exit statuses of an expected end (a dds node's 4: done, degraded; the
        launcher judges the run's health from the reports).
    report_path: where the child writes its JSON report, for `report()`; its "error", if any,
        is quoted by `failure()`.
    on_status: called (in the reader thread) with every status line of the protocol, e.g. to
        show a node's `VSHP_WARN` lines to the operator.
    """

    def __init__(self, name: str, cmd: Sequence[str], log_path: Path, env: Mapping[str, str] | None = None, *,
                 protocol: bool = False, stop_request: str | signal.Signals | None = signal.SIGINT,
                 sigterm_timeout_s: float = SIGTERM_TIMEOUT_S,
                 sigkill_timeout_s: float = SIGKILL_TIMEOUT_S, death_signal: int = signal.SIGTERM,
                 expect_exit: Exit = Exit.ZERO, report_path: Path | None = None,
                 on_status: Callable[[str], None] | None = None, ok_exit: tuple[int, ...] = (0,)):
        if sigterm_timeout_s < 0 or sigkill_timeout_s < 0:
            raise ValueError(f"{name}: stop timeouts must be >= 0, got {sigterm_timeout_s}, {sigkill_timeout_s}")
        self.name, self.cmd, self.log_path, self.report_path = name, list(cmd), Path(log_path), report_path
        self.env = env
        #: what started it, for a restart with the same (Supervisor.restart)
        self.options = dict(protocol=protocol, stop_request=stop_request, sigterm_timeout_s=sigterm_timeout_s,
                            sigkill_timeout_s=sigkill_timeout_s, death_signal=death_signal,
                            expect_exit=expect_exit, report_path=report_path, on_status=on_status,
                            ok_exit=ok_exit)
        self.ok_exit = ok_exit
        self.protocol, self.expect_exit, self.on_status = protocol, expect_exit, on_status
        self.stop_request = stop_request
        self.sigterm_timeout_s, self.sigkill_timeout_s = sigterm_timeout_s, sigkill_timeout_s
        self.ready = threading.Event()
        self.done = False
        self.progress = (0, 0)
        self.status_lines: deque[str] = deque(maxlen=STATUS_LINES_KEPT)
        self.stop_requested = False
        self.closed = False
        #: pids of the group still running after SIGKILL (normally empty; see stop())
        self.left_running: list[int] = []
        self._log = open(self.log_path, "wb", buffering=0)  # noqa: SIM115 - open for the child's lifetime
        try:
            self.proc = subprocess.Popen(
                self.cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE if protocol else self._log,
                stderr=self._log, env=dict(env) if env is not None else child_env(), start_new_session=True,
                preexec_fn=_dies_with_parent(int(death_signal)))
        except (OSError, subprocess.SubprocessError) as err:
            self._log.close()
            self.closed = True
            raise LaunchError(f"{name} could not be started ({self.cmd[0]}): {err}") from None
        self.pid = self.proc.pid
        self._reader: threading.Thread | None = None
        if protocol:
            self._reader = threading.Thread(target=self._read, name=f"{name}-stdout", daemon=True)
            self._reader.start()

    def __repr__(self) -> str:
        return f"ChildProcess({self.name!r}, pid={self.pid}, returncode={self.returncode})"

    # -- the line protocol ----------------------------------------------------------------------
    def _read(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            line = raw.decode(errors="replace").rstrip("\r\n")
            parts = line.split()
            word = parts[0] if parts else ""
            if word == READY:
                self.ready.set()
            elif word == PROGRESS and len(parts) == 3 and parts[1].isdigit() and parts[2].isdigit():
                self.progress = (int(parts[1]), int(parts[2]))
            elif word == DONE:
                self.done = True
            else:
                self.status_lines.append(line)
                with contextlib.suppress(OSError, ValueError):  # the log closed under a stray writer
                    self._log.write(raw if raw.endswith(b"\n") else raw + b"\n")
                if self.on_status is not None:
                    try:
                        self.on_status(line)
                    except Exception:  # a broken callback must not stop the reading (the child would block)
                        log.exception("%s: on_status failed", self.name)

    def send(self, line: str) -> None:
        """One line to the child's stdin; a child that has gone is not an error."""
        try:
            assert self.proc.stdin is not None
            self.proc.stdin.write((line + "\n").encode())
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError, ValueError):
            pass

    # -- state ------------------------------------------------------------------------------------
    @property
    def returncode(self) -> int | None:
        """The exit status (negative: killed by that signal), or None while it runs."""
        return self.proc.poll()

    def wait(self, timeout_s: float | None = None) -> int | None:
        """The exit status once the process has exited, or None after `timeout_s`."""
        with contextlib.suppress(subprocess.TimeoutExpired):
            return self.proc.wait(timeout_s)
        return None

    def gone(self) -> bool:
        """The process has exited and nothing of its process group runs any more."""
        return self.proc.poll() is not None and not _group_alive(self.pid)

    def finished(self) -> bool:
        """It ended as expected (`expect_exit`): status 0, after VSHP_DONE where that is expected."""
        if self.returncode not in self.ok_exit or self.expect_exit is Exit.NEVER:
            return False
        if self.expect_exit is Exit.AFTER_DONE:
            if not self.done:
                self._drain()  # VSHP_DONE may still be in the pipe
            return self.done
        return True

    def failure_reason(self) -> str | None:
        """Why its exit fails the run ("died", "exited early", "stopped before the end of the
        run"), or None while it runs, once it has finished as expected, or after stop()."""
        rc = self.returncode
        if rc is None or self.stop_requested or self.finished():
            return None
        if rc < 0:
            return "died"
        if rc not in self.ok_exit or self.expect_exit is Exit.NEVER:
            return "exited early"
        return "stopped before the end of the run"

    def failure(self, what: str) -> str:
        """A message for the run's error: the process, what happened, the error its report
        names (if any), its log's last lines."""
        self._drain()
        error = self.report().get("error")
        said = f": {error}" if error else ""
        return (f"{self.name} {what} (exit status {self.returncode}){said}; "
                f"last lines of {self.log_path}:\n{log_tail(self.log_path)}")

    def report(self) -> dict[str, Any]:
        """The child's JSON report ({} if there is none, or none readable)."""
        if self.report_path is None:
            return {}
        try:
            return json.loads(Path(self.report_path).read_text())
        except (OSError, ValueError):
            return {}

    def _drain(self) -> None:
        """Once the child has exited: let the reader pass on its last lines."""
        if self._reader is not None and self.proc.poll() is not None:
            self._reader.join(1.0)

    # -- stopping ---------------------------------------------------------------------------------
    def request_stop(self) -> None:
        """The polite request (`stop_request`): the line on stdin, then stdin closes; or the
        signal to the process. From now on its exit is no failure of the run."""
        self.stop_requested = True
        if self.proc.poll() is not None:
            return
        if isinstance(self.stop_request, str):
            self.send(self.stop_request)
            self._close_stdin()
        elif self.stop_request is not None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                self.proc.send_signal(self.stop_request)

    def signal_group(self, sig: int) -> None:
        """`sig` to every process of the child's group (the child's pid is the group id)."""
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.pid, sig)

    def stop(self) -> list[int]:
        """Polite request, SIGTERM after sigterm_timeout_s, SIGKILL after sigkill_timeout_s, to
        the whole process group; returns once nothing of it runs, and closes the log. Returns
        the pids that even SIGKILL did not end (normally none; they are logged)."""
        return stop_together([self]).get(self.name, [])

    def _close_stdin(self) -> None:
        with contextlib.suppress(OSError, ValueError):
            if self.proc.stdin:
                self.proc.stdin.close()

    def _close(self) -> None:
        if self.closed:
            return
        self._close_stdin()
        self.proc.poll()
        if self._reader is not None:
            self._reader.join(1.0)
        self._log.close()
        self.closed = True


def stop_together(children: Sequence[ChildProcess]) -> dict[str, list[int]]:
    """Stop `children` concurrently, in their order: each gets the polite request, SIGTERM to its
    group after its own sigterm_timeout_s, SIGKILL after its sigkill_timeout_s; all within the
    longest of the timeouts, not their sum. Returns {name: pids} of what SIGKILL did not end."""
    todo = [c for c in children if not c.closed]
    left: dict[str, list[int]] = {}
    try:
        _escalate(todo)
    except BaseException:  # a second Ctrl-C or SIGTERM while stopping: SIGKILL now, never leave one running
        for c in todo:
            c.signal_group(signal.SIGKILL)
        for c in todo:
            c.wait(KILL_REAP_TIMEOUT_S)
        raise
    finally:
        for c in todo:
            if not c.closed and not c.gone():
                c.left_running = _group_pids(c.pid)
                left[c.name] = c.left_running
                log.warning("%s: process group %d still running after SIGKILL: %s", c.name, c.pid, c.left_running)
            c._close()
    return left


def _escalate(todo: Sequence[ChildProcess]) -> None:
    """The polite request to each, then SIGTERM, SIGKILL to the group of each past its timeouts,
    until nothing of them runs (or even SIGKILL has not helped within KILL_REAP_TIMEOUT_S)."""
    stage: dict[int, int] = {}
    deadline: dict[int, float] = {}
    now = time.monotonic()
    for c in todo:
        polite = c.stop_request is not None and c.proc.poll() is None
        c.request_stop()
        stage[id(c)], deadline[id(c)] = 0, now + (c.sigterm_timeout_s if polite else 0.0)
    while True:
        live = [c for c in todo if stage[id(c)] < 3 and not c.gone()]
        if not live:
            break
        now = time.monotonic()
        for c in live:
            if now < deadline[id(c)]:
                continue
            stage[id(c)] += 1
            if stage[id(c)] == 1:
                c.signal_group(signal.SIGTERM)
                deadline[id(c)] = now + c.sigkill_timeout_s
            elif stage[id(c)] == 2:
                c.signal_group(signal.SIGKILL)
                deadline[id(c)] = now + KILL_REAP_TIMEOUT_S
        time.sleep(POLL_S)


@contextlib.contextmanager
def sigterm_raises() -> Iterator[None]:
    """SIGTERM raises Terminated in the main thread, so `finally` clauses stop the children.
    Elsewhere (signals reach only the main thread) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: Any) -> None:
        raise Terminated(f"signal {signum}")

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


class Supervisor:
    """The children of one run.

        with Supervisor() as sup:
            rec = sup.start("recorder", [...], logs / "recorder.log", protocol=True, stop_request="STOP",
                            expect_exit=Exit.NEVER)
            ...
            sup.wait_ready()
            sup.follow(lambda: all(c.finished() for c in nodes), limit_s=..., progress=bar, source=plant)
        # every child stopped (reverse start order, concurrently), on every way out

    `defaults` are ChildProcess keyword arguments for every start() (e.g. the stop policy)."""

    def __init__(self, *, handle_sigterm: bool = True, **defaults: Any):
        self.children: list[ChildProcess] = []
        self.handle_sigterm = handle_sigterm
        self.defaults = defaults
        self._signals: contextlib.ExitStack | None = None

    def __enter__(self) -> Supervisor:
        self._signals = contextlib.ExitStack()
        if self.handle_sigterm:
            self._signals.enter_context(sigterm_raises())
        return self

    def __exit__(self, *_exc: object) -> None:
        try:
            self.stop_all()
        finally:
            if self._signals is not None:
                self._signals.close()
                self._signals = None

    def start(self, name: str, cmd: Sequence[str], log_path: Path, env: Mapping[str, str] | None = None,
              **options: Any) -> ChildProcess:
        """Start one child (ChildProcess's arguments; `defaults` fill in the rest)."""
        if any(c.name == name for c in self.children):
            raise ValueError(f"a child named {name!r} is already started")
        child = ChildProcess(name, cmd, log_path, env, **{**self.defaults, **options})
        self.children.append(child)
        return child

    def restart(self, name: str, log_path: Path) -> ChildProcess:
        """Start child `name` (which has exited) again, with the same command, environment and
        options, logging to `log_path`; it takes the old one's place (transport/restart.py)."""
        old = self[name]
        if old.returncode is None:
            raise ValueError(f"{name} is still running (pid {old.pid})")
        old._close()
        new = ChildProcess(name, old.cmd, log_path, old.env, **old.options)
        self.children[self.children.index(old)] = new
        return new

    def __getitem__(self, name: str) -> ChildProcess:
        for c in self.children:
            if c.name == name:
                return c
        raise KeyError(name)

    def pids(self) -> dict[str, int]:
        """{name: pid} of every child (for operators and tests)."""
        return {c.name: c.pid for c in self.children}

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S, children: Sequence[ChildProcess] | None = None) -> None:
        """Until every child of the protocol (or of `children`) has said VSHP_READY. Raises
        LaunchError when one exits meanwhile, or after `timeout_s` naming those not ready."""
        waiting = [c for c in (self.children if children is None else children) if c.protocol]
        deadline = time.monotonic() + timeout_s
        while not all(c.ready.is_set() for c in waiting):
            for c in waiting:
                if c.returncode is not None:
                    raise LaunchError(c.failure("exited during start-up"))
            if time.monotonic() > deadline:
                late = [c for c in waiting if not c.ready.is_set()]
                raise LaunchError(f"not ready after {timeout_s:.0f} s: {', '.join(c.name for c in late)}; "
                                  f"last lines of {late[0].log_path}:\n{log_tail(late[0].log_path)}")
            time.sleep(POLL_S)

    def first_failure(self) -> tuple[ChildProcess, str] | None:
        """The first child (in start order) whose exit fails the run, and why; or None."""
        for c in self.children:
            reason = c.failure_reason()
            if reason is not None:
                return c, reason
        return None

    def check(self) -> None:
        """Raise LaunchError for the first child whose exit fails the run."""
        failed = self.first_failure()
        if failed is not None:
            raise LaunchError(failed[0].failure(failed[1]))

    def follow(self, until: Callable[[], bool], limit_s: float, *,
               progress: Callable[[int, int], None] | None = None, source: ChildProcess | None = None,
               what: str = "the run did not end",
               recover: Callable[[ChildProcess, str], bool] | None = None) -> None:
        """Watch the run until `until()` is true: relay `source`'s VSHP_PROGRESS to `progress`
        (in this thread, whenever it changes); raise LaunchError on the first child whose exit
        fails the run, or after `limit_s`, naming the children still running. `recover(child,
        reason)`, asked at every poll while a child's exit would fail the run, returns True
        while it handles it (a restart, transport/restart.py)."""
        deadline = time.monotonic() + limit_s
        shown = (0, 0)

        def relay() -> None:
            nonlocal shown
            if progress is not None and source is not None and source.progress != shown:
                shown = source.progress
                progress(*shown)

        while True:
            relay()
            if recover is None:
                self.check()
            else:
                for c in list(self.children):
                    reason = c.failure_reason()
                    if reason is not None and not recover(c, reason):
                        raise LaunchError(c.failure(reason))
            if until():
                if source is not None:
                    source._drain()
                relay()
                return
            if time.monotonic() > deadline:
                running = [c.name for c in self.children if c.returncode is None]
                raise LaunchError(f"{what} within {limit_s:.0f} s; still running: {', '.join(running) or 'none'}")
            time.sleep(POLL_S)

    def stop_all(self) -> dict[str, list[int]]:
        """Stop every child: in reverse start order, concurrently (see stop_together)."""
        return stop_together(list(reversed(self.children)))

"""Helpers of the dds integration tests (no tests here).

Cyclone is pinned to loopback (docs/architecture.md §5) and every test session gets its own
ROS_DOMAIN_ID, derived from the pid. cyclonedds is never loaded in the pytest process (rclpy
may be): whatever talks DDS from the test side runs in a spawned child (`in_child`), and
every process a test starts is stopped by a fixture with timeouts.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

LOOPBACK_URI = (
    '<CycloneDDS><Domain id="any"><General><Interfaces><NetworkInterface name="lo"/></Interfaces>'
    "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
    "<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex><Peers><Peer address=\"localhost\"/></Peers>"
    "</Discovery></Domain></CycloneDDS>"
)
REPO = Path(__file__).resolve().parent.parent


def session_domain_id() -> int:
    """A domain of its own for this test session: 1..100 from the pid (ROS allows 0..101)."""
    return 1 + os.getpid() % 100


def dds_env() -> dict[str, str]:
    return {"CYCLONEDDS_URI": LOOPBACK_URI, "ROS_DOMAIN_ID": str(session_domain_id()),
            "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


@contextlib.contextmanager
def dds_environment() -> Iterator[dict[str, str]]:
    """Set the loopback URI and the session's domain in os.environ (children inherit it)."""
    old = {k: os.environ.get(k) for k in dds_env()}
    os.environ.update(dds_env())
    try:
        yield dds_env()
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _child_main(queue: Any, fn: str, args: tuple, env: dict[str, str]) -> None:
    os.environ.update(env)
    try:
        module, _, name = fn.rpartition(".")
        import importlib

        result = getattr(importlib.import_module(module), name)(*args)
        queue.put(("ok", json.dumps(result, default=float)))
    except BaseException as err:
        import traceback

        queue.put(("error", f"{type(err).__name__}: {err}\n{traceback.format_exc()}"))


def in_child(fn: str, *args: Any, timeout_s: float = 60.0) -> Any:
    """Call `module.function(*args)` in a fresh spawned process (where cyclonedds may load)
    and return its (JSON-able) result; the child is killed if it overruns."""
    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child_main, args=(queue, fn, args, dds_env()), daemon=True)
    proc.start()
    try:
        status, payload = queue.get(timeout=timeout_s)
    except Exception:
        raise AssertionError(f"{fn} did not answer within {timeout_s} s") from None
    finally:
        proc.join(5.0)
        if proc.is_alive():
            proc.kill()
            proc.join(5.0)
    if status != "ok":
        raise AssertionError(f"{fn} failed in the child process:\n{payload}")
    return json.loads(payload)


class Background:
    """A call running in a spawned child while the test goes on; `result()` collects it."""

    def __init__(self, fn: str, *args: Any):
        ctx = multiprocessing.get_context("spawn")
        self.queue = ctx.Queue()
        self.fn = fn
        self.proc = ctx.Process(target=_child_main, args=(self.queue, fn, args, dds_env()), daemon=True)
        self.proc.start()

    def result(self, timeout_s: float = 60.0) -> Any:
        try:
            status, payload = self.queue.get(timeout=timeout_s)
        except Exception:
            raise AssertionError(f"{self.fn} did not answer within {timeout_s} s") from None
        finally:
            self.stop()
        if status != "ok":
            raise AssertionError(f"{self.fn} failed in the child process:\n{payload}")
        return json.loads(payload)

    def stop(self) -> None:
        self.proc.join(5.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(5.0)


class NodeProcess:
    """`vshp node NAME --backend dds ...` as a test starts it by hand."""

    def __init__(self, name: str, tmp: Path, *args: str):
        self.name = name
        self.report = tmp / f"{name}.json"
        self.log = tmp / f"{name}.log"
        env = {**os.environ, **dds_env(), "PYTHONPATH": str(REPO)}
        self._log = open(self.log, "wb")  # noqa: SIM115 - open for the child's lifetime
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "vshp_ros.cli", "node", name, "--backend", "dds", "--report", str(self.report),
             *args], stdout=subprocess.PIPE, stderr=self._log, env=env, start_new_session=True)

    def wait_ready(self, timeout_s: float = 60.0) -> None:
        """Until the node printed VSHP_READY (its peers matched or its discovery wait ended)."""
        assert self.proc.stdout is not None
        deadline = time.monotonic() + timeout_s
        os.set_blocking(self.proc.stdout.fileno(), False)
        buf = b""
        while time.monotonic() < deadline:
            chunk = self.proc.stdout.read()
            if chunk:
                buf += chunk
                if b"VSHP_READY" in buf:
                    os.set_blocking(self.proc.stdout.fileno(), True)
                    return
            if self.proc.poll() is not None:
                raise AssertionError(f"{self.name} exited ({self.proc.returncode}):\n{self.log.read_text()}")
            time.sleep(0.05)
        raise AssertionError(f"{self.name} not ready within {timeout_s} s:\n{self.log.read_text()}")

    def wait(self, timeout_s: float = 60.0) -> int:
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{self.name} still running after {timeout_s} s") from None

    def stop(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(10.0)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10.0)
        if self.proc.stdout:
            self.proc.stdout.close()
        self._log.close()

    def read_report(self) -> dict[str, Any]:
        return json.loads(self.report.read_text())


def alive(pid: int) -> bool:
    """Whether a process with this pid still exists (and is not a zombie)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def wait_for(path: Path, timeout_s: float = 90.0) -> dict:
    """The JSON in `path`, once a process has written it."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            time.sleep(0.05)
    raise AssertionError(f"{path} did not appear within {timeout_s} s")


def wait_until(cond, timeout_s: float = 90.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} not reached within {timeout_s} s")
        time.sleep(0.05)


def start_run(request: Any) -> tuple[threading.Thread, dict]:
    """orchestrator.run(request) in a thread (for a test that injects a fault meanwhile): the
    thread and a dict that gets "run" (the RunResult) or "error" (what it raised)."""
    from vshp_ros.orchestrator import run

    result: dict = {}

    def orchestrate() -> None:
        try:
            result["run"] = run(request)
        except BaseException as err:
            result["error"] = err

    thread = threading.Thread(target=orchestrate)
    thread.start()
    return thread, result

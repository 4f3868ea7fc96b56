"""Run a scenario on a backend and write its outputs (docs/architecture.md §6).

`plan()` checks every input (flags, parameters, scenario, output folder, the backend's own
needs) and builds the nodes, writing nothing; `execute()` then takes the output folder's lock,
writes into `<out>.partial/` and renames it to `<out>/` only once timeseries.csv, metrics.json
and the plots are complete, so a folder named `<out>` is always a whole run. A run that fails
or is interrupted keeps `<out>.partial/` with what was recorded and a failure.json saying what
happened.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import socket
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

from .config import Config, resolve
from .errors import InputError, RunError
from .health import degraded
from .nodes.base import Node, normalize_namespace
from .nodes.registry import create_nodes
from .results import ResultStream, Timeseries, dump_json, write_metrics
from .settings.nodes import PlantSimulatorSettings
from .settings.scenario import MAX_DURATION_S, ScenarioSettings
from .transport.backend import BACKENDS, Backend, BackendJob, RunRequest, check_rtf, get_backend, normalise

Progress = Callable[[int, int], None]
CLOCKS = ("sync", "realtime")

__all__ = ["BACKENDS", "CLOCKS", "RunError", "RunInterrupted", "RunRequest", "RunResult", "execute", "plan", "run"]


class RunInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM during a run; `kept` is the folder holding what was recorded."""

    def __init__(self, kept: Path, detail: str = ""):
        self.kept = kept
        # a launcher's own account (what was interrupted, whether the bag was closed) names the
        # kept folder already; any other interrupt gets it named here
        kept_note = f"what was recorded is kept in {kept}/ (failure.json)"
        text = detail if str(kept) in detail else f"interrupted ({detail}); {kept_note}" if detail else \
            f"interrupted; {kept_note}"
        super().__init__(text)


@dataclass
class RunResult:
    out: Path
    metrics: dict[str, Any]
    wall_s: float

    @cached_property
    def timeseries(self) -> Timeseries:
        """timeseries.csv of the run, read on first use."""
        return Timeseries.read_csv(self.out / "timeseries.csv")


@dataclass
class RunPlan:
    """A run whose every input has been checked; nothing has been written yet."""

    request: RunRequest
    backend: Backend
    scenario: ScenarioSettings
    cfg: Config
    nodes: list[Node]
    duration_s: float
    n_ticks: int


def tick_s(cfg: Config) -> float:
    return cfg.node("plant_simulator", PlantSimulatorSettings).period_s


def hard_limits(cfg: Config, nodes: list[Node]) -> dict[str, float]:
    """The constraints the run must never violate, from the plant and the turbine controller."""
    conv = cfg.shared().plant.converter
    limits = {"p_g_min": conv.p_min, "p_g_max": conv.p_max, "g_ref_min": float("-inf"),
              "g_ref_max": float("inf"), "g_ref_rate_max_per_s": float("inf"), "setpoint_period_s": tick_s(cfg)}
    for node in nodes:
        limits.update(getattr(node, "hard_limits", dict)())
    return limits


# -- the output folder -------------------------------------------------------------------------
def partial_of(out: Path) -> Path:
    return out.with_name(out.name + ".partial")


def lock_of(out: Path) -> Path:
    return out.with_name(out.name + ".lock")


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and not p.is_symlink():
        p = p.parent
    return p


def check_out(out: Path, overwrite: bool) -> None:
    """`--out` can take a run: a folder (or nothing yet) in a writable place, not holding a
    finished or failed run unless --overwrite. Raises InputError naming --out; writes nothing
    (a probe folder is made and removed to test that the parent is writable)."""
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: is a file, not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise InputError(f"--out {out}: already holds a run; pass --overwrite or choose another --out")
    partial = partial_of(out)
    if partial.exists() and not overwrite:
        raise InputError(f"--out {out}: {partial} holds a failed or unfinished run (see its failure.json); "
                         "pass --overwrite or move it away")
    base = _nearest_existing(out.parent)
    if not base.is_dir():
        raise InputError(f"--out {out}: {base} is not a folder")
    try:
        probe = Path(base) / f".vshp-probe-{os.getpid()}"
        probe.mkdir()
        probe.rmdir()
    except OSError as err:
        raise InputError(f"--out {out}: cannot write in {base}: {err.strerror or err}") from None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextlib.contextmanager
def out_lock(out: Path) -> Any:
    """`<out>.lock` holds this process's pid and host while the run writes `<out>`: a second
    run into the same --out is refused (InputError) while the first runs. A lock left by a
    process that no longer exists on this host is stale and taken over."""
    lock = lock_of(out)
    lock.parent.mkdir(parents=True, exist_ok=True)
    me = {"pid": os.getpid(), "host": socket.gethostname()}
    for _ in range(3):
        try:
            fd = os.open(lock, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            try:
                holder = json.loads(lock.read_text())
                pid, host = int(holder["pid"]), str(holder["host"])
            except (OSError, ValueError, KeyError, TypeError):
                pid, host = -1, me["host"]  # unreadable: half-written by a process that died
            if host != me["host"] or (pid > 0 and _pid_alive(pid)):
                raise InputError(f"--out {out}: in use by another run (pid {pid} on {host}; lock file {lock}); "
                                 "wait for it or choose another --out") from None
            with contextlib.suppress(FileNotFoundError):
                lock.unlink()  # stale: its process is gone
            continue
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(me))
        break
    else:
        raise InputError(f"--out {out}: could not take the lock file {lock}")
    try:
        yield lock
    finally:
        with contextlib.suppress(FileNotFoundError):
            lock.unlink()


def prepare_out(out: Path) -> Path:
    """The `.partial` folder to write into (its previous content was allowed by check_out)."""
    partial = partial_of(out)
    if partial.exists():
        shutil.rmtree(partial)
    partial.mkdir(parents=True)
    (partial / "plots").mkdir()
    return partial


def finish_out(partial: Path, out: Path) -> None:
    if out.exists():
        shutil.rmtree(out)
    partial.rename(out)


def _remove_created(out: Path, existed: Path) -> None:
    """Remove the empty folders between `existed` and `out` that this run created."""
    p = out.parent.absolute()
    while p != existed and p != p.parent:
        try:
            p.rmdir()
        except OSError:
            return
        p = p.parent


# -- the run -----------------------------------------------------------------------------------
def plan(request: RunRequest) -> RunPlan:
    """Every check that needs no output: flags, parameters, scenario, nodes, --out, and the
    backend's own (InputError naming the flag, key or file). Writes nothing."""
    backend = get_backend(request.backend)
    if request.clock not in CLOCKS:
        raise InputError(f"--clock {request.clock}: unknown clock; choose one of {', '.join(CLOCKS)}")
    check_rtf(request.realtime_factor)
    scenario, cfg = resolve(request.scenario, request.overrides)
    duration = request.duration_s if request.duration_s is not None else scenario.duration_s
    if not (isinstance(duration, int | float) and math.isfinite(duration) and 0 < duration <= MAX_DURATION_S):
        raise InputError(f"--duration must be positive, finite and at most {MAX_DURATION_S:.0e} s; got {duration}")
    nodes = create_nodes(cfg, scenario)  # builds and validates every node before anything starts
    normalize_namespace(request.namespace)  # a bad --namespace: InputError naming it
    n_ticks = int(round(duration / nodes[0].tick_s))
    if n_ticks < 1:
        raise InputError(f"--duration {duration}: shorter than one tick ({nodes[0].tick_s} s)")
    backend.check(request)
    check_out(request.out, request.overwrite)
    return RunPlan(request, backend, scenario, cfg, nodes, duration, n_ticks)


def _write_failure(partial: Path, err: BaseException, stream: ResultStream) -> None:
    """failure.json (what happened) and, where the stream allows, timeseries.csv and
    metrics.json of what ran."""
    with contextlib.suppress(Exception):
        stream.close()
    note: dict[str, Any] = {"failed": True, "error": type(err).__name__, "message": str(err),
                            "interrupted": isinstance(err, KeyboardInterrupt),
                            "ticks_recorded": stream.ticks, "t_last_s": stream.t_last}
    if not isinstance(err, RunError | KeyboardInterrupt):
        note["traceback"] = traceback.format_exception(err)
    try:
        write_metrics(stream.metrics(), partial / "metrics.json")
        note["metrics"] = "metrics.json (up to the failure)"
    except Exception:  # nothing recorded yet: failure.json alone
        note["metrics"] = None
    kept = partial / "failure.json"
    with contextlib.suppress(OSError, ValueError):  # the launcher's own note (bag closed?) wins
        note.update(json.loads(kept.read_text()))
    kept.write_text(dump_json(note))


def execute(p: RunPlan, progress: Progress | None = None) -> RunResult:
    """Run a planned run: lock --out, write `<out>.partial/`, rename it to `<out>/`."""
    out = p.request.out
    existed = _nearest_existing(out.parent)
    try:
        with out_lock(out):
            return _execute_locked(p, progress)
    except InputError:  # refused (--out in use): leave no folder this run made
        _remove_created(out, existed)
        raise


def _execute_locked(p: RunPlan, progress: Progress | None) -> RunResult:
    request, out = p.request, p.request.out
    partial = prepare_out(out)
    stream = ResultStream(hard_limits(p.cfg, p.nodes), {port.topic for n in p.nodes for port in n.outputs},
                          partial / "timeseries.csv")
    job = BackendJob(request, p.scenario, p.cfg, p.nodes, p.duration_s, p.n_ticks, partial, stream)
    start = time.perf_counter()
    try:
        extra = normalise(p.backend.name, p.backend.run(job, progress))
        wall = time.perf_counter() - start
        metrics = stream.metrics()
        metrics.update(scenario=request.scenario, backend=request.backend, wall_time_s=wall,
                       real_time_factor=p.duration_s / wall if wall > 0 else None, **extra)
        metrics["degraded"] = degraded(metrics, p.nodes)  # issue 14: the exit-code policy (health.py)
        write_metrics(metrics, partial / "metrics.json")
        if request.plots:
            from .plots import plot_kalman, plot_panels

            ts = Timeseries.read_csv(partial / "timeseries.csv")
            plot_panels({request.scenario: ts}, partial / "plots" / "panels.png", p.scenario.description)
            plot_kalman(ts, partial / "plots" / "kalman.png")
    except BaseException as err:
        _write_failure(partial, err, stream)
        if isinstance(err, KeyboardInterrupt):
            raise RunInterrupted(partial, str(err)) from None
        if isinstance(err, RunError):
            raise RunError(f"{err}\nwhat was recorded is kept in {partial}/ (failure.json)") from None
        err.add_note(f"vshp: what was recorded is kept in {partial}/ (failure.json)")
        raise
    finish_out(partial, out)
    return RunResult(out, metrics, wall)


def run(request: RunRequest, progress: Progress | None = None) -> RunResult:
    """Check the request, run the scenario on the chosen backend, write every output."""
    return execute(plan(request), progress)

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
import dataclasses
import json
import os
import shutil
import socket
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from .config import Config, resolve
from .diskspace import (
    FULL_BELOW_BYTES,
    RESERVE_BYTES,
    DiskFull,
    Reserve,
    atomic_write_text,
    device_of,
    disk_full_message,
    free_bytes,
    is_enospc,
)
from .errors import InputError, RunError
from .health import degraded
from .models.protection import ProtectionTrip, Trip
from .nodes.base import Node
from .nodes.registry import entry
from .results import ResultStream, Timeseries, dump_json, write_metrics
from .settings.scenario import ScenarioSettings
from .transport.backend import BACKENDS, Backend, BackendJob, RunRequest, get_backend, normalise
from .transport.schedule import new_run_id
from .transport.spec import CLOCKS, RUN_SPEC, RunSpec, build_spec, check_clock, check_rtf, tick_of
from .transport.supervisor import sigterm_raises

Progress = Callable[[int, int], None]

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
    """A run whose every input has been checked; nothing has been written yet. `spec` is the
    run, resolved once (transport/spec.py): every process of the run reads only that."""

    request: RunRequest
    backend: Backend
    spec: RunSpec
    nodes: list[Node] | None = None  # built here only by a backend that runs them in this process

    @property
    def scenario(self) -> ScenarioSettings:
        return self.spec.scenario_settings()

    @property
    def cfg(self) -> Config:
        return self.spec.config()

    @property
    def duration_s(self) -> float:
        return self.spec.duration_s

    @property
    def n_ticks(self) -> int:
        return self.spec.n_ticks


def tick_s(cfg: Config) -> float:
    return tick_of(cfg)


def hard_limits(cfg: Config, nodes: Iterable[Node | str]) -> dict[str, float]:
    """The constraints the run must never violate, from the plant and the turbine controller:
    from the settings, through each node class's `hard_limits_of` (no node is built)."""
    conv = cfg.shared().plant.converter
    limits = {"p_g_min": conv.p_min, "p_g_max": conv.p_max, "g_ref_min": float("-inf"),
              "g_ref_max": float("inf"), "g_ref_rate_max_per_s": float("inf"), "setpoint_period_s": tick_s(cfg)}
    shared = cfg.shared()
    names = tuple(node if isinstance(node, str) else node.name for node in nodes)
    for name in names:
        e = entry(name)
        of = getattr(e.node_class(), "hard_limits_of", None)
        if of is not None:
            limits.update(of(shared, cfg.node(e.name, e.settings_class()), names))
    return limits


def node_timing(spec: RunSpec) -> list[SimpleNamespace]:
    """Each node's period and staleness limit (stale_after_periods x period_s, as every node
    sets it), from the settings alone: what health.degraded needs, no node built."""
    cfg = spec.config()
    out = []
    for name in spec.node_names:
        own = cfg.node(name, entry(name).settings_class())
        out.append(SimpleNamespace(name=name, period_s=own.period_s,
                                   stale_after_s=own.stale_after_periods * own.period_s))
    return out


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
    holder = live_lock_holder(out)
    if holder:  # a running run's `.partial` is not a failed run: say it is running
        raise InputError(f"--out {out}: in use by a running run (pid {holder[0]} on {holder[1]}; lock file "
                         f"{lock_of(out)}); wait for it or choose another --out")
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


def live_lock_holder(out: Path) -> tuple[int, str] | None:
    """(pid, host) of the run holding `<out>.lock` if that run may still be running (another
    host, or a live process here); None for no lock or a stale one."""
    try:
        holder = json.loads(lock_of(out).read_text())
        pid, host = int(holder["pid"]), str(holder["host"])
    except (OSError, ValueError, KeyError, TypeError):
        return None  # no lock, or half-written by a process that died: out_lock decides
    if host != socket.gethostname() or (pid > 0 and _pid_alive(pid)):
        return pid, host
    return None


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
        try:
            with os.fdopen(fd, "w") as f:
                f.write(json.dumps(me))
        except OSError as err:  # a full disk: no 0-byte lock is left behind
            with contextlib.suppress(OSError):
                lock.unlink()
            if is_enospc(err):
                raise RunError(disk_full_message(lock, None) + "; nothing was run") from None
            raise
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
def _with_rt_priority(spec: Any, n: int, distributed: bool) -> Any:
    """The spec with every node process at SCHED_FIFO n, once a child process showed the OS
    allows it (else the one-line refusal, exit 2)."""
    from .transport.realtime import probe_rt_priority

    if not distributed:
        raise InputError(f"--rt-priority {n}: for the distributed backends (dds, rclpy), whose nodes are processes")
    probe_rt_priority(n)
    return dataclasses.replace(spec, rt_priority=n)


def plan(request: RunRequest) -> RunPlan:
    """Every check that needs no output: flags, parameters, scenario, --out, and the backend's
    own (InputError naming the flag, key or file), then the run spec, resolved once
    (transport/spec.py). Writes nothing. A backend that runs the nodes in this process
    (inproc) has them built here; a distributed one builds each in its own process."""
    backend = get_backend(request.backend)
    check_clock(request.clock)
    check_rtf(request.realtime_factor)
    scenario, cfg = resolve(request.scenario, request.overrides)
    spec = build_spec(request.scenario, scenario, cfg, duration_s=request.duration_s, clock=request.clock,
                      rtf=request.realtime_factor, run_id=new_run_id() if backend.distributed else "",
                      namespace=request.namespace, backend=backend.name)
    if request.rt_priority:
        spec = _with_rt_priority(spec, request.rt_priority, backend.distributed)
    nodes = None if backend.distributed else spec.create_nodes()  # builds and validates every node
    backend.check(request)
    check_out(request.out, request.overwrite)
    return RunPlan(request, backend, spec, nodes)


def _kept(partial: Path) -> str:
    """Where what was recorded is, and the state of a distributed run's bag."""
    bag = partial / "bag"
    if (bag / "metadata.yaml").exists():
        what = "the closed bag, logs, "
    elif any(bag.glob("*.mcap")):
        what = f"the bag, not closed (recover it: vshp bag-info --recover {bag}), logs, "
    elif (partial / "logs").exists():
        what = "no bag (nothing was recorded), logs, "
    else:
        what = ""
    return f"what was recorded is kept in {partial}/ ({what}failure.json)"


def _write_failure(partial: Path, err: BaseException, stream: ResultStream,
                   disk_full: tuple[Path, float | None] | None = None) -> None:
    """failure.json, written here only: what happened (and, from a launcher, its structured
    account `err.failure`: phase, processes, bag), and where the stream allows timeseries.csv
    and metrics.json of what ran. failure.json is written first and small, so it fits on a
    full disk (with the room diskspace.Reserve kept); then metrics.json, then failure.json
    again with the launcher's account merged in. Each is written whole or not at all."""
    kept = partial / "failure.json"
    with contextlib.suppress(Exception):  # a stream that cannot close has nothing more to give
        stream.close()
    message = disk_full_message(*disk_full) if disk_full else str(err)
    note: dict[str, Any] = {"failed": True, "error": "DiskFull" if disk_full else type(err).__name__,
                            "message": message, "interrupted": isinstance(err, KeyboardInterrupt),
                            "ticks_recorded": stream.ticks, "t_last_s": stream.t_last}
    if disk_full:
        note["disk_full"] = {"file": str(disk_full[0]), "t_s": disk_full[1], "device": device_of(partial)}
    with contextlib.suppress(OSError):
        atomic_write_text(kept, dump_json(note))
    if not isinstance(err, RunError | KeyboardInterrupt) and not disk_full:
        note["traceback"] = traceback.format_exception(err)
    if isinstance(err, ProtectionTrip) and (partial / "metrics.json").exists():
        note["metrics"] = "metrics.json (the whole run: the unit tripped in its last seconds)"
    else:
        try:
            write_metrics(stream.metrics(), partial / "metrics.json")
            note["metrics"] = "metrics.json (up to the failure)"
        except Exception:  # nothing recorded yet, or no room: failure.json alone
            note["metrics"] = None
    note.update(getattr(err, "failure", None) or {})  # the launcher's account (bag closed?) wins
    if disk_full:
        note["message"] = message
    with contextlib.suppress(OSError):  # no room for the long note: the short one stays
        atomic_write_text(kept, dump_json(note))


def _disk_full(err: BaseException, partial: Path, stream: ResultStream) -> tuple[Path, float | None] | None:
    """(file, t) if the run failed for lack of space: an ENOSPC here, or any failure of a
    run whose disk is (all but) full, as when a dds recorder or node hit it in its process."""
    if is_enospc(err):
        t = err.t_s if isinstance(err, DiskFull) else stream.t_csv
        return Path(getattr(err, "filename", None) or partial), t
    if isinstance(err, RunError) and 0 <= free_bytes(partial) < FULL_BELOW_BYTES + RESERVE_BYTES:
        from .bag import last_stamp

        bag = partial / "bag"
        files = sorted(bag.glob("*.mcap")) if bag.is_dir() else []
        t = last_stamp(files[0]) if files else None
        return (files[0] if files else partial), (t * 1e-9 if t is not None else stream.t_csv)
    return None


def execute(p: RunPlan, progress: Progress | None = None) -> RunResult:
    """Run a planned run: lock --out, write `<out>.partial/`, rename it to `<out>/`."""
    out = p.request.out
    existed = _nearest_existing(out.parent)
    try:
        with sigterm_raises(), out_lock(out):  # SIGTERM: as Ctrl-C, handled here once for the run
            return _execute_locked(p, progress)
    except InputError:  # refused (--out in use): leave no folder this run made
        _remove_created(out, existed)
        raise


def _execute_locked(p: RunPlan, progress: Progress | None) -> RunResult:
    request, out = p.request, p.request.out
    spec = p.spec
    try:  # room kept for failure.json and metrics.json (diskspace.Reserve)
        partial = prepare_out(out)
        reserve = Reserve(partial)
        spec.write(partial / RUN_SPEC)  # the run, once: every process of it reads this
        stream = ResultStream(hard_limits(spec.config(), spec.node_names),
                              {e[0] for s in spec.schedule.nodes for e in s.outputs}, partial / "timeseries.csv")
    except OSError as err:
        if not is_enospc(err):
            raise
        shutil.rmtree(partial_of(out), ignore_errors=True)  # it holds nothing: the next run may go
        raise RunError(disk_full_message(getattr(err, "filename", None) or partial_of(out), None)
                       + "; nothing was run") from None
    job = BackendJob(request, spec, partial, stream, p.nodes)
    start = time.perf_counter()
    try:
        extra = normalise(p.backend.name, p.backend.run(job, progress))
        wall = time.perf_counter() - start
        metrics = stream.metrics()
        metrics.update(scenario=request.scenario, backend=request.backend, wall_time_s=wall,
                       real_time_factor=p.duration_s / wall if wall > 0 else None, **extra)
        metrics["degraded"] = degraded(metrics, node_timing(spec))  # issue 14: the exit-code policy (health.py)
        write_metrics(metrics, partial / "metrics.json")
        tripped = (metrics.get("nodes", {}).get("plant_simulator") or {}).get("protection_trip")
        if tripped:  # the run ended before record_after_trip_s: a trip is a trip all the same
            raise ProtectionTrip(Trip(**tripped), spec.duration_s, " (the end of the run)")
        if request.plots:
            from .plots import plot_run

            plot_run(partial / "timeseries.csv", partial / "plots", p.scenario.description, label=request.scenario)
    except BaseException as err:
        reserve.release()
        full = _disk_full(err, partial, stream)
        _write_failure(partial, err, stream, full)
        if full:
            raise RunError(f"{disk_full_message(*full)}; what fit is kept in {partial}/ (failure.json)") from None
        if isinstance(err, KeyboardInterrupt):
            what = str(err) or "interrupted"
            what = what if what.startswith("interrupted") else f"interrupted ({what})"
            raise RunInterrupted(partial, f"{what}; {_kept(partial)}") from None
        if isinstance(err, RunError):  # said in one line by the CLI: the message names the folder
            err.args = (f"{err}\n{_kept(partial)}",)
            raise
        err.add_note(f"vshp: {_kept(partial)}")  # a bug: its traceback, and where the run is kept
        raise
    reserve.release()
    finish_out(partial, out)
    return RunResult(out, metrics, wall)


def run(request: RunRequest, progress: Progress | None = None) -> RunResult:
    """Check the request, run the scenario on the chosen backend, write every output."""
    return execute(plan(request), progress)

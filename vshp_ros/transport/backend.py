"""The backend contract: how a run is carried out (docs/architecture.md §2, §4).

A backend is looked up by name in `BACKENDS` (its module is imported only when asked for):

- `check(request)` raises InputError for what this backend cannot run (a clock it does not
  have, a missing ROS 2, a bad CYCLONEDDS_URI), before anything is started or written;
- `run(job, progress)` runs the job's nodes for `job.n_ticks` ticks, hands every message of
  the run to `job.sink` (a results.ResultStream: timeseries.csv and metrics) in stamp order,
  and returns the transport's part of metrics.json: `{"clock", "nodes", "transport"}` with
  at least NODE_KEYS in every node's entry and TRANSPORT_KEYS in "transport" (see
  `normalise`). It raises RunError when the run fails for a reason other than a bug.

The orchestrator, `vshp run` and `vshp node` use only this module to choose a backend.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import os
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from ..errors import InputError, RunError
from ..stats import node_metrics

Progress = Callable[[int, int], None]

#: every backend's metrics.json "transport" section has these keys (None where not measured)
TRANSPORT_KEYS = ("backend", "clock", "processes", "ticks", "run_wall_s", "missed_deadlines", "sync_timeouts",
                  "rejected", "stale_steps", "step_time_ms", "latency_ms")
#: and every node's entry in "nodes" these
NODE_KEYS = ("step_time_ms", "rejected", "stale_steps")


@dataclass
class RunRequest:
    """What `vshp run` asks for (flags as given; the orchestrator validates them)."""

    scenario: str
    out: Path
    backend: str = "inproc"
    clock: str = "sync"
    overrides: dict[str, Any] = field(default_factory=dict)
    duration_s: float | None = None
    overwrite: bool = False
    plots: bool = True
    realtime_factor: float = 1.0
    namespace: str | None = None  # distributed runs: topics under /NS/... instead of /vshp/...


@dataclass
class BackendJob:
    """A validated run: its nodes (built, in dataflow order), length and folder."""

    request: RunRequest
    scenario: Any  # settings.scenario.ScenarioSettings
    cfg: Any  # config.Config
    nodes: list[Any]  # nodes.base.Node, dataflow order
    duration_s: float
    n_ticks: int
    partial: Path  # the run folder being written (`<out>.partial/`)
    sink: Any  # results.ResultStream: called as sink(topic, msg), or sink.feed_recorder(rec)


class Backend(Protocol):
    name: str
    clocks: tuple[str, ...]

    def check(self, request: RunRequest) -> None: ...

    def run(self, job: BackendJob, progress: Progress | None) -> dict[str, Any]: ...


def normalise(name: str, metrics: dict[str, Any]) -> dict[str, Any]:
    """The one schema: TRANSPORT_KEYS in "transport" and NODE_KEYS in every node's entry."""
    transport = metrics.setdefault("transport", {})
    transport.setdefault("backend", name)
    transport.setdefault("clock", metrics.get("clock"))
    for key in TRANSPORT_KEYS:
        transport.setdefault(key, None)
    for node, entry in metrics.setdefault("nodes", {}).items():
        for key in NODE_KEYS:
            per_node = transport.get(key)
            entry.setdefault(key, per_node.get(node) if isinstance(per_node, dict) else None)
    return metrics


def _check_clock(backend: Backend, request: RunRequest) -> None:
    if request.clock not in backend.clocks:
        raise InputError(f"--clock {request.clock}: the {backend.name} backend runs "
                         f"{' or '.join(backend.clocks)}")


# -- inproc ------------------------------------------------------------------------------------
class InprocBackend:
    """Every node in this process, lockstep (transport/inproc.py)."""

    name = "inproc"
    clocks = ("sync",)  # lockstep: the sync clock's numbers, in one loop
    node_main = None
    node_hint = "inproc runs every node in one process: use `vshp run SCENARIO`"

    def check(self, request: RunRequest) -> None:
        _check_clock(self, request)

    def run(self, job: BackendJob, progress: Progress | None) -> dict[str, Any]:
        from .inproc import LockstepRuntime

        tick_s = job.nodes[0].tick_s
        start = time.perf_counter()
        LockstepRuntime(job.nodes, tick_s, job.sink).run(job.n_ticks, progress)
        wall = time.perf_counter() - start
        nodes = {n.name: node_metrics(n.diagnostics(), n.step_times_ms) for n in job.nodes}
        transport = {
            "backend": self.name, "clock": "lockstep", "processes": 1, "ticks": job.n_ticks, "run_wall_s": wall,
            "missed_deadlines": {n: 0 for n in nodes}, "sync_timeouts": {n: 0 for n in nodes},
            "rejected": {n: e["rejected"] for n, e in nodes.items()},
            "stale_steps": {n: e["stale_steps"] for n, e in nodes.items()},
            "step_time_ms": {n: e["step_time_ms"] for n, e in nodes.items()},
            "latency_ms": None,  # one process: a message is delivered by a function call
        }
        return {"clock": "lockstep", "nodes": nodes, "transport": transport}


# -- dds ---------------------------------------------------------------------------------------
def check_cyclonedds_uri(env: dict[str, str] | None = None) -> None:
    """CYCLONEDDS_URI, if set, is inline XML or a list of files (`file://PATH` or PATH) that
    exist and parse as XML; ROS_DOMAIN_ID, if set, is a DDS domain id (0-232). Raises
    InputError naming the variable, so that no process is started with a config Cyclone would
    reject (it says only "DDS_RETCODE_ERROR")."""
    env = os.environ if env is None else env
    domain = env.get("ROS_DOMAIN_ID", "").strip()
    if domain and not (domain.isdigit() and 0 <= int(domain) <= 232):
        raise InputError(f"ROS_DOMAIN_ID={domain}: not a DDS domain id (an integer 0-232)")
    uri = env.get("CYCLONEDDS_URI")
    if uri is None:
        return
    text = uri.strip()
    if not text:
        raise InputError("CYCLONEDDS_URI is set but empty; unset it or point it at a Cyclone DDS XML file, "
                         "e.g. file://$PWD/config/cyclonedds-loopback.xml")
    if text.startswith("<"):
        try:
            ET.fromstring(text)
        except ET.ParseError as err:
            raise InputError(f"CYCLONEDDS_URI: the inline XML does not parse: {err}") from None
        return
    for item in (p.strip() for p in text.split(",")):
        if not item:
            continue
        path = Path(item[len("file://"):] if item.startswith("file://") else item)
        if not path.is_file():
            raise InputError(f"CYCLONEDDS_URI={uri}: {path} is not a file")
        try:
            ET.parse(path)
        except (ET.ParseError, OSError) as err:
            raise InputError(f"CYCLONEDDS_URI={uri}: {path} is not valid XML: {err}") from None


def feed_kept_bag(job: BackendJob) -> None:
    """After a failed distributed run: whatever the bag holds into the sink, so that the kept
    folder also has timeseries.csv and metrics.json up to the failure (nothing if the bag
    cannot be read)."""
    if not (job.partial / "bag").exists():
        return
    with contextlib.suppress(Exception):
        feed_bag(job)


def feed_bag(job: BackendJob) -> None:
    """The run's messages, read back from `job.partial/bag`, into the job's sink."""
    from ..results import stream_bag

    stream_bag(job.partial / "bag", job.sink, namespace=job.request.namespace)  # streamed, merged by stamp


def run_launched(launcher: Callable[..., dict[str, Any]], job: BackendJob, progress: Progress | None) -> dict[str, Any]:
    """A process-based run (dds or rclpy launcher): its metrics, with the messages of its bag
    fed into the job's sink, also when it fails (RunError naming the process)."""
    from .supervisor import LaunchError

    try:
        extra = launcher(job.request, job.scenario, job.cfg, job.duration_s, job.partial, progress)
    except LaunchError as err:
        feed_kept_bag(job)
        raise RunError(str(err)) from None
    feed_bag(job)
    return extra


class DdsBackend:
    """Every node its own process over Cyclone DDS (transport/dds/launcher.py)."""

    name = "dds"
    clocks = ("sync", "realtime")

    def check(self, request: RunRequest) -> None:
        _check_clock(self, request)
        check_cyclonedds_uri()

    def run(self, job: BackendJob, progress: Progress | None) -> dict[str, Any]:
        from .dds.launcher import run_distributed

        return run_launched(run_distributed, job, progress)

    @staticmethod
    def node_main(args: Any) -> int:
        """`vshp node NAME --backend dds`: this node in this process."""
        from .node_main import run_dds

        check_cyclonedds_uri()
        return run_dds(args)


# -- rclpy -------------------------------------------------------------------------------------
class RclpyBackend:
    """Every node an rclpy process on ROS 2 Jazzy (transport/rclpy_adapter/launcher.py)."""

    name = "rclpy"
    clocks = ("sync", "realtime")
    node_main = None
    node_hint = "rclpy nodes run with `ros2 run vshp_ros NAME --ros-args --params-file FILE`"

    def check(self, request: RunRequest) -> None:
        from .rclpy_adapter.launcher import missing_ros

        _check_clock(self, request)
        problem = missing_ros()
        if problem:
            raise InputError(f"--backend rclpy: {problem}")

    def run(self, job: BackendJob, progress: Progress | None) -> dict[str, Any]:
        from .rclpy_adapter.launcher import run_distributed

        return run_launched(run_distributed, job, progress)


#: name -> "module:class" (imported on first use, so choosing inproc loads no DDS library)
BACKENDS: dict[str, str] = {
    "inproc": f"{__name__}:InprocBackend",
    "dds": f"{__name__}:DdsBackend",
    "rclpy": f"{__name__}:RclpyBackend",
}


def get_backend(name: str) -> Backend:
    """The backend registered as `name`; InputError naming --backend otherwise."""
    if name not in BACKENDS:
        raise InputError(f"--backend {name}: unknown backend; choose one of {', '.join(BACKENDS)}")
    module, _, cls = BACKENDS[name].partition(":")
    return getattr(importlib.import_module(module), cls)()


def check_rtf(rtf: float, flag: str = "--rtf") -> None:
    if not (isinstance(rtf, int | float) and math.isfinite(rtf) and rtf > 0):
        raise InputError(f"{flag} {rtf}: the real-time factor must be a finite number > 0")

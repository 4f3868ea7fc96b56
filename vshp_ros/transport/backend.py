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
import functools
import importlib
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from ..errors import InputError
from ..stats import node_metrics
from .dds.env import check_cyclonedds_uri
from .spec import check_rtf  # noqa: F401  (re-exported)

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
    secure: bool = False  # rclpy: SROS2, every process in its enclave, Enforce (rclpy_adapter/security.py)
    keystore: Path | None = None  # with secure: the keystore (default: security.default_keystore)
    rt_priority: int = 0  # distributed runs: SCHED_FIFO priority and mlockall of every node (0: off)
    nodes: tuple[str, ...] | None = None  # dds: the nodes this host runs; other hosts `vshp join` (dds/split.py)


@dataclass
class BackendJob:
    """A validated run: its spec (transport/spec.py, also in `partial/run.json`) and folder."""

    request: RunRequest
    spec: Any  # transport.spec.RunSpec
    partial: Path  # the run folder being written (`<out>.partial/`), holding run.json
    sink: Any  # results.ResultStream: called as sink(topic, msg), or sink.feed_recorder(rec)
    nodes: list[Any] | None = None  # inproc: the nodes (built by plan), dataflow order

    @property
    def n_ticks(self) -> int:
        return self.spec.n_ticks

    @property
    def duration_s(self) -> float:
        return self.spec.duration_s


class Backend(Protocol):
    name: str
    clocks: tuple[str, ...]
    distributed: bool  # every node its own process (built there from run.json), not in this one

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
    if (request.secure or request.keystore) and backend.name != "rclpy":
        raise InputError(f"--secure: the {backend.name} backend cannot run secured: the pip cyclonedds has no DDS "
                         "Security plugins (README 'Security'); use --backend rclpy --secure on ROS 2 Jazzy")
    if request.nodes is not None and backend.name != "dds":
        raise InputError(f"--nodes: the {backend.name} backend runs every node on this host; a run split over "
                         "hosts is --backend dds (README 'Nodes on separate machines')")
    if request.nodes is not None:
        from .dds.split import check_nodes

        check_nodes(request.nodes)


# -- inproc ------------------------------------------------------------------------------------
class InprocBackend:
    """Every node in this process, lockstep (transport/inproc.py)."""

    name = "inproc"
    clocks = ("sync",)  # lockstep: the sync clock's numbers, in one loop
    distributed = False
    node_main = None
    node_hint = "inproc runs every node in one process: use `vshp run SCENARIO`"

    def check(self, request: RunRequest) -> None:
        _check_clock(self, request)

    def run(self, job: BackendJob, progress: Progress | None) -> dict[str, Any]:
        from .inproc import LockstepRuntime

        nodes = job.nodes if job.nodes is not None else job.spec.create_nodes()
        start = time.perf_counter()
        LockstepRuntime(nodes, job.spec.tick_s, job.sink).run(job.n_ticks, progress)
        wall = time.perf_counter() - start
        nodes = {n.name: node_metrics(n.diagnostics(), n.step_times_ms) for n in nodes}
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
def feed_kept_bag(job: BackendJob) -> None:
    """After a failed distributed run: whatever the bag holds into the sink, so that the kept
    folder also has timeseries.csv and metrics.json up to the failure (nothing if the bag
    cannot be read: said on stderr, since the run's own failure is the error to report)."""
    if not (job.partial / "bag").exists():
        return
    try:
        feed_bag(job)
    except Exception as err:  # a damaged bag must not hide why the run failed; it is named here
        if not (job.partial / "bag" / "metadata.yaml").exists():
            return  # not closed: the failure's message says so and how to recover it (orchestrator._kept)
        with contextlib.suppress(OSError, ValueError):
            sys.stderr.write(f"vshp: warning: the kept bag {job.partial / 'bag'} could not be read into "
                             f"timeseries.csv ({type(err).__name__}: {err}); "
                             f"see `vshp bag-info --recover {job.partial / 'bag'}`\n")


def feed_bag(job: BackendJob) -> None:
    """The run's messages, read back from `job.partial/bag`, into the job's sink."""
    from ..results import stream_bag

    stream_bag(job.partial / "bag", job.sink, namespace=job.spec.namespace)  # streamed, merged by stamp


def run_launched(launcher: Callable[..., dict[str, Any]], job: BackendJob, progress: Progress | None) -> dict[str, Any]:
    """A process-based run (dds or rclpy launcher): its metrics, with the messages of its bag
    fed into the job's sink, also when it fails (the launcher's LaunchError, a RunError naming
    the process and carrying its `failure`, goes up as it is)."""
    from .supervisor import LaunchError

    try:
        extra = launcher(job.spec, job.partial, progress)
    except LaunchError:
        feed_kept_bag(job)
        raise
    feed_bag(job)
    return extra


class DdsBackend:
    """Every node its own process over Cyclone DDS (transport/dds/launcher.py)."""

    name = "dds"
    clocks = ("sync", "realtime")
    distributed = True

    def check(self, request: RunRequest) -> None:
        _check_clock(self, request)
        check_cyclonedds_uri()

    def run(self, job: BackendJob, progress: Progress | None) -> dict[str, Any]:
        import functools

        from .dds.launcher import run_distributed

        return run_launched(functools.partial(run_distributed, local_nodes=job.request.nodes), job, progress)

    @staticmethod
    def node_main(argv: list[str]) -> int:
        """`vshp node NAME --backend dds ...`: this node in this process (dds/node_main.py)."""
        from .dds.node_main import main

        return main(argv)


# -- rclpy -------------------------------------------------------------------------------------
class RclpyBackend:
    """Every node an rclpy process on ROS 2 Jazzy (transport/rclpy_adapter/launcher.py)."""

    name = "rclpy"
    clocks = ("sync", "realtime")
    distributed = True
    node_main = None
    node_hint = "rclpy nodes run with `ros2 run vshp_ros NAME --ros-args --params-file FILE`"

    def check(self, request: RunRequest) -> None:
        from .rclpy_adapter.launcher import missing_ros

        _check_clock(self, request)
        problem = missing_ros()
        if problem:
            raise InputError(f"--backend rclpy: {problem}")
        if request.keystore and not request.secure:
            raise InputError("--keystore goes with --secure")
        if request.secure:
            from .rclpy_adapter.security import check_secure

            check_secure(request.keystore)

    def run(self, job: BackendJob, progress: Progress | None) -> dict[str, Any]:
        from .rclpy_adapter.launcher import run_distributed
        from .rclpy_adapter.security import check_secure

        keystore = check_secure(job.request.keystore) if job.request.secure else None
        return run_launched(functools.partial(run_distributed, keystore=keystore), job, progress)

        return run_launched(run_distributed, job, progress)


#: name -> "module:class" (imported on first use, so choosing inproc loads no DDS library)
BACKENDS: dict[str, str] = {
    "inproc": f"{__name__}:InprocBackend",
    "dds": f"{__name__}:DdsBackend",
    "rclpy": f"{__name__}:RclpyBackend",
}


def node_main(argv: list[str]) -> int:
    """`vshp node NAME [--backend B] ...`: the backend's own single-node program (only dds has
    one; inproc and rclpy say how their nodes run instead). Exit status 2 for bad input."""
    import argparse

    from ..exitcodes import EXIT_USAGE

    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--backend", default="dds")
    name = pre.parse_known_args(argv)[0].backend
    try:
        backend = get_backend(name)
    except InputError as err:
        print(f"vshp node: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    run_node = getattr(backend, "node_main", None)
    if run_node is None:
        print(f"vshp node: error: --backend {name}: {backend.node_hint}", file=sys.stderr)
        return EXIT_USAGE
    return run_node(argv)


def get_backend(name: str) -> Backend:
    """The backend registered as `name`; InputError naming --backend otherwise."""
    if name not in BACKENDS:
        raise InputError(f"--backend {name}: unknown backend; choose one of {', '.join(BACKENDS)}")
    module, _, cls = BACKENDS[name].partition(":")
    return getattr(importlib.import_module(module), cls)()

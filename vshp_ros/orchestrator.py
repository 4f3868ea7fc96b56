"""Run a scenario on a backend and write its outputs (DESIGN.md §6).

A run writes into `<out>.partial/` and renames it to `<out>/` only once timeseries.csv,
metrics.json and the plots are complete, so a folder named `<out>` is always a whole run.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .config import Config, resolve
from .nodes.base import Node, normalize_namespace
from .nodes.registry import create_nodes
from .results import Recorder, Timeseries, compute_metrics, write_metrics
from .settings.nodes import PlantSimulatorSettings
from .settings.scenario import ScenarioSettings
from .stats import node_metrics
from .transport.inproc import LockstepRuntime

Progress = Callable[[int, int], None]
BACKENDS = ("inproc", "dds", "rclpy")
CLOCKS = ("sync", "realtime")


class RunError(RuntimeError):
    """The run could not complete (a node failed, a transport problem); the message says why."""


@dataclass
class RunRequest:
    scenario: str
    out: Path
    backend: str = "inproc"
    clock: str = "sync"
    overrides: dict[str, Any] = field(default_factory=dict)
    duration_s: float | None = None
    overwrite: bool = False
    plots: bool = True
    realtime_factor: float = 1.0
    namespace: str | None = None  # dds: topics under /NS/... instead of /vshp/...


@dataclass
class RunResult:
    out: Path
    metrics: dict[str, Any]
    timeseries: Timeseries
    wall_s: float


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


def prepare_out(out: Path, overwrite: bool) -> Path:
    """The `.partial` folder to write into; refuses to clobber a finished run unless asked."""
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"{out} already holds a run; pass --overwrite or choose another --out")
    partial = out.with_name(out.name + ".partial")
    if partial.exists():
        shutil.rmtree(partial)
    partial.mkdir(parents=True)
    (partial / "plots").mkdir()
    return partial


def finish_out(partial: Path, out: Path) -> None:
    if out.exists():
        shutil.rmtree(out)
    partial.rename(out)


def run_inproc(nodes: list[Node], cfg: Config, duration_s: float, progress: Progress | None) -> Recorder:
    """All nodes in this process, lockstep (DESIGN.md §4)."""
    rec = Recorder()
    tick = tick_s(cfg)
    LockstepRuntime(nodes, tick, rec).run(int(round(duration_s / tick)), progress)
    return rec


def run(request: RunRequest, progress: Progress | None = None) -> RunResult:
    """Resolve the scenario, run it on the chosen backend, write every output."""
    if request.backend not in BACKENDS:
        raise ValueError(f"unknown backend '{request.backend}'; choose one of {', '.join(BACKENDS)}")
    if request.clock not in CLOCKS:
        raise ValueError(f"unknown clock '{request.clock}'; choose one of {', '.join(CLOCKS)}")
    scenario, cfg = resolve(request.scenario, request.overrides)
    duration = request.duration_s if request.duration_s is not None else scenario.duration_s
    if duration <= 0:
        raise ValueError(f"--duration must be positive, got {duration}")
    nodes = create_nodes(cfg, scenario)  # builds and validates every node before anything starts
    normalize_namespace(request.namespace)  # a bad --namespace: ValueError naming it, nothing written
    partial = prepare_out(request.out, request.overwrite)
    start = time.perf_counter()
    try:
        if request.backend == "inproc":
            rec, extra = run_inproc(nodes, cfg, duration, progress), {}
        else:
            rec, extra = _run_distributed(request, scenario, cfg, duration, partial, progress)
        wall = time.perf_counter() - start
        ts = Timeseries.from_recorder(rec)
        metrics = compute_metrics(ts, rec, hard_limits(cfg, nodes))
        metrics.update(scenario=request.scenario, backend=request.backend, wall_time_s=wall,
                       real_time_factor=duration / wall if wall > 0 else None, **extra)
        if request.backend == "inproc":  # lockstep: the sync clock's numbers (stats: the shared schema)
            metrics["clock"] = "sync"
            metrics["nodes"] = {n.name: node_metrics(n.diagnostics(), n.step_times_ms) for n in nodes}
        ts.write_csv(partial / "timeseries.csv")
        write_metrics(metrics, partial / "metrics.json")
        if request.plots:
            from .plots import plot_kalman, plot_panels

            plot_panels({request.scenario: ts}, partial / "plots" / "panels.png", scenario.description)
            plot_kalman(ts, partial / "plots" / "kalman.png")
    except BaseException:
        if request.backend != "dds":  # a dds run keeps its folder (bag, logs, failure.json)
            shutil.rmtree(partial, ignore_errors=True)
        raise
    finish_out(partial, request.out)
    return RunResult(request.out, metrics, ts, wall)


def _run_distributed(request: RunRequest, scenario: ScenarioSettings, cfg: Config, duration: float,
                     partial: Path, progress: Progress | None) -> tuple[Recorder, dict[str, Any]]:
    """Every node its own process (dds) or an rclpy node; the recorder writes partial/bag,
    and the tables are derived from that bag."""
    from .bag import read_messages
    from .transport.supervisor import LaunchError

    if request.backend == "dds":
        from .transport.dds.launcher import run_distributed
    else:
        from .transport.rclpy_adapter.launcher import run_distributed
    try:
        extra = run_distributed(request, scenario, cfg, duration, partial, progress)
    except LaunchError as err:  # one error class for both launchers (transport/supervisor.py)
        raise RunError(str(err)) from None
    rec = Recorder()
    rec.feed(read_messages(partial / "bag", namespace=request.namespace))
    return rec, extra

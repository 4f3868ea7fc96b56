"""`vshp run SCENARIO --backend rclpy`: every node of the scenario an rclpy process on a ROS 2
Jazzy machine, plus the rclpy recorder; the bag lands in partial_dir/bag.

Each process is `python -m vshp_ros.transport.rclpy_entry NAME --ros-args --params-file
partial/config/params.yaml -p runtime.…` (the same code as `ros2 run vshp_ros NAME`, but it
also runs from a source checkout once vshp_msgs is built and sourced). The plant waits until
every reader and writer is matched, then runs; every node stops after its last tick, the
recorder once it holds every topic's last message. SIGINT or SIGTERM to this process stops
every child (SIGINT, then SIGKILL) and the recorder closes the bag; children also die with
this process (PR_SET_PDEATHSIG). A node that exits with an error fails the run, naming it.

This module imports no rclpy: it only starts and watches processes; where rclpy or vshp_msgs
is missing it says so before starting anything.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib.util
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ...nodes.registry import node_names
from ..logs import log_tail

STOP_GRACE_S = 5.0
FINISH_GRACE_S = 30.0
USE_SIM_TIME = True  # the nodes follow /clock, as ROS users expect of a simulation


class LaunchError(RuntimeError):
    """The rclpy run failed; the message names the process and quotes its log."""


def missing_ros() -> str | None:
    """Why the rclpy backend cannot run here, or None."""
    if importlib.util.find_spec("rclpy") is None:
        return ("the rclpy backend needs ROS 2 Jazzy: rclpy is not importable here. On a Jazzy machine "
                "`source /opt/ros/jazzy/setup.bash` and the workspace's install/setup.bash (see docs/ros2.md), "
                "or use `ros2 launch vshp_ros vshp.launch.py scenario:=NAME`; without ROS use --backend dds")
    if importlib.util.find_spec("vshp_msgs") is None:
        return ("the rclpy backend needs the vshp_msgs interfaces built: `colcon build --base-paths <repo> "
                "<repo>/msg_defs` and `source install/setup.bash` (see docs/ros2.md)")
    return None


def _die_with_parent() -> None:  # pragma: no cover - runs in the child
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class _Child:
    def __init__(self, name: str, cmd: list[str], log_path: Path, env: dict[str, str], capture: bool):
        self.name, self.log_path = name, log_path
        self.log = log_path.open("w")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE if capture else self.log, stderr=self.log,
                                     stdin=subprocess.DEVNULL, env=env, start_new_session=True,
                                     preexec_fn=_die_with_parent, text=True)

    @property
    def rc(self) -> int | None:
        return self.proc.poll()

    def failure(self, what: str) -> str:
        return f"{self.name} {what} (exit status {self.rc}); last lines of {self.log_path}:\n{log_tail(self.log_path)}"

    def stop(self) -> None:
        if self.rc is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGINT)

    def kill(self) -> None:
        if self.rc is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.kill()
            self.proc.wait()
        self.log.close()


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def command(name: str, params_file: Path, runtime: dict[str, Any]) -> list[str]:
    """The command that runs node `name` (or the recorder) with rclpy."""
    cmd = [sys.executable, "-m", "vshp_ros.transport.rclpy_entry", name, "--ros-args",
           "--params-file", str(params_file), "-p", f"use_sim_time:={_fmt(USE_SIM_TIME)}"]
    for key, value in runtime.items():
        cmd += ["-p", f"runtime.{key}:={_fmt(value)}"]
    return cmd


def run_distributed(request: Any, scenario: Any, cfg: Any, duration_s: float, partial_dir: Path,
                    progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Run the scenario on rclpy; leave the bag at partial_dir/bag; return the metrics of the
    transport. Raises ValueError where rclpy is missing, LaunchError when a process fails."""
    problem = missing_ros()
    if problem:
        raise ValueError(problem)
    partial_dir = Path(partial_dir).resolve()
    conf, logs, reports = partial_dir / "config", partial_dir / "logs", partial_dir / "nodes"
    for folder in (conf, logs, reports):
        folder.mkdir(parents=True, exist_ok=True)
    params = conf / "params.yaml"
    cfg.dump(params)
    names = node_names(scenario)
    runtime = {"scenario": request.scenario, "clock": request.clock, "rtf": float(request.realtime_factor),
               "duration_s": float(duration_s), "config_dir": str(conf), "diagnostics_dir": str(reports)}
    env = dict(os.environ)
    # the children import vshp_ros as this process does (also from a source checkout)
    root = str(Path(__file__).resolve().parents[3])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
    children: list[_Child] = []

    def on_term(_signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt  # stops the children in `finally`, like SIGINT

    in_main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGTERM, on_term) if in_main else None
    start = time.perf_counter()
    try:
        bag = {**runtime, "bag_path": str(partial_dir / "bag")}
        children.append(_Child("vshp_recorder", command("recorder", params, bag), logs / "vshp_recorder.log", env,
                               capture=False))
        for name in reversed(names):  # the plant (time master) last
            extra = {"expect_recorder": True, "progress": progress is not None} if name == "plant_simulator" else {}
            children.append(_Child(name, command(name, params, {**runtime, **extra}), logs / f"{name}.log", env,
                                   capture=name == "plant_simulator"))
        plant = children[-1]
        _follow(plant, children, progress)
        _finish(children)
        wall = time.perf_counter() - start
    finally:
        for c in children:
            c.stop()
        end = time.monotonic() + STOP_GRACE_S
        for c in children:
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.proc.wait(timeout=max(0.0, end - time.monotonic()))
            c.kill()
        if in_main:
            signal.signal(signal.SIGTERM, old)
    return _metrics(names, reports, request.clock, wall, duration_s / cfg_tick(cfg), cfg_tick(cfg))


def cfg_tick(cfg: Any) -> float:
    from ...settings.nodes import PlantSimulatorSettings

    return cfg.node("plant_simulator", PlantSimulatorSettings).period_s


def _follow(plant: _Child, children: list[_Child], progress: Callable[[int, int], None] | None) -> None:
    """Relay the plant's progress; fail as soon as a process exits with an error."""
    def reader() -> None:
        assert plant.proc.stdout is not None
        for line in plant.proc.stdout:
            parts = line.split()
            if len(parts) == 3 and parts[0] == "VSHP_PROGRESS" and progress is not None:
                progress(int(parts[1]), int(parts[2]))
            else:
                plant.log.write(line)
                plant.log.flush()

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    while plant.rc is None:
        for c in children:
            if c.rc not in (None, 0):
                raise LaunchError(c.failure("exited early"))
        time.sleep(0.05)
    thread.join(timeout=2.0)
    if plant.rc != 0:
        raise LaunchError(plant.failure("failed"))


def _finish(children: list[_Child]) -> None:
    """After the plant's last tick every node and the recorder stop by themselves."""
    end = time.monotonic() + FINISH_GRACE_S
    while any(c.rc is None for c in children) and time.monotonic() < end:
        time.sleep(0.05)
    for c in children:
        if c.rc not in (None, 0):
            raise LaunchError(c.failure("failed"))
    late = [c.name for c in children if c.rc is None]
    if late:
        raise LaunchError(f"still running {FINISH_GRACE_S:.0f} s after the plant's last tick: {', '.join(late)}")


def _metrics(names: list[str], reports: Path, clock: str, wall: float, ticks: float, tick_s: float
             ) -> dict[str, Any]:
    nodes: dict[str, Any] = {}
    for name in names:
        path = reports / f"{name}.json"
        r = json.loads(path.read_text()) if path.exists() else {}
        inputs = r.get("inputs", {})
        r["rejected"] = sum(i.get("rejected", 0) for i in inputs.values())
        r["stale_steps"] = sum(i.get("stale_steps", 0) for i in inputs.values())
        nodes[name] = r
    transport = {
        "backend": "rclpy", "clock": clock, "processes": len(names) + 1, "ticks": int(round(ticks)),
        "run_wall_s": wall,
        # the plant's ticks phase, tick 0 to the last commands (start-up and discovery excluded)
        "ticks_wall_s": nodes.get("plant_simulator", {}).get("ticks_wall_s"),
        "simulated_per_wall": (ticks * tick_s / nodes["plant_simulator"]["ticks_wall_s"]
                               if nodes.get("plant_simulator", {}).get("ticks_wall_s") else None),
        "missed_deadlines": {n: e.get("deadline_misses", 0) for n, e in nodes.items()},
        "sync_timeouts": {n: sum(e.get("sync_timeouts", {}).values()) for n, e in nodes.items()},
        "rejected": {n: e["rejected"] for n, e in nodes.items()},
        "stale_steps": {n: e["stale_steps"] for n, e in nodes.items()},
        "step_time_ms": {n: e.get("step_time") for n, e in nodes.items()},
        "cpu_s": {n: e.get("cpu_s") for n, e in nodes.items()},
        "latency_ms": None,  # not measured on rclpy (the dds transport measures it)
    }
    return {"clock": clock, "nodes": nodes, "transport": transport}

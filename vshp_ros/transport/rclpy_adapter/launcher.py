"""`vshp run SCENARIO --backend rclpy`: every node of the scenario an rclpy process on a ROS 2
Jazzy machine, plus the rclpy recorder; the bag lands in partial_dir/bag.

Each process is `python -m vshp_ros.transport.rclpy_entry NAME --ros-args -p
runtime.spec:=partial/run.json -p runtime.…` (the same code as `ros2 run vshp_ros NAME`, but it
also runs from a source checkout once vshp_msgs is built and sourced). The plant waits until
every reader and writer is matched, then runs; every node stops after its last tick, the
recorder once it holds every topic's last message. SIGINT or SIGTERM to this process stops
every child as transport/supervisor.py does (SIGINT, then SIGTERM to its process group, then
SIGKILL) and the recorder closes the bag; children also die with this process
(PR_SET_PDEATHSIG). A node that exits with an error fails the run, naming it.

This module imports no rclpy: it only starts and watches processes; where rclpy or vshp_msgs
is missing it says so before starting anything.
"""

from __future__ import annotations

import importlib.util
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..supervisor import ChildProcess, Supervisor, child_env
from ..timeouts import FINISH_GRACE_S, SIGKILL_TIMEOUT_S, SIGTERM_TIMEOUT_S, run_limit_s
from . import security
from .trust import run_enclave

PLANT = "plant_simulator"
RECORDER = "vshp_recorder"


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


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def command(name: str, params_file: Path | None, runtime: dict[str, Any], enclave: str | None = None,
            namespace: str | None = None) -> list[str]:
    """The command that runs node `name` (or the recorder) with rclpy; in `enclave` (SROS2) if
    given; a node in `namespace` (`__ns`: its relative topics move with it) if given."""
    # realtime: every node's ROS clock follows the plant's /clock (use_sim_time), as ROS users
    # expect. sync: the nodes step on message stamps and never read their ROS clock, and
    # use_sim_time would add one /clock delivery per node and tick (a fifth of the run's
    # rclpy work, bench/rclpy.py), so it is off; the launch file keeps it on in both clocks.
    use_sim_time = runtime.get("clock", "sync") == "realtime"
    cmd = [sys.executable, "-m", "vshp_ros.transport.rclpy_entry", name, "--ros-args"]
    if params_file is not None:
        cmd += ["--params-file", str(params_file)]
    cmd += ["-p", f"use_sim_time:={_fmt(use_sim_time)}"]
    if enclave:
        cmd += ["--enclave", enclave]
    if namespace:
        cmd += ["-r", f"__ns:={namespace}"]
    for key, value in runtime.items():
        cmd += ["-p", f"runtime.{key}:={_fmt(value)}"]
    return cmd


def run_distributed(spec: Any, partial_dir: Path, progress: Callable[[int, int], None] | None = None, *,
                    sigterm_timeout_s: float = SIGTERM_TIMEOUT_S,
                    sigkill_timeout_s: float = SIGKILL_TIMEOUT_S,
                    keystore: Path | None = None) -> dict[str, Any]:
    """Run the run spec's nodes (transport/spec.RunSpec, in partial_dir/run.json) on rclpy;
    leave the bag at partial_dir/bag; return the metrics of the transport. Every process reads
    the run from `runtime.spec` (run.json) alone. Raises ValueError where rclpy is missing,
    LaunchError when a process fails. Every process is stopped as transport/supervisor.py
    does: SIGINT, SIGTERM to its group after `sigterm_timeout_s`, SIGKILL after
    `sigkill_timeout_s` more (defaults: transport/timeouts.py)."""
    from ..spec import RUN_SPEC

    problem = missing_ros()
    if problem:
        raise ValueError(problem)
    partial_dir = Path(partial_dir).resolve()
    logs, reports = partial_dir / "logs", partial_dir / "nodes"
    for folder in (logs, reports):
        folder.mkdir(parents=True, exist_ok=True)
    spec_path = partial_dir / RUN_SPEC
    if not spec_path.exists():
        spec.write(spec_path)
    names = spec.node_names
    runtime = {"spec": str(spec_path), "clock": spec.clock, "diagnostics_dir": str(reports)}
    env = child_env()  # the children import vshp_ros as this process does (also from a source checkout)
    enclave = _secure(spec, keystore, partial_dir, env)
    start = time.perf_counter()
    # SIGTERM: a KeyboardInterrupt (the orchestrator installs that handler once for the run)
    with Supervisor(handle_sigterm=False, sigterm_timeout_s=sigterm_timeout_s,
                    sigkill_timeout_s=sigkill_timeout_s) as sup:
        bag = {**runtime, "bag_path": str(partial_dir / "bag")}
        sup.start(RECORDER, command("recorder", None, bag, enclave(security.RECORDER)), logs / f"{RECORDER}.log", env)
        for name in reversed(names):  # the plant (time master) last
            extra = {"expect_recorder": True, "progress": progress is not None} if name == PLANT else {}
            sup.start(name, command(name, None, {**runtime, **extra}, enclave(name), spec.namespace),
                      logs / f"{name}.log", env,
                      protocol=name == PLANT)
        follow(sup, sup[PLANT], progress, run_limit_s(spec.clock, spec.duration_s, spec.rtf))
        wall = time.perf_counter() - start
    return _metrics(names, reports, spec.clock, wall, spec.n_ticks, spec.tick_s)


def _secure(spec: Any, keystore: Path | None, partial_dir: Path, env: dict[str, str]) -> Callable[[str], str | None]:
    """For `--secure` (a `keystore`, checked by the backend): the keystore made ready (every
    enclave's permissions from the policy of the run's schedule, written to
    partial_dir/security_policy.xml), the security variables added to `env`; the enclave of
    each process (unsecured: the run's, trust.run_enclave)."""
    if keystore is None:  # the run's enclave: how its processes tell each other apart (trust.py)
        return lambda _name: run_enclave(spec.run_id) if spec.run_id else None
    security.prepare_keystore(keystore, spec.schedule, partial_dir / "security_policy.xml", env)
    env.update(security.secure_env(keystore))
    return lambda name: security.enclave_of(name, spec.namespace)


def follow(sup: Supervisor, plant: ChildProcess, progress: Callable[[int, int], None] | None,
           limit_s: float, finish_grace_s: float = FINISH_GRACE_S) -> None:
    """Relay the plant's progress until it has exited, failing the run as soon as any process
    exits with an error (or after `limit_s`); then every other process (nodes after their last
    tick, the recorder once it holds every topic's last message) must end by itself within
    `finish_grace_s`."""
    sup.follow(lambda: plant.returncode is not None, limit_s, progress=progress, source=plant)
    sup.follow(lambda: all(c.returncode is not None for c in sup.children), finish_grace_s,
               what="the processes did not end after the plant's last tick")
    sup.check()  # the last ones to end ended well


def _metrics(names: list[str], reports: Path, clock: str, wall: float, ticks: float, tick_s: float
             ) -> dict[str, Any]:
    nodes: dict[str, Any] = {}
    for name in names:
        path = reports / f"{name}.json"
        r = json.loads(path.read_text()) if path.exists() else {}
        inputs = r.get("inputs", {})
        r["rejected"] = sum(i.get("rejected", 0) for i in inputs.values())
        r["stale_steps"] = sum(i.get("stale_steps", 0) for i in inputs.values())
        by_reason: dict[str, int] = {}
        for i in inputs.values():
            for reason, n in i.get("rejected_by_reason", {}).items():
                by_reason[reason] = by_reason.get(reason, 0) + n
        r["rejected_by_reason"] = by_reason
        nodes[name] = r
    transport = {
        "backend": "rclpy", "clock": clock, "processes": len(names) + 1, "ticks": int(round(ticks)),
        "run_wall_s": wall,
        # the plant's ticks phase, tick 0 to the last commands (start-up and discovery excluded)
        "ticks_wall_s": nodes.get("plant_simulator", {}).get("ticks_wall_s"),
        "simulated_per_wall": (ticks * tick_s / nodes["plant_simulator"]["ticks_wall_s"]
                               if nodes.get("plant_simulator", {}).get("ticks_wall_s") else None),
        "missed_deadlines": {n: e.get("missed_deadlines", 0) for n, e in nodes.items()},
        # realtime: due ticks stepped late after a missed /clock, and those never stepped
        "caught_up_ticks": {n: e.get("caught_up_ticks", 0) for n, e in nodes.items()},
        "skipped_ticks": {n: e.get("skipped_ticks", 0) for n, e in nodes.items()},
        "sync_timeouts": {n: sum(e.get("sync_timeouts", {}).values()) for n, e in nodes.items()},
        "rejected": {n: e["rejected"] for n, e in nodes.items()},
        # per node, per reason (nodes/base.py REJECT_REASONS), over its inputs, as on dds
        "rejected_by_reason": {n: e["rejected_by_reason"] for n, e in nodes.items()},
        "stale_steps": {n: e["stale_steps"] for n, e in nodes.items()},
        "step_time_ms": {n: e.get("step_time_ms") for n, e in nodes.items()},
        "cpu_s": {n: e.get("cpu_s") for n, e in nodes.items()},
        "latency_ms": None,  # not measured on rclpy (the dds transport measures it)
    }
    return {"clock": clock, "nodes": nodes, "transport": transport}

"""One plain node (nodes/) as an `rclpy.node.Node` of ROS 2 Jazzy. Imports rclpy: load it only
where ROS 2 is sourced (rclpy_entry checks first), never next to cyclonedds.

- Name: the node's own (`plant_simulator`, ...), no namespace; topics as in nodes/base.py.
- QoS as DESIGN.md §5 (bag.QOS_PROFILES); readers keep a deeper history than writers offer.
- Parameters: declared from the overrides (`--ros-args --params-file FILE ...`), turned back
  into the Config by params.config_from_parameters; `runtime.*` parameters drive the adapter.
- Messages travel as CDR bytes (raw subscriptions, `publish(bytes)`): the rosbags dataclasses
  of messages.py and the rosidl classes share the wire format, so nothing is copied by hand.
- Clock: the plant publishes /clock and is the time master. `sync`: every node steps its due
  ticks as soon as the messages it is owed have arrived (sync.SyncStepper), the plant once the
  commands of the previous tick are in: the numbers equal the in-process run. `realtime`: the
  plant ticks on the wall clock times the real-time factor; the others step on their period
  of sim time as /clock advances (use_sim_time), with the newest inputs.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node as RosNode
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ... import messages as m
from ...bag import QOS_PROFILES, stamp_from_cdr
from ...config import ConfigError, load_scenario
from ...nodes.base import CLOCK
from ...nodes.registry import create_node, node_names
from ...settings.base import SettingsError
from ..schedule import Schedule, tick_at_ns
from .convert import ros_class
from .params import config_from_parameters
from .sync import RealtimeStepper, SyncStepper, step_time_stats

log = logging.getLogger("vshp_ros")

PLANT = "plant_simulator"
READER_DEPTH = 100  # local to the reader; does not affect matching


def qos_profile(name: str, depth: int | None = None) -> QoSProfile:
    q = QOS_PROFILES[name]
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth or q.depth,
        reliability=ReliabilityPolicy.RELIABLE if q.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if q.transient_local else DurabilityPolicy.VOLATILE,
    )


def reader_profile(name: str) -> QoSProfile:
    return qos_profile(name, READER_DEPTH if name == "data" else None)


def parameters_of(node: RosNode) -> dict[str, Any]:
    return {name: p.value for name, p in node.get_parameters_by_prefix("").items()}


class VshpNode(RosNode):
    """A node of nodes/ on rclpy."""

    def __init__(self, name: str):
        super().__init__(name, automatically_declare_parameters_from_overrides=True)
        cfg, self.runtime = config_from_parameters(name, parameters_of(self))
        scenario = load_scenario(self.runtime.scenario)
        names = node_names(scenario)
        if name not in names:
            raise ConfigError(f"{name} does not run in scenario '{self.runtime.scenario}' "
                              f"(its nodes: {', '.join(names)}); set runtime.scenario")
        self.core = create_node(name, cfg, scenario)
        nodes = [self.core if n == name else create_node(n, cfg, scenario) for n in names]
        self.schedule = Schedule.from_nodes(nodes, self.core.tick_s)
        duration = self.runtime.duration_s if self.runtime.duration_s > 0 else scenario.duration_s
        self.n = int(round(duration / self.core.tick_s))
        self.is_plant = name == PLANT
        self.sync = self.runtime.clock == "sync"
        self.stepper = (SyncStepper(self.core, self.schedule, self.n, self.runtime.timeout_s) if self.sync
                        else RealtimeStepper(self.core, self.schedule))
        self.received = 0
        self.interrupted = False
        self._vshp_pubs = {p.topic: (p.qos, self.create_publisher(ros_class(p.msg_type), p.topic,
                                                                    qos_profile(p.qos)))
                            for p in self.core.outputs}
        for port in self.core.inputs:
            self.create_subscription(ros_class(port.msg_type), port.topic, self._receiver(port.topic, port.msg_type),
                                     reader_profile(port.qos), raw=True)
        self._last_k = -1
        self._clock_seen: float | None = None
        if not self.sync and not self.is_plant:
            self.create_subscription(ros_class(m.CLOCK), CLOCK, self._on_clock, reader_profile("clock"), raw=True)
        self.get_logger().info(f"{name}: {self.runtime.clock} clock, ticks 0..{self.n} of "
                               f"{self.core.tick_s} s, period {self.core.period_ticks} ticks")

    # -- messages ---------------------------------------------------------------------------
    def _receiver(self, topic: str, typename: str):
        def callback(data: bytes) -> None:
            self.received += 1
            try:
                msg = m.deserialize(data, typename)
            except Exception as err:  # undecodable bytes: count as a rejected input
                self.core.stats[topic].rejected += 1
                self.get_logger().warning(f"undecodable message on {topic}: {err}", throttle_duration_sec=1.0)
                return
            self.stepper.offer(topic, msg)
        return callback

    def publish(self, outputs: dict[str, Any]) -> None:
        # sporadic (latched) messages first, so they are in place when the regular ones arrive
        order = sorted(outputs, key=lambda t: {"latched": 0, "data": 1, "clock": 2}[self._vshp_pubs[t][0]])
        for topic in order:
            out = outputs[topic]
            for msg in out if isinstance(out, list) else (out,):
                self._vshp_pubs[topic][1].publish(m.serialize(msg))

    def _drain(self, executor: SingleThreadedExecutor, timeout_s: float) -> None:
        """Wait up to timeout_s for something to happen, then take every message already there."""
        executor.spin_once(timeout_sec=timeout_s)
        for _ in range(1000):
            before = self.received
            executor.spin_once(timeout_sec=0.0)
            if self.received == before:
                break

    # -- sync clock -------------------------------------------------------------------------
    def wait_for_graph(self, executor: SingleThreadedExecutor) -> None:
        """The plant starts the run once every node's readers and writers are matched."""
        extra = 1 if self.runtime.expect_recorder else 0
        need_subs = {t: len(self.schedule.consumers(t)) + extra for t, _, _ in self.schedule.topics()}
        need_pubs = {t: len(self.schedule.producers(t)) for s in self.schedule.nodes for t, _, _ in s.inputs}
        deadline = time.monotonic() + self.runtime.discovery_timeout_s
        while True:
            missing = [f"{t} (subscribers {self.count_subscribers(t)}/{n})" for t, n in need_subs.items()
                       if self.count_subscribers(t) < n]
            missing += [f"{t} (publishers {self.count_publishers(t)}/{n})" for t, n in need_pubs.items()
                        if self.count_publishers(t) < n]
            if not missing:
                break
            if time.monotonic() > deadline:
                raise RuntimeError("discovery timed out; still missing: " + ", ".join(missing))
            executor.spin_once(timeout_sec=0.05)
        settle = time.monotonic() + 0.5  # let every pair of endpoints match, not only ours
        while time.monotonic() < settle:
            executor.spin_once(timeout_sec=0.05)

    def run_sync(self, executor: SingleThreadedExecutor) -> None:
        stepper = self.stepper
        assert isinstance(stepper, SyncStepper)
        if self.is_plant:
            self.wait_for_graph(executor)
            stepper.start_waiting()
        while not stepper.done and rclpy.ok():
            for k, outputs in stepper.poll():
                self.publish(outputs)
                self._progress(k)
                if self.is_plant:
                    stepper.start_waiting()
            if stepper.done:
                break
            wait = stepper.seconds_to_timeout()
            self._drain(executor, 0.05 if wait is None else min(wait, 0.05))
        if self.is_plant:  # wait for the commands of the last tick, so every node finished it
            end = time.monotonic() + self.runtime.timeout_s
            while stepper.missing(self.n + 1) and time.monotonic() < end and rclpy.ok():
                self._drain(executor, 0.05)

    # -- realtime clock ---------------------------------------------------------------------
    def run_realtime(self, executor: SingleThreadedExecutor) -> None:
        stepper = self.stepper
        assert isinstance(stepper, RealtimeStepper)
        if not self.is_plant:
            # until the last due tick, or the clock has stopped (a dropped last /clock, a gone plant)
            while self._last_k < self._last_due() and rclpy.ok():
                self._drain(executor, 0.1)
                if self._clock_seen is not None and time.monotonic() - self._clock_seen > self.runtime.timeout_s:
                    self.get_logger().warning(f"/clock stopped at tick {self._last_k}; stopping")
                    break
            return
        self.wait_for_graph(executor)
        wall_period = self.core.tick_s / self.runtime.rtf
        t0 = time.monotonic()
        for k in range(self.n + 1):
            target = t0 + k * wall_period
            while (remaining := target - time.monotonic()) > 0:
                self._drain(executor, remaining)
            if time.monotonic() - target > wall_period:
                stepper.stats.deadline_misses += 1
            _, outputs = stepper.step(k * self.core.tick_s)
            self.publish(outputs)
            self._progress(k)
            if not rclpy.ok():
                return

    def _last_due(self) -> int:
        return self.n - self.n % self.core.period_ticks

    def _on_clock(self, data: bytes) -> None:
        self._clock_seen = time.monotonic()
        k = tick_at_ns(stamp_from_cdr(data), self.core.tick_s)
        k -= k % self.core.period_ticks
        if k <= self._last_k or k > self._last_due():
            return
        if self._last_k >= 0:  # due ticks that passed while this node was busy or /clock dropped
            self.stepper.stats.deadline_misses += (k - self._last_k) // self.core.period_ticks - 1
        self._last_k = k
        start = time.monotonic()
        _, outputs = self.stepper.step(k * self.core.tick_s)
        self.publish(outputs)
        if time.monotonic() - start > self.core.period_s / self.runtime.rtf:
            self.stepper.stats.deadline_misses += 1

    # -- reporting --------------------------------------------------------------------------
    def _progress(self, k: int) -> None:
        if self.is_plant and self.runtime.progress and (k % max(1, self.n // 100) == 0 or k == self.n):
            print(f"VSHP_PROGRESS {k} {self.n}", flush=True)

    def diagnostics(self) -> dict[str, Any]:
        stats = self.stepper.stats
        return {
            **self.core.diagnostics(),
            "transport": "rclpy",
            "clock": self.runtime.clock,
            "steps": stats.steps,
            "sync_timeouts": dict(stats.timeouts),
            "deadline_misses": stats.deadline_misses,
            "step_time": step_time_stats(self.core.step_times_ms),
            "interrupted": self.interrupted,
        }

    def write_diagnostics(self) -> None:
        if self.runtime.diagnostics_dir:
            folder = Path(self.runtime.diagnostics_dir)
            folder.mkdir(parents=True, exist_ok=True)
            (folder / f"{self.core.name}.json").write_text(json.dumps(self.diagnostics(), indent=1, default=str))


def main(name: str, argv: list[str] | None = None) -> int:
    """Run node `name` until its last tick (or SIGINT/SIGTERM); the process exit code."""
    logging.basicConfig(level=logging.WARNING, format=f"[%(levelname)s] {name}: %(message)s")
    rclpy.init(args=sys.argv if argv is None else argv)
    node = None
    try:
        node = VshpNode(name)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        if node.sync:
            node.run_sync(executor)
        else:
            node.run_realtime(executor)
        node.interrupted = not rclpy.ok()  # rclpy's SIGINT/SIGTERM handler shut the context down
        linger = time.monotonic() + 0.5  # let the last messages reach their readers
        while time.monotonic() < linger and rclpy.ok():
            executor.spin_once(timeout_sec=0.05)
        return 0
    except (SettingsError, ConfigError, ValueError) as err:
        print(f"{name}: error: {err}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        if node is not None:
            node.interrupted = True
        return 0
    except RuntimeError as err:
        print(f"{name}: failed: {err}", file=sys.stderr)
        return 1
    finally:
        if node is not None:
            node.write_diagnostics()
            node.destroy_node()
        rclpy.try_shutdown()


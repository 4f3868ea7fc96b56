"""One plain node (nodes/) as an `rclpy.node.Node` of ROS 2 Jazzy. Imports rclpy: load it only
where ROS 2 is sourced (rclpy_entry checks first), never next to cyclonedds.

- Name: the node's own (`plant_simulator`, ...) in the namespace /vshp unless `__ns` (or a
  launch file's namespace) gives another; topics relative to it (nodes/base.relative_topic:
  `plant/measurement`), /clock global, so `__ns:=/x` moves the whole stack to /x/..., as the
  dds backend's `--namespace /x` does.
- QoS as docs/architecture.md §5 (bag.QOS_PROFILES); readers keep a deeper history than writers offer.
- Parameters (ros_parameters.py): the node's own section and the shared groups its model
  reads are declared with fixed types and a ParameterDescriptor (meaning, unit, source, range
  and whether it changes live), the config folder's value as default and `--params-file` or
  `-p` overrides winning; they are turned back into the Config by
  params.config_from_parameters; `runtime.*` parameters drive the adapter. A later `ros2 param
  set` is refused with a reason or, for the node's live parameters, validated and applied from
  its next step. The parameter services have a callback group of their own, answered in a
  thread of their own (loop.SideLoop), so they answer while a step runs.
- Callback-driven, as the ros2/examples nodes: subscription callbacks step the node as soon as
  what it is owed has arrived, steady-clock timers watch discovery, timeouts and (realtime)
  the plant's wall clock; `main` spins them in a wait-set loop (loop.WaitLoop, in place of
  rclpy's executor: a sixth of its CPU per message, bench/rclpy.py --per-message) until the
  node has finished.
- Messages travel as CDR bytes (raw subscriptions, `publish(bytes)`): the rosbags dataclasses
  of messages.py and the rosidl classes share the wire format, so nothing is copied by hand.
- Clock: the plant publishes /clock and is the time master. `sync`: every node steps its due
  ticks as soon as the messages it is owed have arrived (sync.SyncStepper), the plant once the
  commands of the previous tick are in: the numbers equal the in-process run. `realtime`: the
  plant ticks on a wall-clock timer times the real-time factor; the others step on their
  period of sim time as /clock advances (use_sim_time), with the newest inputs.
- While it waits for the graph the plant already publishes /clock, at 1 ns (DISCOVERY_CLOCK_NS):
  rclcpp and rclpy count a ROS time of 0 as "not started", and `ros2 bag record
  --use-sim-time` subscribes to nothing until the clock has started, while the plant waits for
  the recorder's subscriptions before its first tick. 1 ns is still tick 0; the nodes do not
  step on it.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node as RosNode
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rclpy.task import Future
from rclpy.timer import Timer

from ... import messages as m
from ...bag import QOS_PROFILES, stamp_from_cdr
from ...config import Config, ConfigError
from ...nodes.base import CLOCK, NS, relative_topic
from ...nodes.registry import create_node, node_names
from ...settings.base import SettingsError
from ...stats import summary
from ..diagnostics import TYPE as DIAGNOSTICS_TYPE
from ..diagnostics import attach_rclpy
from ..realtime import apply_rt_priority
from ..schedule import stamp_ns_at, tick_at_ns
from ..spec import RunSpec, build_spec
from .convert import ros_class
from .loop import WaitLoop
from .params import RuntimeSettings, config_from_parameters, scenario_with
from .ros_parameters import (
    config_dir_of,
    declare_parameters,
    given_parameters,
    separate_loop_group,
    watch_parameters,
)
from .stop import StopSignal, stop_signal
from .sync import RealtimeStepper, SyncStepper
from .trust import GraphTrust

PLANT = "plant_simulator"
#: history of the regular ("data") readers, local to each (it does not affect matching; the
#: writers offer the table's depth, docs/architecture.md §5): DDS takes samples into a reader's
#: history while its process is busy, so a reader, the recorder included, may stall this many
#: samples (2 s of the 10 ms topics) without a loss; `ros2 bag record` gets it too (recording_qos)
HISTORY_DEPTH = 200
READER_DEPTH = HISTORY_DEPTH
WATCH_PERIOD_S = 0.05  # steady-clock timer: discovery, sync timeouts, a stopped /clock
SETTLE_S = 0.5  # after discovery, let every pair of endpoints match, not only ours
LINGER_S = 0.5  # after the last tick, let the last messages reach their readers
#: realtime: due ticks a node missed the /clock of are caught up to this long back (simulated s);
#: an older gap (a stalled process) is skipped and counted (skipped_ticks)
CATCH_UP_S = 0.1
#: the recorders a plant with `runtime.expect_recorder` waits for: `ros2 bag record`'s node, ours
RECORDER_NODES = ("rosbag2_recorder", "vshp_recorder")
DISCOVERY_CLOCK_NS = 1  # the plant's /clock while the graph forms: started (non-zero), before tick 0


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


def recording_qos(topics: list[tuple[str, str, str]]) -> dict[str, dict[str, Any]]:
    """`ros2 bag record --qos-profile-overrides-path` content for the run's (wire topic, type,
    profile): each topic's QoS of the table, with the regular topics' history HISTORY_DEPTH."""
    out = {}
    for topic, _, name in topics:
        q = QOS_PROFILES[name]
        out[topic] = {"history": "keep_last", "depth": HISTORY_DEPTH if name == "data" else q.depth,
                      "reliability": "reliable" if q.reliable else "best_effort",
                      "durability": "transient_local" if q.transient_local else "volatile"}
    return out


def parameters_of(node: RosNode) -> dict[str, Any]:
    return {name: p.value for name, p in node.get_parameters_by_prefix("").items()}


def steady_clock() -> Clock:
    return Clock(clock_type=ClockType.STEADY_TIME)


class DeclaringNode(LifecycleNode):
    """An rclpy node that declares its parameters from the settings (with descriptors); a
    parameter given but not known is declared too, so the settings name it in their error.
    With `runtime.spec` (the run spec `vshp run` writes, run.json) the defaults are the run's
    resolved parameters; otherwise the config folder's."""

    def __init__(self, name: str):
        super().__init__(name, namespace=NS)  # `__ns` (or a launch namespace) moves it
        try:
            overrides = dict(self._parameter_overrides)
            spec_path = overrides.get("runtime.spec")
            self.run_spec = RunSpec.read(spec_path.value, "runtime.spec") if spec_path and spec_path.value else None
            base = self.run_spec.config() if self.run_spec is not None else Config.load(config_dir_of(self))
            self.base_config = base
            self.declarations = declare_parameters(self, name, base)
            # the set-time rules hold in every lifecycle state (before configure: validated
            # against the config as given, applied by configure)
            self.live_parameters = watch_parameters(self, name, self.declarations, base, None)
        except BaseException:
            # a half-built node would stay in the graph (its participant lives as long as the
            # node), a namesake of the run's node for every later run of this process
            self.destroy_node()
            raise
        self.service_group = self.default_callback_group  # the parameter services'
        separate_loop_group(self)  # the parameter services answer while the loop runs


def node_spec(name: str, cfg: Config, runtime: RuntimeSettings, given: RunSpec | None,
              namespace: str | None = None) -> RunSpec:
    """The run spec a node runs by: `runtime.spec` as it is (clock, ticks, schedule, run id and
    namespace resolved once by `vshp run`), else built from the ROS 2 parameters and
    `runtime.scenario/clock/rtf/duration_s` through transport/spec.build_spec (ros2 launch,
    ros2 run). No other node is built either way."""
    if given is not None:
        return given
    scenario = scenario_with(runtime.scenario, runtime.controller)
    names = node_names(scenario)
    if name not in names:
        raise ConfigError(f"{name} does not run in scenario '{runtime.scenario}' "
                          f"(its nodes: {', '.join(names)}); set runtime.scenario")
    return build_spec(runtime.scenario, scenario, cfg, clock=runtime.clock, rtf=runtime.rtf,
                      duration_s=runtime.duration_s if runtime.duration_s > 0 else None, namespace=namespace)


class VshpNode(DeclaringNode):
    """A node of nodes/ on rclpy, a managed (lifecycle) node driven by its executor's callbacks.

    configure: the parameters read back and validated, the run spec, the plain node, its
    publishers and subscriptions. activate: the I/O starts (the plant forms the graph, then
    ticks; the others step on what arrives). deactivate: inputs are dropped and nothing is
    published, so its consumers see a stale input and take their safe behaviour (the
    governor's fallback for the MPC, docs/architecture.md §11); the plant's clock pauses.
    cleanup: every endpoint and the plain node go (configure again to rerun). shutdown: the
    process ends (exit 0). With `runtime.autostart` (the default) the node configures and
    activates itself; the launch file drives the transitions instead (lifecycle_manager.py)."""

    def __init__(self, name: str):
        super().__init__(name)
        self.interrupted = False
        self.finished = Future()  # main() spins until it is done
        self.error: str | None = None
        self.phase = "unconfigured"
        self.ticks_wall_s: float | None = None  # plant: wall time from tick 0 to the end of the run
        self._io: list[Any] = []  # the endpoints and timers configure made (cleanup destroys them)

    # -- lifecycle transitions --------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._configure()
        except (SettingsError, ConfigError, ValueError) as err:
            self.error = str(err)
            self.get_logger().error(f"configure failed: {err}")
            self._destroy_io()
            return TransitionCallbackReturn.FAILURE
        self.phase = "inactive"
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        now = time.monotonic()
        if self.phase == "paused":  # again after a deactivate: carry on where it stopped
            self.phase = "running"
            if self.is_plant and not self.sync:  # the wall clock resumes at the tick it paused at
                self._t0 = now - self._k * self.core.tick_s / self.rtf
                self._wall_timer.reset()
            elif self.sync:
                self.stepper.start_waiting()
                self._advance()
            else:  # the ticks that passed while inactive are not missed deadlines
                self._last_k = -1
        elif self.is_plant:
            self.phase, self._deadline = "discovery", now + self.runtime.discovery_timeout_s
        else:
            self.phase = "running"
        self.get_logger().info(f"active ({self.phase})")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.phase == "running":
            self.phase = "paused"
            if self._wall_timer is not None:
                self._wall_timer.cancel()
            self.get_logger().warning("deactivated: inputs dropped, nothing published (consumers take their "
                                      "stale-input behaviour)")
        elif self.phase in ("discovery", "settle"):
            self.phase = "inactive"
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._destroy_io()
        self.phase = "unconfigured"
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.get_logger().info("shutdown")
        if not self.finished.done():
            self.finished.set_result(True)
        return TransitionCallbackReturn.SUCCESS

    def _destroy_io(self) -> None:
        for entity in self._io:
            if isinstance(entity, Timer):
                self.destroy_timer(entity)
            elif isinstance(entity, Subscription):
                self.destroy_subscription(entity)
            else:
                self.destroy_publisher(entity)
        self._io = []
        if getattr(self, "core", None) is not None:
            self.live_parameters.attach(self.base_config, None)

    def _configure(self) -> None:
        name = self.get_name()
        cfg, self.runtime = config_from_parameters(name, given_parameters(self), self.base_config)
        if self.run_spec is not None:
            cfg = self.run_spec.config()  # the run's parameters as resolved, not read back from ROS ones
        spec = self.spec = node_spec(name, cfg, self.runtime, self.run_spec, self.get_namespace())
        if name not in spec.node_names:
            raise ConfigError(f"{name} does not run in scenario '{spec.scenario_name}' "
                              f"(its nodes: {', '.join(spec.node_names)})")
        self.core = create_node(name, cfg, spec.scenario_settings())
        self.live_parameters.attach(cfg, self.core)  # live changes from now on reach its next step
        self.core.set_clock(spec.clock)
        self.schedule = spec.schedule
        self.n = spec.n_ticks
        self.clock_name, self.rtf = spec.clock, spec.rtf
        self.is_plant = name == PLANT
        self.sync = spec.clock == "sync"
        # the binding core's rules (transport/binding.py) through the stepper; realtime: the
        # node's time for the stamp checks is the plant's tick (plant) or the newest /clock
        self._clock_ns = 0
        self.stepper = (SyncStepper(self.core, self.schedule, self.n, self.runtime.timeout_s) if self.sync
                        else RealtimeStepper(self.core, self.schedule, source=lambda: self._clock_ns, rtf=self.rtf))
        self.stepper.inputs.on_warning = self.get_logger().warning  # a foreign writer's first message
        self.trust = GraphTrust(self, self.schedule, secure=os.environ.get("ROS_SECURITY_ENABLE", "").lower() == "true")
        # no default QoS-event handlers (incompatible QoS/type warnings): each is a waitable the
        # executor walks on every wake-up, two per endpoint; a ROS tool or node joining with an
        # incompatible QoS still gets the warning from its own endpoint
        self._vshp_pubs = {p.topic: (p.qos, self.create_publisher(
            ros_class(p.msg_type), relative_topic(p.topic), qos_profile(p.qos),
            event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))) for p in self.core.outputs}
        self._vshp_subs = {port.topic: self.create_subscription(
            ros_class(port.msg_type), relative_topic(port.topic), self._receiver(port.topic), reader_profile(port.qos),
            raw=True, event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
            for port in self.core.inputs}
        self._io = [*(pub for _, pub in self._vshp_pubs.values()), *self._vshp_subs.values()]
        self._last_k = -1
        # realtime: how many ticks back a missed /clock's due ticks are caught up (CATCH_UP_S)
        self._catch_up_ticks = round(CATCH_UP_S / self.core.tick_s) // self.core.period_ticks * self.core.period_ticks
        self._clock_seen: float | None = None
        if not self.sync and not self.is_plant:
            self._io.append(self.create_subscription(ros_class(m.CLOCK), CLOCK, self._on_clock,
                                                     reader_profile("clock"), raw=True))
        self._warm_up()
        # phases: "inactive" -> (activate) "discovery" (plant) -> "settle" -> "running" ("paused"
        # while deactivated) -> "ending" (plant: last commands) -> "linger"
        self._deadline = 0.0
        self._discovery_clock = m.serialize(m.clock(DISCOVERY_CLOCK_NS * 1e-9)) if self.is_plant else b""
        self._watch = self.create_timer(WATCH_PERIOD_S, self._on_watch, clock=steady_clock())
        self._wall_timer: Timer | None = None
        self._io.append(self._watch)
        # /diagnostics: its publisher and 1 Hz timer, and the final array after the last tick
        *diagnostics, self._final_diagnostics = attach_rclpy(self, ros_class(DIAGNOSTICS_TYPE), self.stepper,
                                                             spec.clock, steady_clock())
        self._io.extend(diagnostics)
        self._k = 0
        self._t0 = 0.0
        self._ticks_start: float | None = None
        self.get_logger().info(f"{name}: {spec.clock} clock, ticks 0..{self.n} of "
                               f"{self.core.tick_s} s, period {self.core.period_ticks} ticks")

    # -- messages ---------------------------------------------------------------------------
    def _warm_up(self) -> None:
        """Build the (de)serializers of every type now (rosbags' typestore loads lazily, which
        took seconds inside the first callback on a loaded machine), not in the first ticks."""
        for port in (*self.core.inputs, *self.core.outputs):
            msg = m.clock(0.0) if port.msg_type == m.CLOCK else m.make(port.msg_type, 0.0)
            m.stamp_ns(m.deserialize(m.serialize(msg), port.msg_type))

    def _receiver(self, topic: str):
        def callback(data: bytes) -> None:
            # trust (the run its writers announce, from the graph: trust.py; held while the
            # graph does not name them yet), then the binding core's rules (_offer)
            if self.phase not in ("running", "ending"):
                return  # not active (or not yet stepping): dropped, as a stopped node's input
            self.trust.receive(topic, self._vshp_subs[topic], data, self._offer)
        return callback

    def _offer(self, topic: str, data: bytes, writer: tuple[str | None, str]) -> None:
        """Decoding, stamp admission and the ordered queue: the binding core's (a foreign,
        undecodable, future or stale message is rejected there, by Node.reject)."""
        if self.phase not in ("running", "ending"):
            return  # deactivated while its message was held
        self.stepper.offer(topic, data, writer)
        if self.sync:
            self._advance()

    def publish(self, outputs: dict[str, Any]) -> None:
        # sporadic (latched) messages first, so they are in place when the regular ones arrive
        order = sorted(outputs, key=lambda t: {"latched": 0, "data": 1, "clock": 2}[self._vshp_pubs[t][0]])
        for topic in order:
            out = outputs[topic]
            for msg in out if isinstance(out, list) else (out,):
                self._vshp_pubs[topic][1].publish(m.serialize(msg))

    # -- the watch timer: discovery, timeouts, end of run ------------------------------------
    def _on_watch(self) -> None:
        self.trust.release()  # messages held until the graph names their writers
        now = time.monotonic()
        if self.phase == "discovery":
            self._clock_pub_zero()
            if now < self._deadline and self._missing_endpoints():
                return
            missing = self._missing_endpoints()
            if missing:
                self._fail("discovery timed out; still missing: " + ", ".join(missing))
                return
            self.phase, self._deadline = "settle", now + SETTLE_S
        elif self.phase == "settle":
            self._clock_pub_zero()
            if now >= self._deadline:
                self._start()
        elif self.phase == "running":
            if self.sync:
                self._advance()  # steps a tick whose owed input timed out
            elif not self.is_plant and self._clock_seen is not None \
                    and now - self._clock_seen > self.runtime.timeout_s:
                self.get_logger().warning(f"/clock stopped at tick {self._last_k}; stopping")
                self._end()
        elif self.phase == "ending":
            if not self.stepper.missing(self.n + 1) or now >= self._deadline:
                self._end()
        elif self.phase == "linger" and now >= self._deadline and not self.finished.done():
            self.finished.set_result(True)

    def _clock_pub_zero(self) -> None:
        """The time master publishes its discovery clock (1 ns) while the graph forms."""
        self._vshp_pubs[CLOCK][1].publish(self._discovery_clock)

    def _missing_endpoints(self) -> list[str]:
        """The plant starts the run once every node's readers and writers are matched, and with
        `runtime.expect_recorder` the recorder's own (by its node's name: another subscriber,
        such as `ros2 topic echo`, does not stand in for it, so the bag holds tick 0)."""
        extra = 1 if self.runtime.expect_recorder else 0
        need_subs = {t: len(self.schedule.consumers(t)) + extra for t, _, _ in self.schedule.topics()}
        need_pubs = {t: len(self.schedule.producers(t)) for s in self.schedule.nodes for t, _, _ in s.inputs}
        subs = {t: self.count_subscribers(relative_topic(t)) for t in need_subs}  # in this node's namespace
        pubs = {t: self.count_publishers(relative_topic(t)) for t in need_pubs}
        missing = [f"{t} (subscribers {subs[t]}/{n})" for t, n in need_subs.items() if subs[t] < n]
        missing += [f"{t} (publishers {pubs[t]}/{n})" for t, n in need_pubs.items() if pubs[t] < n]
        if extra and not missing:
            missing += [f"{t} (the recorder's subscription)" for t in need_subs
                        if not any(i.node_name in RECORDER_NODES
                                   for i in self.get_subscriptions_info_by_topic(relative_topic(t)))]
        return missing

    def _start(self) -> None:
        self.phase = "running"
        self._ticks_start = time.monotonic()
        if self.sync:
            self.stepper.start_waiting()
            self._advance()
        else:
            self._t0 = time.monotonic()
            self._wall_timer = self.create_timer(self.core.tick_s / self.rtf, self._on_wall_tick,
                                                 clock=steady_clock())
            self._io.append(self._wall_timer)
            self._on_wall_tick()

    def _end(self) -> None:
        if self.phase in ("linger", "done"):
            return
        if self._ticks_start is not None:
            self.ticks_wall_s = time.monotonic() - self._ticks_start
        if self._wall_timer is not None:
            self._wall_timer.cancel()
        self._final_diagnostics()  # stamped at its last tick: every bag holds it (the recorder waits)
        self.phase, self._deadline = "linger", time.monotonic() + LINGER_S

    def _fail(self, why: str) -> None:
        self.error = why
        self.phase = "done"
        if not self.finished.done():
            self.finished.set_result(False)

    # -- sync clock -------------------------------------------------------------------------
    def _advance(self) -> None:
        """Step every due tick whose owed inputs are in (or timed out) and publish."""
        if self.phase != "running":
            return
        stepper = self.stepper
        assert isinstance(stepper, SyncStepper)
        for k, outputs in stepper.poll():
            self.publish(outputs)
            self._progress(k)
            if self.is_plant:
                stepper.start_waiting()
        if stepper.done:
            if self.is_plant:  # wait for the commands of the last tick, so every node finished it
                self.phase, self._deadline = "ending", time.monotonic() + self.runtime.timeout_s
            else:
                self._end()

    # -- realtime clock ---------------------------------------------------------------------
    def _on_wall_tick(self) -> None:
        """The plant's wall-clock timer (period tick_s / rtf): step every tick whose wall time
        t0 + k * period has come. A late timer (rcl skips the periods it missed) catches up
        with the ticks due meanwhile; a tick stepped more than a period late is a missed deadline."""
        if self.phase != "running":
            return
        stepper = self.stepper
        assert isinstance(stepper, RealtimeStepper)
        wall_period = self.core.tick_s / self.rtf
        while self._k <= self.n and (late := time.monotonic() - (self._t0 + self._k * wall_period)) >= 0:
            if late > wall_period:
                stepper.stats.missed_deadlines += 1
            self._clock_ns = stamp_ns_at(self._k, self.core.tick_s)
            _, outputs = stepper.step(self._k * self.core.tick_s)
            self.publish(outputs)
            self._progress(self._k)
            self._k += 1
        if self._k > self.n:
            self._end()

    def _last_due(self) -> int:
        return self.n - self.n % self.core.period_ticks

    def _on_clock(self, data: bytes) -> None:
        self._clock_seen = time.monotonic()
        stamp = stamp_from_cdr(data)
        if self.phase != "running" or stamp == DISCOVERY_CLOCK_NS:
            return
        self._clock_ns = max(self._clock_ns, stamp)
        period = self.core.period_ticks
        k = tick_at_ns(stamp, self.core.tick_s)
        k -= k % period
        if k <= self._last_k or k > self._last_due():
            return
        stats = self.stepper.stats
        # due ticks whose /clock this node missed (busy, descheduled: the /clock reader keeps
        # only the newest) are stepped now, in order, each with its own tick's inputs: none is
        # skipped, each is a missed deadline; only beyond CATCH_UP_S is the gap skipped
        first = self._last_k + period if self._last_k >= 0 else k
        back = self._catch_up_ticks
        if k - first > back:
            stats.skipped_ticks += (k - back - first) // period
            first = k - back
        for j in range(first, k, period):
            self._step_at(j, catch_up=True)
            stats.caught_up_ticks += 1
            stats.missed_deadlines += 1
        start = time.monotonic()
        self._step_at(k)
        if time.monotonic() - start > self.core.period_s / self.rtf:
            stats.missed_deadlines += 1
        if k >= self._last_due():
            self._end()

    def _step_at(self, k: int, catch_up: bool = False) -> None:
        self._last_k = k
        _, outputs = self.stepper.step(k * self.core.tick_s, catch_up)
        self.publish(outputs)

    # -- reporting --------------------------------------------------------------------------
    def _progress(self, k: int) -> None:
        if self.is_plant and self.runtime.progress and (k % max(1, self.n // 100) == 0 or k == self.n):
            print(f"VSHP_PROGRESS {k} {self.n}", flush=True)

    def diagnostics(self) -> dict[str, Any]:
        return {
            **self.core.diagnostics(),
            **self.stepper.inputs.report(),  # the binding core's report, as a dds node's
            "transport": "rclpy",
            "clock": self.clock_name,
            **self.stepper.stats.report(),  # steps, sync timeouts, missed, skipped and caught-up ticks
            "step_time_ms": summary(self.core.step_times_ms),
            "interrupted": self.interrupted,
            "cpu_s": time.process_time(),
            "ticks_wall_s": self.ticks_wall_s,
        }

    def write_diagnostics(self) -> None:
        if self.phase != "unconfigured" and self.runtime.diagnostics_dir:
            folder = Path(self.runtime.diagnostics_dir)
            folder.mkdir(parents=True, exist_ok=True)
            (folder / f"{self.core.name}.json").write_text(json.dumps(self.diagnostics(), indent=1, default=str))


class RosLogHandler(logging.Handler):
    """Python logging of the package (nodes/, control/: staleness, rejections, solver warnings)
    into the node's logger, so that it reaches /rosout and the console as ROS 2 prints it."""

    def __init__(self, ros_node: RosNode):
        super().__init__()
        self.logger = ros_node.get_logger()

    def emit(self, record: logging.LogRecord) -> None:
        # one call site per severity: rclpy keys a logger call by its caller's line
        text, level = record.getMessage(), record.levelno
        if level >= logging.ERROR:
            self.logger.error(text)
        elif level >= logging.WARNING:
            self.logger.warning(text)
        elif level >= logging.INFO:
            self.logger.info(text)
        else:
            self.logger.debug(text)


def spin(loop: Any, finished: Future, stop: StopSignal) -> None:
    """Spin `loop` (a WaitLoop, or an rclpy executor) until `finished` or a stop signal
    (checked at least every WATCH_PERIOD_S)."""
    while not finished.done() and stop.caught is None:
        loop.spin_once(timeout_sec=WATCH_PERIOD_S)


def autostart(node: VshpNode) -> None:
    """configure and activate, as a lifecycle manager would; a failed configure is the error."""
    if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
        raise ConfigError(node.error or "configure failed")
    node.trigger_activate()


def main(name: str, argv: list[str] | None = None) -> int:
    """Run node `name` until its last tick, a lifecycle shutdown or SIGINT/SIGTERM; the exit code."""
    stop = stop_signal()
    logging.basicConfig(level=logging.WARNING, format=f"[%(levelname)s] {name}: %(message)s")
    rclpy.init(args=sys.argv if argv is None else argv, signal_handler_options=SignalHandlerOptions.NO)
    node = loop = None
    package_log = logging.getLogger("vshp_ros")
    try:
        node = VshpNode(name)
        # before the executor (its threads inherit the policy) and before configure, which a
        # lifecycle manager may call much later: the parameter as given, else the run spec's
        spec_priority = node.run_spec.rt_priority if node.run_spec is not None else 0
        apply_rt_priority(node.get_parameter("runtime.rt_priority").value or spec_priority, "runtime.rt_priority")
        package_log.addHandler(RosLogHandler(node))
        package_log.propagate = False  # printed once, by the ROS 2 logger
        # the wait-set loop (loop.py): the loop's callbacks in this thread, the parameter
        # services in another
        loop = WaitLoop(node, side=(node.service_group,))
        if node.get_parameter("runtime.autostart").value:
            autostart(node)
        spin(loop, node.finished, stop)
        node.interrupted = stop.caught is not None
        if node.error:
            print(f"{name}: failed: {node.error}", file=sys.stderr)
            return 1
        return 0
    except (SettingsError, ConfigError, ValueError) as err:
        print(f"{name}: error: {err}", file=sys.stderr)
        return 2
    except ExternalShutdownException:
        if node is not None:
            node.interrupted = True
        return 0
    finally:
        if loop is not None:
            loop.shutdown()
        if node is not None:
            node.write_diagnostics()
            node.destroy_node()
        rclpy.try_shutdown()

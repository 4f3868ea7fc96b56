"""The recorder of `vshp run --backend rclpy`: an rclpy node `vshp_recorder` subscribing (raw
CDR) to every topic of the run and writing it to a rosbag2 bag with bag.BagWriter, each message
at its header stamp (sim time), so the bag has the same order and times as the in-process run.

It stops by itself once every regular topic has reached the stamp of its last tick (or on
SIGINT/SIGTERM, or after `runtime.timeout_s` with nothing new once the run has started), and
always closes the bag. Messages of writers outside the run (trust.py) are not recorded, and
counted. (`ros2 launch ... record:=true` uses `ros2 bag record` instead.)
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node as RosNode
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from ... import messages as m
from ...bag import BagWriter, stamp_from_cdr
from ...config import ConfigError, load_scenario
from ...nodes.base import normalize_namespace, topic_name
from ...settings.base import SettingsError
from ..diagnostics import ENDPOINT as DIAGNOSTICS
from ..diagnostics import final_stamps_ns, node_of
from ..schedule import tick_at_ns, trusted_run
from ..spec import RunSpec, build_spec
from .convert import ros_class
from .loop import WaitLoop
from .node import WATCH_PERIOD_S, parameters_of, qos_profile, spin, steady_clock
from .params import config_from_parameters
from .stop import stop_signal
from .sync import final_ticks
from .trust import GraphTrust

NAME = "vshp_recorder"
DEPTH = {"data": 1000, "clock": 100, "latched": 10}


class BagRecorderNode(RosNode):
    def __init__(self) -> None:
        super().__init__(NAME, automatically_declare_parameters_from_overrides=True)
        params = parameters_of(self)
        spec_path = params.get("runtime.spec")
        given = RunSpec.read(spec_path, "runtime.spec") if spec_path else None
        cfg, self.runtime = config_from_parameters(NAME, params, given.config() if given else None)
        if not self.runtime.bag_path:
            raise ConfigError("runtime.bag_path: the recorder needs the bag folder to write")
        spec = given or build_spec(self.runtime.scenario, load_scenario(self.runtime.scenario), cfg,
                                   clock=self.runtime.clock, rtf=self.runtime.rtf,
                                   duration_s=self.runtime.duration_s if self.runtime.duration_s > 0 else None)
        self.schedule = spec.schedule  # from the node classes' ports: no node is built here
        n = spec.n_ticks
        topics = [*self.schedule.topics(), DIAGNOSTICS]  # and every node's /diagnostics
        data = {t for t, _, qos in topics if qos == "data"}
        self.final = {t: k for t, k in final_ticks(self.schedule, n).items() if t in data}
        # and every node's final array (published after its last tick), by node
        self.final_diagnostics = final_stamps_ns(self.schedule, n)
        self.newest_diagnostics: dict[str, int] = {}
        self.newest: dict[str, int] = {}
        self.last_arrival: float | None = None
        ns = spec.namespace  # the wire names of the run's namespace, as the dds recorder writes them
        self.bag = BagWriter(Path(self.runtime.bag_path), [(topic_name(t, ns), ty, q) for t, ty, q in topics],
                             custom_data={**spec.notes(), "vshp_ros.clock": spec.clock, "vshp_ros.namespace": ns})
        # the run's trust rule (trust.py), as the dds recorder's: other runs' writers stay out;
        # the producers are in the run's namespace, not in the recorder's own
        self.trust = GraphTrust(self, self.schedule, secure=os.environ.get("ROS_SECURITY_ENABLE", "").lower() == "true",
                                namespace=normalize_namespace(ns))
        self.rejected_foreign: dict[str, int] = {}
        self._subs: dict[str, Any] = {}
        try:
            for topic, typename, qos in topics:
                self._subs[topic] = self.create_subscription(ros_class(typename), topic_name(topic, ns),
                                                             self._writer(topic, ns), qos_profile(qos, DEPTH[qos]),
                                                             raw=True)
        except BaseException:
            self.bag.close()
            raise
        self.finished = Future()  # main() spins until the run is recorded (or has gone quiet)
        self.create_timer(WATCH_PERIOD_S, self._on_watch, clock=steady_clock())

    def _on_watch(self) -> None:
        self.trust.release()  # messages held until the graph names their writers
        if (self.complete or self.idle) and not self.finished.done():
            self.finished.set_result(self.complete)

    def _writer(self, topic: str, ns: str):
        wire = topic_name(topic, ns)

        def record(_: str, data: bytes, writer: tuple[str | None, str]) -> None:
            if not trusted_run(writer[0], self.schedule.run_id):
                self.rejected_foreign[topic] = self.rejected_foreign.get(topic, 0) + 1
                return
            stamp = stamp_from_cdr(data)
            self.bag.write(wire, stamp, data)
            if topic == DIAGNOSTICS[0]:
                self._diagnostics_of(data, stamp)
            else:
                self.newest[topic] = max(self.newest.get(topic, -1), tick_at_ns(stamp, self.schedule.tick_s))
            self.last_arrival = time.monotonic()

        def callback(data: bytes) -> None:  # held while the graph does not name its writers (trust.py)
            self.trust.receive(topic, self._subs[topic], data, record)
        return callback

    def _diagnostics_of(self, data: bytes, stamp: int) -> None:
        """Note the node and stamp of a DiagnosticArray (about 1 Hz per node: decoding is cheap)."""
        try:
            node = node_of(m.deserialize(data, DIAGNOSTICS[1]))
        except Exception:  # an undecodable array is recorded; it just ends nothing
            return
        if node is not None:
            self.newest_diagnostics[node] = max(self.newest_diagnostics.get(node, -1), stamp)

    @property
    def complete(self) -> bool:
        return (all(self.newest.get(t, -1) >= k for t, k in self.final.items())
                and all(self.newest_diagnostics.get(name, -1) >= ns for name, ns in self.final_diagnostics.items()))

    @property
    def idle(self) -> bool:
        return self.last_arrival is not None and time.monotonic() - self.last_arrival > self.runtime.timeout_s


def main(argv: list[str] | None = None) -> int:
    stop = stop_signal()  # SIGINT/SIGTERM end the spin loop, the bag is closed below
    rclpy.init(args=sys.argv if argv is None else argv, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = BagRecorderNode()
        spin(WaitLoop(node), node.finished, stop)  # loop.py: every callback in this thread
        if node.rejected_foreign:
            print(f"{NAME}: rejected messages of writers outside the run: {node.rejected_foreign}", file=sys.stderr)
        if not node.complete:
            short = {t: (node.newest.get(t, -1), k) for t, k in node.final.items() if node.newest.get(t, -1) < k}
            tick = node.schedule.tick_s
            short.update({f"{DIAGNOSTICS[0]} of {name}": (tick_at_ns(node.newest_diagnostics.get(name, -1), tick),
                                                          tick_at_ns(ns, tick))
                          for name, ns in node.final_diagnostics.items() if node.newest_diagnostics.get(name, -1) < ns})
            print(f"{NAME}: stopped before the last tick of {short}", file=sys.stderr)
        return 0
    except (SettingsError, ConfigError, ValueError) as err:
        print(f"{NAME}: error: {err}", file=sys.stderr)
        return 2
    except ExternalShutdownException:
        return 0
    finally:
        if node is not None:
            node.bag.close()
            node.destroy_node()
        rclpy.try_shutdown()

"""A hostile, unsecured rclpy process for test_rclpy_secure.py (not a test module): it claims
the plant's command topics and sends g* = 1.3, P_g* = 1 and a converter command of 0 at 50 Hz,
stamped one tick after the newest /clock it hears (so an unsecured run would accept them).
Prints "ready" once publishing, and at the end one JSON line: what it sent and heard."""

from __future__ import annotations

import json
import sys
import time

import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy

from vshp_ros import messages as m
from vshp_ros.nodes import base
from vshp_ros.transport.rclpy_adapter.convert import ros_class, to_ros
from vshp_ros.transport.rclpy_adapter.node import qos_profile


def main(seconds: float) -> int:
    rclpy.init()
    node = rclpy.create_node("mpc_controller")  # the name of the node it impersonates
    heard = {"clock": 0, "t": 0.0}

    def on_clock(msg) -> None:
        heard["clock"] += 1
        heard["t"] = msg.clock.sec + msg.clock.nanosec * 1e-9

    node.create_subscription(ros_class(m.CLOCK), base.CLOCK, on_clock,
                             QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    setpoints = node.create_publisher(ros_class(m.SETPOINTS), base.SETPOINTS, qos_profile("data"))
    command = node.create_publisher(ros_class(m.CONVERTER_COMMAND), base.VSG_COMMAND, qos_profile("data"))
    sent = 0
    end = time.monotonic() + seconds
    print("ready", flush=True)
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.02)
        t = heard["t"] + 0.01
        setpoints.publish(to_ros(m.make(m.SETPOINTS, t, g_ref=1.3, p_g_ref=1.0, source="mpc")))
        command.publish(to_ros(m.make(m.CONVERTER_COMMAND, t, p_g_cmd=0.0, saturated=False)))
        sent += 1
    print(json.dumps({"sent": sent, "clock_heard": heard["clock"]}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(float(sys.argv[1])))

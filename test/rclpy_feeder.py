"""A publisher in its own process (its own participant and enclave), for test_rclpy_faults:
`python rclpy_feeder.py NODE_NAME TOPIC TYPE T0 T1 ... --ros-args --enclave E` publishes one
message of TYPE stamped at each Ti on TOPIC once a subscriber has matched, then lingers 1 s
so every message is delivered. Run under the ROS venv with the workspace sourced."""

from __future__ import annotations

import sys
import time

import rclpy

from vshp_ros import messages as m
from vshp_ros.nodes.base import NS
from vshp_ros.transport.rclpy_adapter.convert import ros_class
from vshp_ros.transport.rclpy_adapter.node import qos_profile


def main() -> None:
    args = rclpy.utilities.remove_ros_args(sys.argv)[1:]
    name, topic, typename, stamps = args[0], args[1], args[2], [float(t) for t in args[3:]]
    rclpy.init(args=sys.argv)
    node = rclpy.create_node(name, namespace=NS)  # where the run's nodes are (`__ns` moves it)
    pub = node.create_publisher(ros_class(typename), topic, qos_profile("data"))
    deadline = time.monotonic() + 60
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(1.0)  # the subscriber's graph learns our node and enclave
    for t in stamps:
        pub.publish(m.serialize(m.make(typename, t)))
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()

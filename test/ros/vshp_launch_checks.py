"""Checks shared by the launch_testing tests of launch/vshp.launch.py (launchtest_*.py).

They run on a ROS 2 Jazzy machine with the workspace built and sourced, under the ROS venv's
pytest 8.3.5 (`colcon test`, see docs/ros2.md), never in the pip-side suite. A launch test
starts the launch file with record:=true; an rclpy node of the test, subscribed before the
loop's nodes have started, checks that every node is in the graph and that the outputs
arrive by name and type; after shutdown every process must have exited cleanly and
`ros2 bag info` must list every topic of the run with messages.

Waits are generous (the machine may be loaded: six Python processes import numpy and scipy
at once); they bound a failure, they do not time anything.
"""

from __future__ import annotations

import os
import re
import subprocess
import time
import unittest
from pathlib import Path

import launch_testing.actions
import launch_testing.asserts
import rclpy
from ament_index_python.packages import get_package_share_directory
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource

import launch
from vshp_ros import messages as m
from vshp_ros.nodes import base as topics
from vshp_ros.transport.rclpy_adapter.convert import ros_class
from vshp_ros.transport.rclpy_adapter.node import qos_profile

WAIT_S = 180.0
NODES = ["plant_simulator", "pll_estimator", "kalman_filter", "mpc_controller", "pid_governor", "vsg_controller"]
WATCHED = {
    topics.MEASUREMENT: m.PLANT_MEASUREMENT,
    topics.FREQUENCY: m.FREQUENCY_ESTIMATE,
    topics.KALMAN: m.HYDRAULIC_ESTIMATE,
    topics.SETPOINTS: m.SETPOINTS,
    topics.VSG_COMMAND: m.CONVERTER_COMMAND,
}
#: every topic of an MPC run: the bag must hold each (events: the load step at t = 0)
ALL_TOPICS = [topics.CLOCK, topics.STATE, topics.VOLTAGE, topics.EVENTS, topics.POWER_BALANCE,
              topics.MPC_DIAGNOSTICS, topics.MPC_SETPOINTS, *WATCHED, "/diagnostics"]


def description(clock: str, duration: str, bag: Path) -> launch.LaunchDescription:
    share = get_package_share_directory("vshp_ros")
    vshp = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(os.path.join(share, "launch", "vshp.launch.py")),
        launch_arguments={"scenario": "load-step-1pct", "clock": clock, "duration": duration,
                          "record": "true", "bag": str(bag)}.items())
    return launch.LaunchDescription([vshp, launch_testing.actions.ReadyToTest()])


def bag_info_counts(bag: Path) -> dict[str, tuple[str, int]]:
    """topic -> (type, message count) as `ros2 bag info` prints them."""
    out = subprocess.run(["ros2", "bag", "info", str(bag)], capture_output=True, text=True, check=True).stdout
    found = re.findall(r"Topic: (\S+) \| Type: (\S+) \| Count: (\d+)", out)
    assert "Storage id: mcap" in " ".join(out.split()), out
    return {topic: (typ, int(count)) for topic, typ, count in found}


class LoopChecks(unittest.TestCase):
    """While the launch runs (subclassed by each launchtest file)."""

    got: dict[str, list]

    @classmethod
    def setUpClass(cls):
        rclpy.init()
        cls.node = rclpy.create_node("vshp_launch_test")
        cls.got = {topic: [] for topic in WATCHED}
        # subscribed at once: the loop's nodes take seconds to start, and a sync run is fast
        cls.subs = [cls.node.create_subscription(ros_class(typ), topic, cls.got[topic].append,
                                                 qos_profile("data", 1000)) for topic, typ in WATCHED.items()]

    @classmethod
    def tearDownClass(cls):
        cls.node.destroy_node()
        rclpy.shutdown()

    def test_every_node_is_in_the_graph(self):
        end = time.monotonic() + WAIT_S
        names: list[str] = []
        while time.monotonic() < end and not set(NODES) <= set(names):
            rclpy.spin_once(self.node, timeout_sec=0.2)
            names = self.node.get_node_names()
        self.assertLessEqual(set(NODES), set(names))

    def test_loop_outputs_arrive_by_name_and_type(self):
        end = time.monotonic() + WAIT_S
        while time.monotonic() < end and not all(len(v) >= 5 for v in self.got.values()):
            rclpy.spin_once(self.node, timeout_sec=0.1)
        for topic, typ in WATCHED.items():
            self.assertGreaterEqual(len(self.got[topic]), 5, topic)
            self.assertIsInstance(self.got[topic][0], ros_class(typ))
        self.assertTrue(all(0.7 < msg.omega < 1.3 for msg in self.got[topics.MEASUREMENT]))
        self.assertTrue(all(msg.source in ("mpc", "fallback") for msg in self.got[topics.SETPOINTS]))
        self.assertTrue(all(0.0 <= msg.p_g_cmd <= 1.0 for msg in self.got[topics.VSG_COMMAND]))
        self.assertTrue(all(abs(msg.delta_f) < 0.05 for msg in self.got[topics.FREQUENCY]))


class AfterShutdownChecks(unittest.TestCase):
    """After the launch has shut down (subclassed with @launch_testing.post_shutdown_test())."""

    bag: Path

    def test_processes_exit_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)

    def test_ros2_bag_info_lists_every_topic_with_messages(self):
        counts = bag_info_counts(self.bag)
        for topic in ALL_TOPICS:
            self.assertIn(topic, counts)
            self.assertGreater(counts[topic][1], 0, topic)
        self.assertEqual(counts[topics.MEASUREMENT][0], m.PLANT_MEASUREMENT)
        self.assertEqual(counts[topics.CLOCK][0], m.CLOCK)

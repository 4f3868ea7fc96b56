"""launch_testing test of launch/vshp.launch.py, for ROS 2 Jazzy machines.

Not collected by the pip-side pytest run (the file name does not match test_*.py): Jazzy's
launch_testing breaks under pytest >= 8.4, so run it with Ubuntu 24.04's pytest 7 or with
launch_test, the workspace built and sourced (docs/ros2.md):

    launch_test test/ros/launchtest_vshp.py
    python3 -m pytest test/ros/launchtest_vshp.py

It launches the 1 % load step (realtime clock, 20 s, recording on) and checks from a separate
rclpy node that every node is in the graph and the loop's outputs arrive by name and type with
plausible values; after shutdown, that every process exited cleanly and the recording is a
readable version-9 MCAP bag holding every topic.
"""

from __future__ import annotations

import os
import tempfile
import time
import unittest
from pathlib import Path

import launch_testing
import launch_testing.actions
import launch_testing.asserts
import pytest
import rclpy
from ament_index_python.packages import get_package_share_directory
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource

# (ruff sorts `launch` as first-party because this repository has a launch/ folder)
import launch
from vshp_ros import bag
from vshp_ros import messages as m
from vshp_ros.nodes import base as topics
from vshp_ros.transport.rclpy_adapter.convert import ros_class
from vshp_ros.transport.rclpy_adapter.node import qos_profile

BAG = Path(tempfile.mkdtemp(prefix="vshp_launchtest_")) / "bag"
NODES = ["plant_simulator", "pll_estimator", "kalman_filter", "mpc_controller", "vsg_controller"]
WATCHED = {
    topics.MEASUREMENT: m.PLANT_MEASUREMENT,
    topics.FREQUENCY: m.FREQUENCY_ESTIMATE,
    topics.KALMAN: m.HYDRAULIC_ESTIMATE,
    topics.SETPOINTS: m.SETPOINTS,
    topics.VSG_COMMAND: m.CONVERTER_COMMAND,
}


@pytest.mark.launch_test
def generate_test_description():
    share = get_package_share_directory("vshp_ros")
    vshp = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(os.path.join(share, "launch", "vshp.launch.py")),
        launch_arguments={"scenario": "load-step-1pct", "clock": "realtime", "duration": "20.0",
                          "record": "true", "bag": str(BAG)}.items())
    return launch.LaunchDescription([vshp, launch_testing.actions.ReadyToTest()])


class TestLoopOverTopics(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rclpy.init()
        cls.node = rclpy.create_node("vshp_launch_test")

    @classmethod
    def tearDownClass(cls):
        cls.node.destroy_node()
        rclpy.shutdown()

    def test_every_node_is_in_the_graph(self):
        end = time.monotonic() + 30.0
        names: list[str] = []
        while time.monotonic() < end and not set(NODES) <= set(names):
            rclpy.spin_once(self.node, timeout_sec=0.2)
            names = self.node.get_node_names()
        self.assertLessEqual(set(NODES), set(names))

    def test_loop_outputs_arrive_by_name_and_type(self):
        got: dict[str, list] = {topic: [] for topic in WATCHED}
        subs = [self.node.create_subscription(ros_class(typ), topic, got[topic].append, qos_profile("data", 100))
                for topic, typ in WATCHED.items()]
        try:
            end = time.monotonic() + 30.0
            while time.monotonic() < end and not all(len(v) >= 5 for v in got.values()):
                rclpy.spin_once(self.node, timeout_sec=0.1)
        finally:
            for sub in subs:
                self.node.destroy_subscription(sub)
        for topic, typ in WATCHED.items():
            self.assertGreaterEqual(len(got[topic]), 5, topic)
            self.assertIsInstance(got[topic][0], ros_class(typ))
        self.assertTrue(all(0.7 < msg.omega < 1.3 for msg in got[topics.MEASUREMENT]))
        self.assertTrue(all(msg.source in ("mpc", "fallback") for msg in got[topics.SETPOINTS]))
        self.assertTrue(all(0.0 <= msg.p_g_cmd <= 1.0 for msg in got[topics.VSG_COMMAND]))
        self.assertTrue(all(abs(msg.delta_f) < 0.05 for msg in got[topics.FREQUENCY]))


@launch_testing.post_shutdown_test()
class TestAfterShutdown(unittest.TestCase):
    def test_processes_exit_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)

    def test_the_recording_is_a_readable_mcap_bag_of_every_topic(self):
        text = bag.info(BAG)
        self.assertIn("Storage id:        mcap", text)
        counts = bag.message_counts(BAG)
        for topic in [topics.CLOCK, topics.STATE, topics.VOLTAGE, topics.POWER_BALANCE, topics.MPC_DIAGNOSTICS,
                      *WATCHED]:
            self.assertGreater(counts.get(topic, 0), 0, topic)
        decoded = sum(1 for _ in bag.read_messages(BAG, [topics.SETPOINTS]))
        self.assertEqual(decoded, counts[topics.SETPOINTS])

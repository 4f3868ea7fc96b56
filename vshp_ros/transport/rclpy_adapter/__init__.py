"""The rclpy transport: every node an `rclpy.node.Node` for ROS 2 Jazzy machines (docs/architecture.md §2).

Modules without rclpy (importable anywhere, tested everywhere): params (ROS 2 parameters <->
Config), convert (field copy to and from rosidl message classes), sync (the clock modes for
one node among others), launcher (`vshp run --backend rclpy`: starts processes only), trust
(the run's trust rule from the ROS 2 graph), stop (SIGINT/SIGTERM as a flag).
Modules that import rclpy (load them only where ROS 2 is sourced, never next to cyclonedds):
node (one node as an rclpy lifecycle node), recorder (every topic into a rosbag2 bag),
lifecycle_manager (the launch file's: configure all, then activate, the plant last).
Entry points: vshp_ros.transport.rclpy_entry (`ros2 run vshp_ros NAME`).
"""

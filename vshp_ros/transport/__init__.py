"""Runtimes that bind nodes to a transport: inproc (lockstep), dds, rclpy."""

"""The dds transport: every node its own OS process over Eclipse Cyclone DDS, with ROS 2
Jazzy's wire conventions (docs/architecture.md §5), so `ros2 topic echo` and `ros2 node list` on a ROS 2
machine in the same domain see these nodes without a bridge.

Modules: names (topic and type names), idl (final keyless XCDR1 IdlStruct types generated from
the rosbags field definitions), qos (the profiles), participant (a ROS-looking participant:
USER_DATA, typed readers and writers on raw CDR, ros_discovery_info with its
ParticipantEntitiesInfo graph message), clocks (sync barrier and realtime timer), runner (one
node in one process), recorder (every topic into a rosbag2 bag), launcher (the distributed
run). Never import this package in a process that has loaded rclpy.
"""

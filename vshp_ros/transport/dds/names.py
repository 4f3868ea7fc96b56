"""ROS 2 name mangling on DDS (docs/architecture.md §5), as rmw_cyclonedds_cpp does it."""

from __future__ import annotations

#: DDS topic of the ROS 2 graph (node names and their endpoints), unprefixed.
DISCOVERY_TOPIC = "ros_discovery_info"
DISCOVERY_TYPE = "rmw_dds_common/msg/ParticipantEntitiesInfo"


def dds_topic(ros_topic: str) -> str:
    """`/vshp/x` -> `rt/vshp/x` (ROS topics are absolute here)."""
    if not ros_topic.startswith("/"):
        raise ValueError(f"topic '{ros_topic}' must be absolute (start with '/')")
    return "rt" + ros_topic


def ros_topic(dds_name: str) -> str | None:
    """`rt/vshp/x` -> `/vshp/x`; None for a DDS topic that is not a ROS topic."""
    return dds_name[2:] if dds_name.startswith("rt/") else None


def dds_type(ros_type: str) -> str:
    """`pkg/msg/T` -> `pkg::msg::dds_::T_`."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_type(dds_name: str) -> str:
    """`pkg::msg::dds_::T_` -> `pkg/msg/T`."""
    parts = dds_name.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_"):
        raise ValueError(f"'{dds_name}' is not a ROS 2 DDS type name")
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"

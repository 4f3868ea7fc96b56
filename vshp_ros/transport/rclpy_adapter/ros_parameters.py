"""A node's ROS 2 parameters on rclpy: declared with fixed types and descriptors, read-only,
refused with a reason or changed live (params.Declaration.mode). Imports rclpy: load it only
where ROS 2 is sourced. node.py calls `declare_parameters` once the rclpy node exists and
`watch_parameters` once its plain node is built; the rules themselves are in params.py.

The parameter services stay in the node's first callback group: `separate_loop_group` gives
every entity created afterwards (the node's subscriptions and timers) a group of its own, so
the node's loop (loop.py) answers `ros2 param get/set` in a thread of their own while a step runs.
"""

from __future__ import annotations

import weakref
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.node import Node as RosNode
from rclpy.parameter import Parameter

from ...config import Config, ConfigError
from .params import ROS_OWN, ROS_OWN_PREFIXES, Declaration, LiveParameters, declarations

INT_MAX = 2**63 - 1


def descriptor(d: Declaration) -> ParameterDescriptor:
    """What `ros2 param describe` shows: the meaning, then unit, source, range and how it may
    change; a fixed type (no dynamic_typing); read-only unless it is live or refused with a
    reason; numeric ranges given to ROS 2 too (inclusive: an open lower bound is checked by the
    settings)."""
    desc = ParameterDescriptor(name=d.name, description=d.description, additional_constraints=d.constraints,
                               read_only=d.mode == "read_only")
    if isinstance(d.value, float) and (d.lo is not None or d.hi is not None):
        desc.floating_point_range = [FloatingPointRange(
            from_value=float("-inf") if d.lo is None else float(d.lo),
            to_value=float("inf") if d.hi is None else float(d.hi), step=0.0)]
    elif isinstance(d.value, int) and not isinstance(d.value, bool) and (d.lo is not None or d.hi is not None):
        desc.integer_range = [IntegerRange(from_value=-INT_MAX if d.lo is None else int(d.lo),
                                           to_value=INT_MAX if d.hi is None else int(d.hi), step=0)]
    return desc


def _ros_own(name: str) -> bool:
    return name in ROS_OWN or name.startswith(ROS_OWN_PREFIXES)


def declare_parameters(node: RosNode, name: str, base: Config) -> list[Declaration]:
    """Declare `name`'s parameters on `node` (params.declarations, `base`'s values as defaults,
    overrides winning, an int given for a float taken as that float). A given parameter that
    is no setting of any node is declared too, so the settings name it in their error; one of
    the shared section that this node's model does not read is left undeclared (it still
    reaches the node's Config: given_parameters)."""
    decls = declarations(name, base)
    overrides: dict[str, Parameter] = node._parameter_overrides  # rclpy's, from --params-file and -p
    for d in decls:
        given = overrides.get(d.name)
        if given is not None:
            value = d.coerce(given.value)
            if value != given.value or type(value) is not type(given.value):
                overrides[d.name] = Parameter(d.name, value=value)
    try:
        for d in decls:
            node.declare_parameter(d.name, d.value, descriptor(d))
    except ParameterException as err:  # out of a declared range, or of the wrong type
        raise ConfigError(f"{name}: {err}") from None
    shared = set(base.sections.get("/**", {}))
    for pname, param in overrides.items():
        if not node.has_parameter(pname) and not _ros_own(pname) and pname.split(".")[0] not in shared:
            node.declare_parameter(pname, param.value, ParameterDescriptor(dynamic_typing=True))
    return decls


def given_parameters(node: RosNode) -> dict[str, Any]:
    """What the node was given and declared: the overrides (files and -p), the declared
    parameters' values winning; rclpy's own parameters left out."""
    out = {n: p.value for n, p in node._parameter_overrides.items() if not _ros_own(n)}
    out.update({n: p.value for n, p in node.get_parameters_by_prefix("").items() if not _ros_own(n)})
    return out


def watch_parameters(node: RosNode, name: str, decls: list[Declaration], cfg: Config, core: Any) -> LiveParameters:
    """Refuse (with the reason) or apply every later `ros2 param set` on `node`, whose plain
    node `core` runs with `cfg`."""
    live = LiveParameters(name, decls, cfg, core, log_info=node.get_logger().info)

    def on_set(parameters: list[Parameter]) -> SetParametersResult:
        reason = live.refusal({p.name: p.value for p in parameters})
        if reason is not None:
            node.get_logger().warning(f"refused: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    return live


def separate_loop_group(node: RosNode) -> None:
    """Every entity created from now on in a callback group of its own (the parameter services
    keep the one they were created in). A lifecycle node's services join the loop's group: a
    transition (configure, deactivate, ...) then never runs beside a step of the loop."""
    loop = MutuallyExclusiveCallbackGroup()
    node._default_callback_group = loop
    for attr in ("_service_change_state", "_service_get_state", "_service_get_available_states",
                 "_service_get_available_transitions", "_service_get_transition_graph"):
        srv = getattr(node, attr, None)  # rclpy.lifecycle.LifecycleNodeMixin's
        if srv is not None:
            srv.callback_group.entities.discard(weakref.ref(srv))  # rclpy has no remove_entity
            srv.callback_group = loop
            loop.add_entity(srv)


def config_dir_of(node: RosNode) -> Path | None:
    folder = node._parameter_overrides.get("runtime.config_dir")
    return Path(folder.value) if folder is not None and folder.value else None

"""The one node registry: which nodes exist, how each is built, and which a scenario runs, in
dataflow order (docs/architecture.md §4).

`NODES` is the only list of nodes. setup.py reads it (by parsing this file, without importing
the package's dependencies) for the console scripts of `ros2 run vshp_ros NAME`; the rclpy
entry points, `vshp params`, the scenario's `controller` choices and the transports read it
here. Adding a controller node means writing its control law, its settings class, its YAML
and its node module (`create(cfg, scenario) -> Node`), plus one line below.

This module imports nothing heavy at load time (settings classes and node modules are
imported when asked for), so settings/scenario.py can read the controller choices from it.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from ..errors import InputError

# name: (settings class "module:Class", parameter file in config/, role, scenario's controller key,
# node class in nodes/NAME.py)
# role: "plant" | "estimator" | "controller" (turbine controller, one per run, chosen by the
# scenario's `controller:` key) | "converter"; the table's order is the dataflow order.
# The table names its classes as strings and this module imports nothing of the package but
# errors.py at load time: settings/scenario.py and config.py can read it without a cycle.
NODES = {
    "plant_simulator": ("vshp_ros.settings.nodes:PlantSimulatorSettings", "plant.yaml", "plant", "",
                        "PlantSimulator"),
    "pll_estimator": ("vshp_ros.settings.estimator:PllEstimatorSettings", "pll_estimator.yaml", "estimator", "",
                      "PllEstimator"),
    "kalman_filter": ("vshp_ros.settings.kalman:KalmanFilterSettings", "kalman_filter.yaml", "estimator", "",
                      "KalmanFilterNode"),
    "mpc_controller": ("vshp_ros.settings.mpc:MpcSettings", "mpc_controller.yaml", "controller", "mpc",
                       "MpcControllerNode"),
    "pid_governor": ("vshp_ros.settings.controllers:PidGovernorSettings", "pid_governor.yaml", "controller", "pid",
                     "PidGovernorNode"),
    "vsg_controller": ("vshp_ros.settings.controllers:VsgControllerSettings", "vsg_controller.yaml", "converter", "",
                       "VsgController"),
}

#: the scenario's `controller:` value that runs the plant alone, with fixed setpoints
NO_CONTROLLER = "none"
#: the unit's local governor: runs beside the MPC too, owning the applied setpoint (issue 14)
LOCAL_GOVERNOR = "pid_governor"


@dataclass(frozen=True)
class NodeEntry:
    """One line of the registry."""

    name: str
    settings_ref: str
    yaml: str
    role: str
    controller: str
    node_class_name: str

    @property
    def module(self) -> str:
        return f"{__package__}.{self.name}"

    def settings_class(self) -> type:
        module, _, cls = self.settings_ref.partition(":")
        return getattr(importlib.import_module(module), cls)

    def node_class(self) -> type:
        """The node's class (nodes/NAME.py): its declared ports, without building a node."""
        return getattr(importlib.import_module(self.module), self.node_class_name)

    def create(self, cfg: Any, scenario: Any) -> Any:
        """Build the node (a nodes.base.Node) from a config.Config and a ScenarioSettings."""
        return importlib.import_module(self.module).create(cfg, scenario)


ENTRIES = {name: NodeEntry(name, *row) for name, row in NODES.items()}
ALL_NODES = tuple(NODES)
CONTROLLERS = {e.controller: e.name for e in ENTRIES.values() if e.role == "controller"}


def controller_choices() -> tuple[str, ...]:
    """The values of a scenario's `controller:` key: each controller node's key, and "none"."""
    return (*CONTROLLERS, NO_CONTROLLER)


def entry(name: str) -> NodeEntry:
    if name not in ENTRIES:
        raise InputError(f"unknown node '{name}'; known: {', '.join(ALL_NODES)}")
    return ENTRIES[name]


def node_names(scenario: Any) -> list[str]:
    """The nodes of a run, in dataflow order: plant, estimators, the scenario's turbine
    controller (with the MPC also the local governor after it), VSG; with controller "none"
    the plant alone."""
    if scenario.controller == NO_CONTROLLER:
        return [n for n, e in ENTRIES.items() if e.role == "plant"]
    if scenario.controller not in CONTROLLERS:
        raise InputError(f"unknown controller '{scenario.controller}'; known: {', '.join(controller_choices())}")
    return [n for n, e in ENTRIES.items() if e.role != "controller" or e.controller == scenario.controller
            or (scenario.controller == "mpc" and n == LOCAL_GOVERNOR)]


def create_node(name: str, cfg: Any, scenario: Any) -> Any:
    return entry(name).create(cfg, scenario)


def create_nodes(cfg: Any, scenario: Any) -> list[Any]:
    return [create_node(name, cfg, scenario) for name in node_names(scenario)]

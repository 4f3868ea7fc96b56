"""Which nodes a scenario runs, in dataflow order (DESIGN.md §4), and how each is built.

Every node module `vshp_ros.nodes.<name>` defines `create(cfg, scenario) -> Node`.
"""

from __future__ import annotations

import importlib

from ..config import Config
from ..errors import InputError
from ..settings.scenario import ScenarioSettings
from .base import Node

ALL_NODES = ("plant_simulator", "pll_estimator", "kalman_filter", "mpc_controller",
             "pid_governor", "vsg_controller")


def node_names(scenario: ScenarioSettings) -> list[str]:
    """The nodes of a run, in dataflow order: plant, estimators, turbine controller, VSG."""
    if scenario.controller == "none":
        return ["plant_simulator"]
    controller = "mpc_controller" if scenario.controller == "mpc" else "pid_governor"
    return ["plant_simulator", "pll_estimator", "kalman_filter", controller, "vsg_controller"]


def create_node(name: str, cfg: Config, scenario: ScenarioSettings) -> Node:
    if name not in ALL_NODES:
        raise InputError(f"unknown node '{name}'; known: {', '.join(ALL_NODES)}")
    return importlib.import_module(f"{__package__}.{name}").create(cfg, scenario)


def create_nodes(cfg: Config, scenario: ScenarioSettings) -> list[Node]:
    return [create_node(name, cfg, scenario) for name in node_names(scenario)]

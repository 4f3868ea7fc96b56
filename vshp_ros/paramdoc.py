"""`vshp params`: every parameter with its value, unit, source and meaning."""

from __future__ import annotations

import importlib

from .config import Config
from .settings.base import describe
from .settings.plant import SharedSettings

# node name -> (settings module, class name); a node without settings is left out.
NODE_SETTINGS = {
    "plant_simulator": ("vshp_ros.settings.nodes", "PlantSimulatorSettings"),
    "pll_estimator": ("vshp_ros.settings.estimator", "PllEstimatorSettings"),
    "kalman_filter": ("vshp_ros.settings.kalman", "KalmanFilterSettings"),
    "mpc_controller": ("vshp_ros.settings.mpc", "MpcSettings"),
    "pid_governor": ("vshp_ros.settings.controllers", "PidGovernorSettings"),
    "vsg_controller": ("vshp_ros.settings.controllers", "VsgControllerSettings"),
    "dds_transport": ("vshp_ros.settings.transport", "DdsTransportSettings"),
}


def _lookup(tree: dict, key: str):
    node = tree
    for part in key.split("."):
        node = node[part]
    return node


def parameter_table(only: str | None = None) -> str:
    cfg = Config.load()
    sections = [("/**", SharedSettings, "")]
    for node in sorted(set(cfg.sections) - {"/**"}):
        if node in NODE_SETTINGS:
            module, cls = NODE_SETTINGS[node]
            sections.append((node, getattr(importlib.import_module(module), cls), node))
    lines = []
    for section, cls, prefix in sections:
        if only and only not in (section, prefix):
            continue
        lines.append(f"[{section}]")
        for key, unit, source, doc in describe(cls):
            value = _lookup(cfg.sections[section], key)
            full = f"{prefix}.{key}" if prefix else key
            lines.append(f"  {full:44s} = {value!s:18s} {unit:8s} {source:10s} {doc}")
    if only and not lines:
        raise ValueError(f"no parameter section '{only}'; known: {', '.join(s for s, _, _ in sections)}")
    return "\n".join(lines)


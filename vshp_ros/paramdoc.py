"""`vshp params`: every parameter with its value, unit, source and meaning."""

from __future__ import annotations

import importlib

from .config import Config
from .settings.base import describe
from .settings.plant import SharedSettings

# node name -> (settings module, class name); a node without settings is left out.
NODE_SETTINGS = {
    "plant_simulator": ("vshp_ros.settings.nodes", "PlantSimulatorSettings"),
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
        module, cls = NODE_SETTINGS.get(node, (None, None))
        settings_cls = getattr(importlib.import_module(module), cls) if module else _discover(node)
        if settings_cls is not None:
            sections.append((node, settings_cls, node))
    lines = []
    for section, cls, prefix in sections:
        if only and only not in (section, prefix):
            continue
        lines.append(f"[{section}]")
        for key, unit, source, doc in describe(cls):
            value = _lookup(cfg.sections[section], key)
            full = f"{prefix}.{key}" if prefix else key
            lines.append(f"  {full:44s} = {value!s:18s} {unit:8s} {source:10s} {doc}")
    if only and len(lines) == 0:
        raise ValueError(f"no parameter section '{only}'; known: {', '.join(s for s, _, _ in sections)}")
    return "\n".join(lines)


def _discover(node: str):
    """A node module names its settings class in SETTINGS."""
    try:
        module = importlib.import_module(f"vshp_ros.nodes.{node}")
    except ImportError:
        return None
    return getattr(module, "SETTINGS", None)

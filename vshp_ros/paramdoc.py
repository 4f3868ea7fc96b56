"""`vshp params`: every parameter with its value, unit, source and meaning."""

from __future__ import annotations

import importlib

from .config import Config
from .nodes.registry import ENTRIES
from .settings.base import describe
from .settings.plant import SharedSettings

# Parameter sections that belong to no node of the registry: section -> settings "module:Class".
TRANSPORT_SECTIONS = {"dds_transport": "vshp_ros.settings.transport:DdsTransportSettings"}


def _lookup(tree: dict, key: str):
    node = tree
    for part in key.split("."):
        node = node[part]
    return node


def parameter_table(only: str | None = None) -> str:
    cfg = Config.load()
    sections = [("/**", SharedSettings, "")]
    for node in sorted(set(cfg.sections) - {"/**"}):
        if node in ENTRIES:  # the node registry names each node's settings class
            sections.append((node, ENTRIES[node].settings_class(), node))
        elif node in TRANSPORT_SECTIONS:
            module, _, cls = TRANSPORT_SECTIONS[node].partition(":")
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


"""`vshp params`: every parameter with its value, unit, source and meaning."""

from __future__ import annotations

from .config import RUN, SECTION_ALIASES, TICK_KEY, TICK_NODE, Config
from .errors import InputError
from .nodes.registry import ENTRIES
from .settings.base import describe
from .settings.plant import SharedSettings
from .settings.run import RunSettings


def _lookup(tree: dict, key: str):
    node = tree
    for part in key.split("."):
        node = node[part]
    return node


def parameter_table(only: str | None = None) -> str:
    cfg = Config.load()
    sections = [("/**", SharedSettings, "")]
    if RUN in cfg.sections:  # the run as a whole: the base tick and the transport settings
        sections.append((RUN, RunSettings, RUN))
    for node in sorted(set(cfg.sections) - {"/**", RUN}):
        if node in ENTRIES:  # the node registry names each node's settings class
            sections.append((node, ENTRIES[node].settings_class(), node))
    wanted = SECTION_ALIASES.get(only, only)  # `vshp params dds_transport`: its lines of the run section
    lines = []
    for section, cls, prefix in sections:
        if only and wanted not in (section, prefix):
            continue
        lines.append(f"[{section}]")
        for key, unit, source, doc in describe(cls):
            if only in SECTION_ALIASES and not key.startswith(only + "."):
                continue
            value = _lookup(cfg.sections[section], key)
            full = f"{prefix}.{key}" if prefix else key
            if full == f"{TICK_NODE}.period_s":
                doc = f"the base tick {TICK_KEY}, under its old name (an alias)"
            lines.append(f"  {full:44s} = {value!s:18s} {unit:8s} {source:10s} {doc}")
    if only and not lines:
        raise InputError(f"no parameter section '{only}'; known: {', '.join(s for s, _, _ in sections)}")
    return "\n".join(lines)


"""Helpers shared by the launchers that start node processes."""

from __future__ import annotations

from pathlib import Path


def log_tail(path: Path, lines: int = 15) -> str:
    """The last `lines` lines of a child's log, indented, for an error message."""
    try:
        text = path.read_text(errors="replace").rstrip().splitlines()
    except OSError:
        return "    (no log)"
    return "\n".join("    " + line for line in text[-lines:]) or "    (empty log)"

"""Where the package's shared files (config/, msg definitions, launch/) are found.

From a source checkout they are beside the package; after `pip install` or `colcon build`
they are under `<prefix>/share/vshp_ros/`.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from .errors import InputError

_REPO = Path(__file__).resolve().parents[1]


def _share_candidates() -> list[Path]:
    found = [Path(sys.prefix) / "share" / "vshp_ros"]
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            found.append(Path(prefix) / "share" / "vshp_ros")
    return found


def config_dir() -> Path:
    """The folder holding the parameter YAML files and scenarios/."""
    env = os.environ.get("VSHP_CONFIG_DIR")
    if env:
        if not Path(env).is_dir():
            raise InputError(f"VSHP_CONFIG_DIR={env}: no such folder (it should hold the parameter "
                             "YAML files and scenarios/)")
        return Path(env)
    if (_REPO / "config" / "scenarios").is_dir():
        return _REPO / "config"
    for share in _share_candidates():
        if (share / "config").is_dir():
            return share / "config"
    raise InputError("vshp_ros config/ folder not found; set VSHP_CONFIG_DIR")


def msg_dir() -> Path:
    """The folder holding the vshp_msgs .msg definitions."""
    if (_REPO / "msg_defs" / "msg").is_dir():
        return _REPO / "msg_defs" / "msg"
    for share in _share_candidates():
        if (share / "msg").is_dir():
            return share / "msg"
        sibling = share.parent / "vshp_msgs" / "msg"
        if sibling.is_dir():
            return sibling
    raise FileNotFoundError("vshp_msgs .msg definitions not found")


def scenarios_dir() -> Path:
    return config_dir() / "scenarios"

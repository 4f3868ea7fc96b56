"""What every run's bag must hold of /diagnostics, on every backend: each node's final array,
published after its last tick and stamped with it, whose counters are the node's final ones
(transport/diagnostics.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from vshp_ros.bag import read_messages
from vshp_ros.transport.diagnostics import TOPIC, node_of


def last_arrays(bag: Path) -> dict[str, tuple[int, dict[str, str]]]:
    """node -> (stamp ns, the values of its timing status) of its newest array in the bag."""
    out: dict[str, tuple[int, dict[str, str]]] = {}
    for _, arr in read_messages(bag, [TOPIC]):
        node = node_of(arr)
        stamp = arr.header.stamp.sec * 1_000_000_000 + arr.header.stamp.nanosec
        timing = next(s for s in arr.status if s.name == f"{node}: timing")
        if node not in out or stamp >= out[node][0]:
            out[node] = (stamp, {kv.key: kv.value for kv in timing.values})
    return out


def check_final_arrays(bag: Path, nodes: dict[str, Any], last_tick: dict[str, int], tick_s: float) -> None:
    """Each node of `nodes` (a run's metrics["nodes"]) has its final array in `bag`: stamped
    at its last tick (`last_tick`), counting the steps and missed deadlines of its report."""
    last = last_arrays(bag)
    assert last.keys() == nodes.keys(), (sorted(last), sorted(nodes))
    for name, (stamp, timing) in last.items():
        assert stamp == round(last_tick[name] * tick_s * 1e9), (name, stamp, last_tick[name])
        assert int(timing["steps"]) == nodes[name]["steps"], (name, timing, nodes[name]["steps"])
        assert int(timing["missed_deadlines"]) == nodes[name].get("missed_deadlines", 0), (name, timing)

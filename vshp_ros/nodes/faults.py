"""Faults injected into a lockstep run (tests and `python -m vshp_ros.defense_study`): a node
that stops at a given time, as a hung or killed process does (SIGSTOP, SIGKILL): from then on
it neither steps nor publishes. The node itself is unchanged; this wraps it."""

from __future__ import annotations

from typing import Any

from .base import Node


class StoppedNode:
    """`node`, stopped at t >= `t_stop_s` (and, with `t_resume_s`, running again from then on,
    as after SIGCONT). Everything else is the node's own (ports, period, diagnostics)."""

    def __init__(self, node: Node, t_stop_s: float, t_resume_s: float | None = None):
        self._node, self.t_stop_s, self.t_resume_s = node, t_stop_s, t_resume_s
        self.stopped_steps = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._node, name)

    def stopped(self, t: float) -> bool:
        return t >= self.t_stop_s - 1e-9 and (self.t_resume_s is None or t < self.t_resume_s - 1e-9)

    def receive(self, topic: str, msg: Any) -> bool:
        return self._node.receive(topic, msg)  # what arrives meanwhile is queued, as in a stopped process

    def tick(self, t: float) -> dict[str, Any]:
        if self.stopped(t):
            self.stopped_steps += 1
            return {}
        return self._node.tick(t)

    def diagnostics(self) -> dict[str, Any]:
        out = self._node.diagnostics()
        out["fault"] = {"stopped_at_s": self.t_stop_s, "resumed_at_s": self.t_resume_s,
                        "stopped_steps": self.stopped_steps}
        return out


def stop_node(nodes: list[Any], name: str, t_stop_s: float, t_resume_s: float | None = None) -> list[Any]:
    """`nodes` with the one named `name` stopped at t_stop_s (KeyError naming it if absent)."""
    names = [n.name for n in nodes]
    if name not in names:
        raise KeyError(f"no node '{name}' in this run ({', '.join(names)})")
    return [StoppedNode(n, t_stop_s, t_resume_s) if n.name == name else n for n in nodes]

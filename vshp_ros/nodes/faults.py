"""Faults injected into a lockstep run (tests and `python -m vshp_ros.defense_study`): a node
that stops at a given time, as a hung or killed process does (SIGSTOP, SIGKILL): from then on
it neither steps nor publishes; and a node killed and restarted, as the launcher does
(transport/restart.py): a fresh instance from then on. The node itself is unchanged; this wraps it."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .. import messages as m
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


class RestartedNode(StoppedNode):
    """`node` killed at `t_stop_s` and replaced at `t_restart_s` by `fresh()`, a new instance
    built from the same settings, as a restarted process is: what arrives while it is dead is
    lost, and the new one starts from its initial state with what arrives from then on."""

    def __init__(self, node: Node, t_stop_s: float, t_restart_s: float, fresh: Callable[[], Node]):
        super().__init__(node, t_stop_s, t_restart_s)
        self._fresh, self.restarted = fresh, False

    def _restart_at(self, t: float) -> None:
        if not self.restarted and t >= self.t_resume_s - 1e-9:
            self._node, self.restarted = self._fresh(), True

    def receive(self, topic: str, msg: Any) -> bool:
        t = m.stamp_ns(msg) * 1e-9
        self._restart_at(t)
        if self.restarted or not self.stopped(t):
            return self._node.receive(topic, msg)
        return False  # a dead process hears nothing

    def tick(self, t: float) -> dict[str, Any]:
        self._restart_at(t)
        return super().tick(t)

    def diagnostics(self) -> dict[str, Any]:
        out = super().diagnostics()
        out["fault"]["restarted"] = self.restarted
        return out


def restart_node(nodes: list[Any], name: str, t_stop_s: float, t_restart_s: float,
                 fresh: Callable[[], Node]) -> list[Any]:
    """`nodes` with the one named `name` killed at t_stop_s and restarted at t_restart_s."""
    if name not in [n.name for n in nodes]:
        raise KeyError(f"no node '{name}' in this run")
    return [RestartedNode(n, t_stop_s, t_restart_s, fresh) if n.name == name else n for n in nodes]


def stop_node(nodes: list[Any], name: str, t_stop_s: float, t_resume_s: float | None = None) -> list[Any]:
    """`nodes` with the one named `name` stopped at t_stop_s (KeyError naming it if absent)."""
    names = [n.name for n in nodes]
    if name not in names:
        raise KeyError(f"no node '{name}' in this run ({', '.join(names)})")
    return [StoppedNode(n, t_stop_s, t_resume_s) if n.name == name else n for n in nodes]

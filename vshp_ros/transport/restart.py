"""Restarting a node that died (issue 14 item 3), for the process launcher (dds/launcher.py).

In a realtime run a node of `dds_transport.restart.nodes` (the estimators and controllers)
whose process died or failed is started again `delay_s` later, with the same command, so it
reads the same run spec (same run id, namespace, parameters), and is sent the run's own start
time: it joins the running run at the tick then due (dds/clocks.py REJOIN_AFTER_S), on the same
clock. Meanwhile the local governor holds the unit (a dead MPC's setpoints go stale, docs/
architecture.md §11), and hands control back once the restarted MPC has been healthy for its
configured time. Each death and restart is a warning on stderr and in metrics.json
(`transport.restarts`); more than `max_restarts` deaths of one node fail the run.

A sync run is never restarted: it must stay lockstep and deterministic, so a death there fails
the run at once, as before (so does a death of the plant, or of a node not in the list).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .supervisor import ChildProcess, Supervisor


class Restarter:
    """`recover` for Supervisor.follow: decides, waits the delay and restarts."""

    def __init__(self, sup: Supervisor, children: list[ChildProcess], settings: Any, clock: str,
                 t0_wall: float, logs: Path, warn: Callable[[str], None]):
        self.sup, self.children, self.settings, self.clock = sup, children, settings, clock
        self.t0_wall, self.logs, self.warn = t0_wall, Path(logs), warn
        self.counts: dict[str, int] = {}
        self.events: list[dict[str, Any]] = []
        self._due: dict[str, float] = {}  # name -> monotonic time of its restart

    def allowed(self, name: str) -> bool:
        s = self.settings
        return self.clock == "realtime" and s.enabled and name in s.nodes

    def __call__(self, child: ChildProcess, reason: str) -> bool:
        name = child.name
        if not self.allowed(name):
            return False
        if name not in self._due:
            if self.counts.get(name, 0) >= self.settings.max_restarts:
                self.warn(f"{name} {reason} again: {self.counts[name]} restart(s) already, "
                          f"dds_transport.restart.max_restarts = {self.settings.max_restarts}; the run fails")
                return False
            self._due[name] = time.monotonic() + self.settings.delay_s
            event = {"node": name, "t": time.time() - self.t0_wall, "reason": reason,
                     "exit_status": child.returncode, "error": child.report().get("error"),
                     "log": str(child.log_path)}
            self.events.append(event)
            self.warn(f"{name} {reason} (exit status {child.returncode}) at t = {event['t']:.2f} s; "
                      f"restarting it in {self.settings.delay_s:g} s (log: {child.log_path})")
            return True
        if time.monotonic() < self._due[name]:
            return True
        del self._due[name]
        n = self.counts[name] = self.counts.get(name, 0) + 1
        new = self.sup.restart(name, self.logs / f"{name}.restart{n}.log")
        new.send(f"GO {self.t0_wall!r}")  # read once it is ready: the run's own start time
        self.children[[c.name for c in self.children].index(name)] = new
        self.events[-1].update(restarted_t=time.time() - self.t0_wall, pid=new.pid, restart=n)
        (self.logs / "pids.json").write_text(json.dumps(self.sup.pids()))
        return True

    def report(self) -> dict[str, Any]:
        """metrics.json `transport.restarts`."""
        return {"count": dict(self.counts), "events": list(self.events),
                "enabled": self.clock == "realtime" and self.settings.enabled}

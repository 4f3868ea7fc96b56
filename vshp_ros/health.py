"""Whether a completed run was degraded, from its metrics (issue 14 item 5): the exit-code
policy for runs that finished but not as a healthy unit would (vshp_ros/exitcodes.py).

A run is degraded, and `vshp run` exits with EXIT_DEGRADED (4) after writing every output, when
- the local governor, not the MPC, was in control at the end of the run (the MPC failed and
  did not come back), or
- an input of some node was stale past its limit (the node's staleness window, after which it
  holds that input) for at least one of its steps.
Each reason is an error line on stderr and an entry of metrics.json "degraded". Transfers to
the governor that ended with the MPC back in control are reported too, but are not degradation:
the unit was never without a governor. A protection trip is not degraded but failed (exit 1).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any


def degraded(metrics: Mapping[str, Any], nodes: Iterable[Any]) -> dict[str, Any]:
    """metrics.json's "degraded": {"degraded": bool, "reasons": [...], "stale_inputs": [...],
    "fallback": {...} or None}. `nodes` give each node's period and staleness limit."""
    per = {n.name: n for n in nodes}
    reasons: list[str] = []
    stale: list[dict[str, Any]] = []
    for name, entry in metrics.get("nodes", {}).items():
        node = per.get(name)
        period = getattr(node, "period_s", None)
        limit = getattr(node, "stale_after_s", None)
        for topic, s in entry.get("inputs", {}).items():
            n = int(s.get("stale_steps") or 0)
            if n > 0:
                item = {"node": name, "topic": topic, "stale_steps": n,
                        "stale_s": n * period if period else None, "limit_s": limit}
                stale.append(item)
                reasons.append(f"{name}: input {topic} was stale past its limit"
                               + (f" ({limit:.3g} s)" if limit else "")
                               + f" for {n} steps" + (f" ({n * period:.2f} s)" if period else ""))
    fb = metrics.get("nodes", {}).get("pid_governor", {}).get("fallback")
    if fb and fb.get("in_control_at_end") == "fallback":
        reasons.append(f"pid_governor: the local governor was in control at the end of the run "
                       f"({fb.get('time_in_fallback_s', 0.0):.2f} s in fallback, {fb.get('to_fallback', 0)} "
                       "transfer(s) from the MPC): the MPC failed and did not come back")
    return {"degraded": bool(reasons), "reasons": reasons, "stale_inputs": stale, "fallback": fb}


def transfer_notes(metrics: Mapping[str, Any]) -> list[str]:
    """One line per transfer between the MPC and the governor (for stderr)."""
    fb = metrics.get("nodes", {}).get("pid_governor", {}).get("fallback") or {}
    return [f"t = {e['t']:.3f} s: control to {e['to']} ({e['reason']})" for e in fb.get("events", [])]

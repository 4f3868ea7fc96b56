"""/diagnostics (ROS 2's diagnostic_msgs/msg/DiagnosticArray, REP 107) for every node, the same on
every transport: built from a node's report (its Node.diagnostics with the transport's counters:
dds runner.NodeRunner._diagnostics_report, rclpy `attach_rclpy` below) and the node's step times
and stale inputs, as rosbags
messages, which each transport serializes to CDR and publishes on its own (pure Python here).

Each node publishes one array about once a second, and a final one after its last tick (stamped
with it; the recorders wait for it: final_stamps_ns), with these statuses, named `NODE: PART`:
- inputs: staleness (STALE while a required input is stale, WARN if one was since the last
  array), rejections by reason (WARN when new ones came in since the last array), sync timeouts;
- timing: missed deadlines, skipped ticks (WARN when new ones), step-time p99 over the window;
- the node's own part: mpc (solver status, slack use, solve time; ERROR on failed solves, WARN
  when late or stale), vsg (saturation), plant (servo-guard activity, caught-up ticks,
  protection trip: ERROR), pid_governor (who is in control: WARN while the fallback is).
Levels are the standard OK, WARN, ERROR, STALE; values are strings (KeyValue).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from .. import messages as m
from .schedule import stamp_ns_at

TOPIC = "/diagnostics"  # global, as every ROS 2 node publishes it
TYPE = "diagnostic_msgs/msg/DiagnosticArray"
QOS = "data"  # reliable, volatile, depth 10 (diagnostic_updater: reliable, volatile)
PERIOD_S = 1.0
ENDPOINT = (TOPIC, TYPE, QOS)  # as a schedule lists a topic (the recorders add it to the run's)
OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}
#: step times over which the step-time p99 is taken (the newest ones)
STEP_WINDOW = 200


@dataclass
class Status:
    level: int
    name: str
    message: str
    values: list[tuple[str, str]] = field(default_factory=list)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if not math.isfinite(v) else f"{v:.6g}"
    return str(v)


def _p99(values: Any) -> float | None:
    """p99 of the newest STEP_WINDOW step times (Samples or a sequence; nearest rank)."""
    if values is None:
        return None
    vals = values.newest(STEP_WINDOW).tolist() if hasattr(values, "newest") else list(values)[-STEP_WINDOW:]
    if not vals:
        return None
    vals.sort()
    return float(vals[min(len(vals) - 1, math.ceil(0.99 * len(vals)) - 1)])


class Reporter:
    """One node's /diagnostics: `statuses(report)` each period; WARN levels count what is new
    since the previous call."""

    def __init__(self, node: str, hardware_id: str = ""):
        self.node = node
        self.hardware_id = hardware_id
        self._last: dict[str, float] = {}

    def _new(self, key: str, value: float) -> float:
        """How much `value` grew since the last array."""
        before = self._last.get(key, 0)
        self._last[key] = value
        return value - before

    def statuses(self, report: Mapping[str, Any], step_times: Any = None, stale: Any = ()) -> list[Status]:
        """The statuses of a node's report, its step times (ms) and its inputs stale now."""
        own = report.get("diagnostics", report)  # dds: nested; rclpy: flat
        out = [self._inputs(report, own, sorted(stale)), self._timing(report, step_times)]
        part = self._own(own)
        if part is not None:
            out.append(part)
        return out

    def _inputs(self, report: Mapping[str, Any], own: Mapping[str, Any], stale_now: list[str]) -> Status:
        inputs = own.get("inputs", {})
        values: list[tuple[str, str]] = []
        new_rejections = new_stale = 0
        for topic, s in inputs.items():
            values.append((f"{topic} received", _fmt(s.get("received", 0))))
            values.append((f"{topic} stale_steps", _fmt(s.get("stale_steps", 0))))
            new_stale += self._new(f"stale {topic}", s.get("stale_steps", 0))
            for reason, n in sorted(s.get("rejected_by_reason", {}).items()):
                values.append((f"{topic} rejected {reason}", _fmt(n)))
                new_rejections += self._new(f"rej {topic} {reason}", n)
        timeouts = _sync_timeouts(report)
        new_timeouts = self._new("sync_timeouts", timeouts)
        values.append(("sync_timeouts", _fmt(timeouts)))
        if stale_now:
            level, msg = STALE, "stale: " + ", ".join(stale_now)
        elif new_rejections or new_timeouts or new_stale:
            level, msg = WARN, (f"{int(new_rejections)} rejected, {int(new_stale)} stale steps, "
                                f"{int(new_timeouts)} sync timeouts since the last report")
        else:
            level, msg = OK, f"{len(inputs)} inputs fresh"
        return Status(level, f"{self.node}: inputs", msg, values)

    def _timing(self, report: Mapping[str, Any], step_times: Any) -> Status:
        rt = report.get("realtime", report)
        missed = int(rt.get("missed_deadlines", 0) or 0)
        skipped = int(rt.get("skipped_ticks", 0) or 0)
        new = self._new("missed", missed) + self._new("skipped", skipped)
        p99 = _p99(step_times)
        values = [("clock", _fmt(report.get("clock", ""))), ("steps", _fmt(report.get("steps", 0))),
                  ("missed_deadlines", _fmt(missed)), ("skipped_ticks", _fmt(skipped)),
                  ("step_time_p99_ms", "n/a" if p99 is None else _fmt(p99))]
        for cause, n in sorted(rt.get("miss_causes", {}).items()):
            values.append((f"missed {cause}", _fmt(n)))
        if new:
            return Status(WARN, f"{self.node}: timing", f"{int(new)} missed deadlines or skipped ticks since the "
                          "last report", values)
        return Status(OK, f"{self.node}: timing", "on time", values)

    def _own(self, d: Mapping[str, Any]) -> Status | None:
        for key, fn in _OWN.items():
            if key(d):
                return fn(self, d)
        return None

    # -- node-specific parts ------------------------------------------------------------------
    def _mpc(self, d: Mapping[str, Any]) -> Status:
        counts = d.get("counts", {})
        fails = self._new("mpc failures", d.get("failures", 0))
        late_stale = self._new("mpc late", d.get("late", 0)) + self._new("mpc stale", d.get("stale", 0))
        slack = self._new("mpc slack", d.get("slack_steps", 0))
        solve = d.get("solve_ms", {}) or {}
        values = [("solver", _fmt(d.get("solver", ""))), ("status", _fmt(d.get("last_status", ""))),
                  ("solves", _fmt(d.get("solves", 0))), ("failures", _fmt(d.get("failures", 0))),
                  ("late", _fmt(d.get("late", 0))), ("stale", _fmt(d.get("stale", 0))),
                  ("slack_steps", _fmt(d.get("slack_steps", 0))),
                  ("slack_max", _fmt(d.get("slack_max", 0.0))),
                  ("solve_time_p99_ms", _fmt(solve.get("p99"))), ("solve_time_max_ms", _fmt(solve.get("max"))),
                  ("vsg_saturated_predictions", _fmt(counts.get("vsg_saturated", 0)))]
        if fails:
            level, msg = ERROR, f"{int(fails)} failed solves since the last report (fallback hold)"
        elif late_stale:
            level, msg = WARN, f"{int(late_stale)} late or stale steps since the last report"
        else:
            relaxed = f"; soft constraints relaxed in {int(slack)} steps since the last report" if slack else ""
            level, msg = OK, f"last step: {d.get('last_status') or 'none yet'}{relaxed}"
        return Status(level, f"{self.node}: mpc", msg, values)

    def _vsg(self, d: Mapping[str, Any]) -> Status:
        new = self._new("vsg sat", d.get("saturated_steps", 0))
        values = [("saturated_steps", _fmt(d.get("saturated_steps", 0))),
                  ("held_reference_steps", _fmt(d.get("held_reference_steps", 0))),
                  ("held_frequency_steps", _fmt(d.get("held_frequency_steps", 0)))]
        if new:
            return Status(WARN, f"{self.node}: vsg", f"saturated in {int(new)} steps since the last report", values)
        return Status(OK, f"{self.node}: vsg", "within the converter's range", values)

    def _plant(self, d: Mapping[str, Any]) -> Status:
        guard = self._new("servo range", d.get("servo_range_limited", 0)) + \
            self._new("servo rate", d.get("servo_rate_limited", 0))
        caught = self._new("caught up", d.get("caught_up_ticks", 0))
        trip = d.get("protection_trip")
        values = [("servo_range_limited", _fmt(d.get("servo_range_limited", 0))),
                  ("servo_rate_limited", _fmt(d.get("servo_rate_limited", 0))),
                  ("converter_clipped", _fmt(d.get("converter_clipped", 0))),
                  ("catch_ups", _fmt(d.get("catch_ups", 0))), ("caught_up_ticks", _fmt(d.get("caught_up_ticks", 0))),
                  ("held_command_steps", _fmt(d.get("held_command_steps", 0))),
                  ("protection_trip", "none" if not trip else f"{trip.get('relay')} at {trip.get('t')} s")]
        if trip:
            return Status(ERROR, f"{self.node}: plant", f"protection trip: {trip.get('relay')}", values)
        if guard or caught:
            return Status(WARN, f"{self.node}: plant", f"servo guard active {int(guard)} times, "
                          f"{int(caught)} caught-up ticks since the last report", values)
        return Status(OK, f"{self.node}: plant", "servo guard idle, on time", values)

    def _governor(self, d: Mapping[str, Any]) -> Status:
        fb = d.get("fallback")
        values = [("rate_limited_steps", _fmt(d.get("rate_limited_steps", 0))),
                  ("range_limited_steps", _fmt(d.get("range_limited_steps", 0)))]
        if not fb:
            return Status(OK, f"{self.node}: control", "in control: pid_governor", values)
        mode = fb.get("in_control", fb.get("in_control_at_end", ""))
        values += [("in_control", _fmt(mode)), ("transfers", _fmt(fb.get("transfers", 0))),
                   ("time_in_fallback_s", _fmt(fb.get("time_in_fallback_s", 0.0))),
                   ("guard_rate_limited", _fmt(fb.get("rate_limited", 0)))]
        level = OK if mode == "mpc" else WARN
        return Status(level, f"{self.node}: control", f"in control: {mode}", values)

    # -- the message --------------------------------------------------------------------------
    def message(self, t: float, report: Mapping[str, Any], node: Any = None) -> Any:
        """The DiagnosticArray (a rosbags message) of `report`, with the step times and stale
        inputs of `node` (nodes/base.Node), stamped with the node's time `t` (s)."""
        step_times, stale = (None, ()) if node is None else (node.step_times_ms, node.stale)
        status_cls = m.msg_class("diagnostic_msgs/msg/DiagnosticStatus")
        kv = m.msg_class("diagnostic_msgs/msg/KeyValue")
        return m.msg_class(TYPE)(header=m.header(t), status=[
            status_cls(level=s.level, name=s.name, message=s.message, hardware_id=self.hardware_id,
                       values=[kv(key=k, value=v) for k, v in s.values])
            for s in self.statuses(report, step_times, stale)])


def _sync_timeouts(report: Mapping[str, Any]) -> int:
    sync = report.get("sync")
    if isinstance(sync, Mapping):
        return int(sync.get("timeouts", 0))
    st = report.get("sync_timeouts", 0)
    return int(sum(st.values())) if isinstance(st, Mapping) else int(st or 0)


_OWN: dict[Callable[[Mapping[str, Any]], bool], Callable[[Reporter, Mapping[str, Any]], Status]] = {
    lambda d: "solve_ms" in d: Reporter._mpc,
    lambda d: "saturated_steps" in d: Reporter._vsg,
    lambda d: "servo_rate_limited" in d: Reporter._plant,
    lambda d: "rate_limited_steps" in d: Reporter._governor,
}


class Periodic:
    """Whether an array is due (every PERIOD_S of monotonic time)."""

    def __init__(self, period_s: float = PERIOD_S):
        self.period_s = period_s
        self.next: float | None = None

    def due(self, now: float) -> bool:
        if self.next is None or now >= self.next:
            self.next = now + self.period_s
            return True
        return False


def attach_rclpy(ros_node: Any, msg_class: type, stepper: Any, clock_name: str,
                 timer_clock: Any = None) -> tuple[Any, Any, Callable[[], None]]:
    """rclpy: a publisher of /diagnostics on `ros_node` and a 1 Hz timer (on `timer_clock`, e.g.
    a steady clock) publishing, as CDR bytes, the array of the node behind `stepper`
    (rclpy_adapter/sync.py) stamped with its time; (publisher, timer, publish): the first two
    for the node to destroy on a lifecycle cleanup, `publish` for its final array."""
    node = stepper.node
    reporter = Reporter(node.name)
    pub = ros_node.create_publisher(msg_class, TOPIC, 10)

    def publish() -> None:
        report = {**node.diagnostics(), "clock": clock_name, **stepper.stats.report()}
        pub.publish(m.serialize(reporter.message(stepper.time.now_ns() * 1e-9, report, node)))

    return pub, ros_node.create_timer(PERIOD_S, publish, clock=timer_clock), publish


# -- every node's final array (a run's bag holds it, however short the run) ---------------------
def final_stamps_ns(schedule: Any, n: int) -> dict[str, int]:
    """node -> the stamp (ns) of its final array in a run of ticks 0..n: that of its last tick.
    Each node publishes one after its last tick, on every transport, and the recorders keep
    the run open until they hold them."""
    return {s.name: stamp_ns_at(s.last_due(n), schedule.tick_s) for s in schedule.nodes}


def node_of(array: Any) -> str | None:
    """The node a DiagnosticArray is of (its statuses are named `NODE: PART`), or None."""
    for s in array.status:
        name, sep, _ = s.name.partition(":")
        if sep:
            return name
    return None


# -- reading them back (bags: `vshp bag-info`, `vshp results`) ---------------------------------------
def summarize(arrays: Any) -> dict[str, dict[str, Any]]:
    """Per status name, over DiagnosticArray messages in time order: how many arrays held it,
    its worst and last level, the last message and how often each level showed."""
    out: dict[str, dict[str, Any]] = {}
    for arr in arrays:
        for s in arr.status:
            level = int(s.level)
            e = out.setdefault(s.name, {"arrays": 0, "worst": "OK", "last": "OK", "last_message": "",
                                        "levels": {}})
            e["arrays"] += 1
            name = LEVEL_NAMES.get(level, str(level))
            e["levels"][name] = e["levels"].get(name, 0) + 1
            if level > _LEVEL_OF.get(e["worst"], 0):
                e["worst"] = name
            e["last"], e["last_message"] = name, s.message
    return dict(sorted(out.items()))


_LEVEL_OF = {v: k for k, v in LEVEL_NAMES.items()}


def summary_lines(summary: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """One line per status: name, worst and last level, how often it was not OK, last message."""
    width = max((len(n) for n in summary), default=0)
    lines = []
    for name, e in summary.items():
        bad = ", ".join(f"{lv} {n}" for lv, n in e["levels"].items() if lv != "OK")
        lines.append(f"{name:{width}s}  worst {e['worst']:5s} last {e['last']:5s} "
                     f"({e['arrays']} arrays{'; ' + bad if bad else ''}): {e['last_message']}")
    return lines

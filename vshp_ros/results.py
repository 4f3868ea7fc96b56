"""Turn the message stream of a run into timeseries.csv and metrics.json.

The recorder only keeps messages; the table is aligned afterwards (newest message of each
topic stamped at or before each plant tick), so the same code serves an in-process run and a
bag read back from disk.
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from . import messages as m
from .nodes import base as topics
from .stats import summary

# PlantState fields written to timeseries.csv, in this order, after t.
STATE_COLUMNS = ("delta_f", "p_g", "p_g_ref", "g_ref", "g", "q", "q_hr", "h_st", "h", "omega",
                 "omega_ref", "p_m", "p_load", "p_g_cmd", "rocof", "p_units", "h_grid")
# Columns from other topics: column -> (topic, field).
ESTIMATE_COLUMNS = {
    "g_hat": (topics.KALMAN, "g"),
    "q_hat": (topics.KALMAN, "q"),
    "q_hr_hat": (topics.KALMAN, "q_hr"),
    "h_st_hat": (topics.KALMAN, "h_st"),
    "p_pb_hat": (topics.POWER_BALANCE, "p_pb"),
    "delta_f_hat": (topics.FREQUENCY, "delta_f"),
    "rocof_hat": (topics.FREQUENCY, "rocof"),
    "p_g_ref_cmd": (topics.SETPOINTS, "p_g_ref"),
    "g_ref_cmd": (topics.SETPOINTS, "g_ref"),
    "setpoint_source": (topics.SETPOINTS, "source"),
    "vsg_saturated": (topics.VSG_COMMAND, "saturated"),
    "mpc_status": (topics.MPC_DIAGNOSTICS, "status"),
    "mpc_solve_ms": (topics.MPC_DIAGNOSTICS, "solve_time_ms"),
    "mpc_slack_q": (topics.MPC_DIAGNOSTICS, "slack_q"),
    "mpc_slack_h_st": (topics.MPC_DIAGNOSTICS, "slack_h_st"),
    "mpc_slack_omega": (topics.MPC_DIAGNOSTICS, "slack_omega"),
}
KF_STATES = ("g", "q", "q_hr", "h_st")
SLACKS = ("q", "h_st", "omega")
SLACK_USED = 1e-6  # a planned slack above this counts as used (metrics.json mpc.slack_steps)


def _scalars(msg: Any) -> dict[str, Any]:
    return {k: v for k, v in vars(msg).items() if isinstance(v, int | float | str | bool)}


class Recorder:
    """Keeps (stamp, scalar fields) of every message per topic."""

    def __init__(self) -> None:
        self.topics: dict[str, list[tuple[int, dict[str, Any]]]] = defaultdict(list)
        self.events: list[dict[str, Any]] = []

    def __call__(self, topic: str, msg: Any) -> None:
        if topic == topics.CLOCK:
            return
        fields = _scalars(msg)
        self.topics[topic].append((m.stamp_ns(msg), fields))
        if topic == topics.EVENTS:
            self.events.append({"t": m.stamp_ns(msg) * 1e-9, **fields})

    def feed(self, stream: Iterable[tuple[str, Any]]) -> None:
        for topic, msg in stream:
            self(topic, msg)

    def count(self, topic: str) -> int:
        return len(self.topics.get(topic, ()))


class Timeseries:
    """Columns of the run table, one row per plant tick: `cols[name]` is a numpy array
    (or a list of strings for text columns)."""

    def __init__(self, cols: dict[str, Any]):
        self.cols = cols

    @property
    def t(self) -> np.ndarray:
        return self.cols["t"]

    def __getitem__(self, name: str) -> Any:
        return self.cols[name]

    def __contains__(self, name: str) -> bool:
        return name in self.cols

    def at(self, name: str, t: float) -> float:
        """Value of column `name` at the last row with time <= t."""
        i = int(np.searchsorted(self.t, t + 1e-9, side="right")) - 1
        return float(self.cols[name][max(i, 0)])

    @classmethod
    def from_recorder(cls, rec: Recorder) -> Timeseries:
        states = rec.topics.get(topics.STATE, [])
        if not states:
            raise ValueError("no PlantState messages were recorded")
        stamps = np.array([s for s, _ in states], dtype=np.int64)
        cols: dict[str, Any] = {"t": stamps * 1e-9}
        for name in STATE_COLUMNS:
            cols[name] = np.array([f[name] for _, f in states], dtype=float)
        for name, (topic, field) in ESTIMATE_COLUMNS.items():
            msgs = rec.topics.get(topic)
            if not msgs:
                continue
            t_msg = np.array([s for s, _ in msgs], dtype=np.int64)
            idx = np.searchsorted(t_msg, stamps, side="right") - 1
            values = [f[field] for _, f in msgs]
            if isinstance(values[0], str):
                cols[name] = [values[i] if i >= 0 else "" for i in idx]
            else:
                arr = np.array(values, dtype=float)
                cols[name] = np.where(idx >= 0, arr[np.maximum(idx, 0)], np.nan)
        return cls(cols)

    @classmethod
    def read_csv(cls, path: Path) -> Timeseries:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        cols: dict[str, Any] = {}
        for name in rows[0]:
            values = [r[name] for r in rows]
            try:
                cols[name] = np.array([float(v) if v != "" else np.nan for v in values])
            except ValueError:
                cols[name] = values
        return cls(cols)

    def write_csv(self, path: Path) -> None:
        names = list(self.cols)
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(names)
            columns = [self.cols[n] for n in names]
            for i in range(len(self.t)):
                w.writerow([_fmt(c[i]) for c in columns])


def _fmt(v: Any) -> str:
    if isinstance(v, str):
        return v
    v = float(v)
    if math.isnan(v):
        return ""
    return repr(v)


def compute_metrics(ts: Timeseries, rec: Recorder, limits: Mapping[str, float]) -> dict[str, Any]:
    """Extremes, the paper's numbers, hard-constraint violations, slack use, KF errors and
    MPC timing. `limits`: g_ref_min, g_ref_max, g_ref_rate_max_per_s, p_g_min, p_g_max."""
    t = ts.t
    out: dict[str, Any] = {"duration_s": float(t[-1] - t[0]), "ticks": len(t)}
    out["extremes"] = {
        name: {"min": float(np.min(ts[name])), "max": float(np.max(ts[name])), "final": float(ts[name][-1]),
               "t_min": float(t[np.argmin(ts[name])]), "t_max": float(t[np.argmax(ts[name])])}
        for name in STATE_COLUMNS
    }
    p_g0 = float(ts["p_g"][0])
    out["paper"] = {
        "peak_abs_delta_f_pct": float(np.max(np.abs(ts["delta_f"])) * 100),
        "t_peak_abs_delta_f_s": float(t[np.argmax(np.abs(ts["delta_f"]))]),
        "p_g_change_at_2s": ts.at("p_g", t[0] + 2.0) - p_g0,
        "h_st_max": float(np.max(ts["h_st"])),
        "h_st_min": float(np.min(ts["h_st"])),
        "omega_min": float(np.min(ts["omega"])),
        "omega_max": float(np.max(ts["omega"])),
        "q_min": float(np.min(ts["q"])),
        "g_min": float(np.min(ts["g"])),
        "g_max": float(np.max(ts["g"])),
    }
    out["violations"] = _violations(ts, rec, limits)
    diag = rec.topics.get(topics.MPC_DIAGNOSTICS, [])
    if diag:
        statuses = [f["status"] for _, f in diag]
        out["mpc"] = {
            "steps": len(diag),
            "failures": sum(1 for s in statuses if s != "solved"),
            "statuses": {s: statuses.count(s) for s in sorted(set(statuses))},
            "solve_time_ms": summary([f["solve_time_ms"] for _, f in diag]),
            "step_time_ms": summary([f["step_time_ms"] for _, f in diag]),
            "iterations_max": int(max(f["iterations"] for _, f in diag)),
            "slack_max": {k: float(max(f[f"slack_{k}"] for _, f in diag)) for k in ("q", "h_st", "omega")},
            # slack use over the run: steps whose plan used a slack, and when the largest was planned
            "slack_steps": {k: sum(1 for _, f in diag if f[f"slack_{k}"] > SLACK_USED) for k in SLACKS},
            "slack_t_max_s": {k: max(diag, key=lambda sf: sf[1][f"slack_{k}"])[0] * 1e-9 for k in SLACKS},
        }
    kf = kalman_rmse(rec)
    if kf:
        out["kalman_rmse"] = kf
    out["events"] = rec.events
    return out


def kalman_rmse(rec: Recorder) -> dict[str, float]:
    """RMS error of each Kalman estimate against the true state at the estimate's own stamp
    (the filter runs every 20 ms; holding its output over the 10 ms ticks would add its lag)."""
    estimates = rec.topics.get(topics.KALMAN, [])
    truth = {stamp: f for stamp, f in rec.topics.get(topics.STATE, [])}
    pairs = [(f, truth[s]) for s, f in estimates if s in truth]
    if not pairs:
        return {}
    return {s: float(np.sqrt(np.mean([(e[s] - x[s]) ** 2 for e, x in pairs]))) for s in KF_STATES}


def _violations(ts: Timeseries, rec: Recorder, limits: Mapping[str, float]) -> dict[str, float]:
    """Amount by which each hard constraint was exceeded (0 = never)."""
    sp = rec.topics.get(topics.SETPOINTS, [])
    g_ref = np.array([f["g_ref"] for _, f in sp]) if sp else np.array([])
    p_g_ref = np.array([f["p_g_ref"] for _, f in sp]) if sp else np.array([])
    t_sp = np.array([s for s, _ in sp]) * 1e-9 if sp else np.array([])
    v = {
        "g_ref_range": 0.0,
        "g_ref_rate_per_s": 0.0,
        "p_g_range": float(max(0.0, np.max(ts["p_g"]) - limits["p_g_max"], limits["p_g_min"] - np.min(ts["p_g"]))),
        "p_g_ref_range": 0.0,
    }
    if g_ref.size:
        v["g_ref_range"] = float(max(0.0, g_ref.max() - limits["g_ref_max"], limits["g_ref_min"] - g_ref.min()))
        v["p_g_ref_range"] = float(max(0.0, p_g_ref.max() - limits["p_g_max"], limits["p_g_min"] - p_g_ref.min()))
        # the first setpoint moves from the plant's stationary g
        prev = np.concatenate(([ts["g"][0]], g_ref[:-1]))
        dt = np.diff(np.concatenate(([t_sp[0] - limits["setpoint_period_s"]], t_sp)))
        rate = np.abs(g_ref - prev) / dt
        v["g_ref_rate_per_s"] = float(max(0.0, rate.max() - limits["g_ref_rate_max_per_s"] * (1 + 1e-9)))
        v["max_abs_dg_ref"] = float(np.abs(g_ref - prev).max())
    return v


def write_metrics(metrics: Mapping[str, Any], path: Path) -> None:
    path.write_text(json.dumps(metrics, indent=2, default=_json_default) + "\n")


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))

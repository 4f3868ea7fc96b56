"""Turn the message stream of a run into timeseries.csv and metrics.json.

`ResultStream` takes the messages as a run publishes them (or a recorded run's, sorted by
stamp) and aligns each plant tick with the newest message of every other topic stamped at or
before it; it writes the rows to timeseries.csv in chunks and computes the metrics as it goes,
so a long run keeps flat memory and the same code serves an in-process run and a bag read
back from disk. `Recorder` keeps every message (for a bag read back, and for tests).
"""

from __future__ import annotations

import csv
import heapq
import json
import math
from array import array
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import messages as m
from .nodes import base as topics
from .stats import Samples, summary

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
}
KF_STATES = ("g", "q", "q_hr", "h_st")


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
        """The table aligned at once from every recorded message (numpy searchsorted): the
        reference ResultStream's streamed rows are checked against."""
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


def _fmt(v: Any) -> str:
    if isinstance(v, str):
        return v
    v = float(v)
    if math.isnan(v):
        return ""
    return repr(v)


#: rows buffered before they are written to timeseries.csv and folded into the metrics
CHUNK_ROWS = 2000
#: timeseries columns kept whole for `_violations` (8 bytes a tick each; everything else streams)
KEPT_COLUMNS = ("t", "p_g", "g")
#: message fields kept whole for `_violations`, per topic (a setpoint is 5 Hz with the MPC)
KEPT_FIELDS = {topics.SETPOINTS: ("g_ref", "p_g_ref")}
_NUMERIC_STATE = STATE_COLUMNS


class _Extreme:
    """Running min and max of one column with the time of each (first occurrence; a NaN
    wins, as with numpy's min and argmin), and the final value."""

    def __init__(self) -> None:
        self.min = self.max = self.final = math.nan
        self.t_min = self.t_max = math.nan
        self.seen = False

    def update(self, t: np.ndarray, v: np.ndarray) -> None:
        i, j = int(np.argmin(v)), int(np.argmax(v))
        lo, hi = float(v[i]), float(v[j])
        if not self.seen or (not math.isnan(self.min) and (math.isnan(lo) or lo < self.min)):
            self.min, self.t_min = lo, float(t[i])
        if not self.seen or (not math.isnan(self.max) and (math.isnan(hi) or hi > self.max)):
            self.max, self.t_max = hi, float(t[j])
        self.final = float(v[-1])
        self.seen = True

    def as_dict(self) -> dict[str, float]:
        return {"min": self.min, "max": self.max, "final": self.final, "t_min": self.t_min, "t_max": self.t_max}


class _Kept:
    """Compact whole-run storage of a few fields of one topic: stamps and float columns."""

    def __init__(self, fields: Sequence[str]):
        self.stamps = array("q")
        self.fields = {f: array("d") for f in fields}

    def add(self, stamp: int, values: Mapping[str, Any]) -> None:
        self.stamps.append(stamp)
        for f, col in self.fields.items():
            col.append(float(values[f]))

    def messages(self) -> list[tuple[int, dict[str, float]]]:
        names = list(self.fields)
        return [(s, dict(zip(names, row, strict=True)))
                for s, *row in zip(self.stamps, *self.fields.values(), strict=True)]


class _KeptRecorder:
    """What `_violations` reads from a Recorder (`topics`), rebuilt from the kept fields."""

    def __init__(self, kept: Mapping[str, _Kept]):
        self.topics = {topic: k.messages() for topic, k in kept.items() if len(k.stamps)}


class ResultStream:
    """A run's messages in, timeseries.csv and the metrics out, in bounded memory.

    Feed it every message in time order with the plant's first at each stamp (the lockstep
    runtime's order; `feed_recorder` sorts a recorded run so). A row of timeseries.csv is the
    plant state at one tick with the newest message of every other topic stamped at or before
    it; rows are written in chunks of CHUNK_ROWS and folded into running extremes, so memory
    does not grow with the run, except KEPT_COLUMNS and KEPT_FIELDS (a few bytes a tick) and
    the summaries' bounded windows (stats.Samples).

    `columns_of`: topics whose columns timeseries.csv has (ESTIMATE_COLUMNS from other topics
    appear only if their topic is produced in the run). `csv_path` None: metrics only.
    """

    def __init__(self, limits: Mapping[str, float], produced: Iterable[str], csv_path: Path | None = None):
        self.limits = limits
        produced = set(produced)
        self.estimates = {c: tf for c, tf in ESTIMATE_COLUMNS.items() if tf[0] in produced}
        self.columns = ["t", *STATE_COLUMNS, *self.estimates]
        self._latest: dict[str, dict[str, Any]] = {}
        self._pending: tuple[int, dict[str, Any]] | None = None
        self._rows: list[list[Any]] = []
        self._file = open(csv_path, "w", newline="") if csv_path is not None else None  # noqa: SIM115
        self._csv = csv.writer(self._file) if self._file is not None else None
        if self._csv is not None:
            self._csv.writerow(self.columns)
        self.ticks = 0
        self.t0: float | None = None
        self.t_last: float | None = None
        self.p_g0 = math.nan
        self.p_g_at_2s = math.nan
        self.peak_df, self.t_peak_df = -1.0, math.nan
        self.extremes = {name: _Extreme() for name in STATE_COLUMNS}
        self.kept_cols = {c: array("d") for c in KEPT_COLUMNS}
        self.kept = {topic: _Kept(fields) for topic, fields in KEPT_FIELDS.items()}
        self.events: list[dict[str, Any]] = []
        self.mpc_steps = 0
        self.mpc_statuses: dict[str, int] = {}
        self.mpc_solve_ms, self.mpc_step_ms = Samples(), Samples()
        self.mpc_iterations_max = 0
        self.mpc_slack_max = {k: -math.inf for k in ("q", "h_st", "omega")}
        self._truth: tuple[int, dict[str, Any]] | None = None
        self.kf_sq = {s: 0.0 for s in KF_STATES}
        self.kf_n = 0
        self.closed = False

    # -- in ------------------------------------------------------------------------------------
    def __call__(self, topic: str, msg: Any) -> None:
        """A runtime's recorder callback: one message as published."""
        if topic != topics.CLOCK:
            self.message(topic, m.stamp_ns(msg), _scalars(msg))

    def message(self, topic: str, stamp: int, fields: dict[str, Any]) -> None:
        if topic == topics.STATE:
            self._row_done()
            self._pending = (stamp, fields)
            self._truth = (stamp, fields)
            return
        self._latest[topic] = fields
        if topic in self.kept:
            self.kept[topic].add(stamp, fields)
        if topic == topics.EVENTS:
            self.events.append({"t": stamp * 1e-9, **fields})
        elif topic == topics.MPC_DIAGNOSTICS:
            self._mpc(fields)
        elif topic == topics.KALMAN and self._truth is not None and self._truth[0] == stamp:
            truth = self._truth[1]
            for s in KF_STATES:
                d = fields[s] - truth[s]
                self.kf_sq[s] += d * d  # inf, not OverflowError, for a diverged run
            self.kf_n += 1

    def feed_recorder(self, rec: Recorder) -> None:
        """Every message a Recorder holds, in stamp order (the plant's first at each stamp)."""
        rank = {topics.STATE: 0}
        streams = [[(s, rank.get(topic, 1), i, topic, f) for i, (s, f) in enumerate(sorted(msgs, key=lambda x: x[0]))]
                   for topic, msgs in rec.topics.items()]
        for s, _, _, topic, f in heapq.merge(*streams):
            self.message(topic, s, f)

    def _mpc(self, f: Mapping[str, Any]) -> None:
        self.mpc_steps += 1
        self.mpc_statuses[f["status"]] = self.mpc_statuses.get(f["status"], 0) + 1
        self.mpc_solve_ms.append(f["solve_time_ms"])
        self.mpc_step_ms.append(f["step_time_ms"])
        self.mpc_iterations_max = max(self.mpc_iterations_max, int(f["iterations"]))
        for k in self.mpc_slack_max:
            self.mpc_slack_max[k] = max(self.mpc_slack_max[k], float(f[f"slack_{k}"]))

    def _row_done(self) -> None:
        if self._pending is None:
            return
        stamp, state = self._pending
        self._pending = None
        row: list[Any] = [stamp * 1e-9, *(state[c] for c in STATE_COLUMNS)]
        for topic, field in self.estimates.values():
            f = self._latest.get(topic)
            row.append(f[field] if f is not None else None)
        self._rows.append(row)
        if len(self._rows) >= CHUNK_ROWS:
            self._flush()

    def _flush(self) -> None:
        rows, self._rows = self._rows, []
        if not rows:
            return
        if self._csv is not None:
            self._csv.writerows([_fmt_cell(v) for v in r] for r in rows)
            self._file.flush()
        n_state = 1 + len(STATE_COLUMNS)
        block = np.array([r[:n_state] for r in rows], dtype=float)
        t = block[:, 0]
        if self.t0 is None:
            self.t0, self.p_g0 = float(t[0]), float(block[0, 1 + STATE_COLUMNS.index("p_g")])
        self.t_last = float(t[-1])
        self.ticks += len(rows)
        for j, name in enumerate(STATE_COLUMNS, start=1):
            self.extremes[name].update(t, block[:, j])
        for name in KEPT_COLUMNS:
            self.kept_cols[name].extend(t if name == "t" else block[:, 1 + STATE_COLUMNS.index(name)])
        df = np.abs(block[:, 1 + STATE_COLUMNS.index("delta_f")])
        i = int(np.argmax(df))
        if float(df[i]) > self.peak_df or math.isnan(df[i]):
            self.peak_df, self.t_peak_df = float(df[i]), float(t[i])
        upto = np.nonzero(t <= self.t0 + 2.0 + 1e-9)[0]  # ts.at(): the last row at or before t0 + 2 s
        if upto.size:
            self.p_g_at_2s = float(block[upto[-1], 1 + STATE_COLUMNS.index("p_g")])

    def close(self) -> None:
        """Write the last rows and close timeseries.csv (also after a failed run: it then holds
        every tick up to the failure)."""
        if self.closed:
            return
        self._row_done()
        self._flush()
        if self._file is not None:
            self._file.close()
        self.closed = True

    # -- out -----------------------------------------------------------------------------------
    def metrics(self) -> dict[str, Any]:
        """Extremes, the paper's numbers, hard-constraint violations, slack use, KF errors and
        MPC timing (the schema of metrics.json)."""
        self.close()
        if not self.ticks:
            raise ValueError("no PlantState messages were recorded")
        ex = {name: e.as_dict() for name, e in self.extremes.items()}
        out: dict[str, Any] = {"duration_s": self.t_last - self.t0, "ticks": self.ticks, "extremes": ex}
        out["paper"] = {
            "peak_abs_delta_f_pct": self.peak_df * 100,
            "t_peak_abs_delta_f_s": self.t_peak_df,
            "p_g_change_at_2s": self.p_g_at_2s - self.p_g0,
            "h_st_max": ex["h_st"]["max"], "h_st_min": ex["h_st"]["min"],
            "omega_min": ex["omega"]["min"], "omega_max": ex["omega"]["max"],
            "q_min": ex["q"]["min"], "g_min": ex["g"]["min"], "g_max": ex["g"]["max"],
        }
        kept_ts = Timeseries({c: np.frombuffer(col, dtype=float) for c, col in self.kept_cols.items()})
        out["violations"] = _violations(kept_ts, _KeptRecorder(self.kept), self.limits)
        if self.mpc_steps:
            st = self.mpc_statuses
            failed = sum(n for s, n in st.items() if s.startswith("fallback_") and s != "fallback_stale")
            out["mpc"] = {
                "steps": self.mpc_steps,
                # the solver returned no solution (the controller's own `failures` count)
                "failures": failed,
                # steps whose setpoint is not a fresh, in-time solution: failures, late, stale
                "not_solved": sum(n for s, n in st.items() if s != "solved"),
                "statuses": dict(sorted(st.items())),
                "solve_time_ms": summary(self.mpc_solve_ms),
                "step_time_ms": summary(self.mpc_step_ms),
                "iterations_max": self.mpc_iterations_max,
                "slack_max": dict(self.mpc_slack_max),
            }
        if self.kf_n:
            out["kalman_rmse"] = {s: math.sqrt(self.kf_sq[s] / self.kf_n) for s in KF_STATES}
        out["events"] = self.events
        return out


def compute_metrics(rec: Recorder, limits: Mapping[str, float], csv_path: Path | None = None) -> dict[str, Any]:
    """metrics.json of a recorded run (a bag read back), through the same ResultStream as a
    live run; also writes timeseries.csv to `csv_path` if given."""
    stream = ResultStream(limits, [t for t, msgs in rec.topics.items() if msgs], csv_path)
    stream.feed_recorder(rec)
    return stream.metrics()


def _fmt_cell(v: Any) -> str:
    return "" if v is None else _fmt(v)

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


def json_safe(o: Any) -> Any:
    """`o` with every non-finite float as None and numpy values as Python ones, so that
    json.dumps(allow_nan=False) writes valid JSON (never a bare NaN or Infinity)."""
    if isinstance(o, Mapping):
        return {str(k): json_safe(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [json_safe(v) for v in o]
    if isinstance(o, np.ndarray):
        return json_safe(o.tolist())
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def dump_json(data: Any) -> str:
    """Valid JSON text of `data` (non-finite floats as null)."""
    return json.dumps(json_safe(data), indent=2, allow_nan=False, default=_json_default) + "\n"


def write_metrics(metrics: Mapping[str, Any], path: Path) -> None:
    path.write_text(dump_json(metrics))


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))

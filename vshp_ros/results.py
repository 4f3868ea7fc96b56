"""Turn the message stream of a run into timeseries.csv and metrics.json.

`ResultStream` takes the messages as a run publishes them (or a recorded run's, sorted by
stamp) and aligns each plant tick with the newest message of every other topic stamped at or
before it; it writes the rows to timeseries.csv in chunks and computes the metrics as it goes,
so a long run keeps flat memory and the same code serves an in-process run and a bag read
back from disk. `Recorder` keeps every message (for a bag read back, and for tests).
"""

from __future__ import annotations

import contextlib
import csv
import heapq
import json
import logging
import math
import operator
import os
from collections import defaultdict
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import messages as m
from .diskspace import DiskFull, atomic_write_text, is_enospc
from .models.layout import ESTIMATE_COLUMN_ORDER, HYDRAULIC_STATES, contract_order, state_columns
from .models.timebase import REL_TOL, TIME_TOL_S
from .msg_scalars import scalars
from .nodes import base as topics
from .stats import Samples, summary

# PlantState fields written to timeseries.csv, in this order, after t (models/layout.py).
STATE_COLUMNS = state_columns()
#: the Kalman filter's states: a column `<state>_hat` each, and an RMSE in metrics.json
KF_STATES = HYDRAULIC_STATES
# Columns from other topics: column -> (topic, field), in the contract's order (new ones last).
_ESTIMATES = {
    **{f"{s}_hat": (topics.KALMAN, s) for s in KF_STATES},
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
ESTIMATE_COLUMNS = {c: _ESTIMATES[c] for c in contract_order(_ESTIMATES, ESTIMATE_COLUMN_ORDER)}
SLACKS = ("q", "h_st", "omega")
SLACK_USED = 1e-6  # a planned slack above this counts as used (metrics.json mpc.slack_steps)


_scalars = scalars  # a message's int, float, str and bool fields (msg_scalars.py)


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
        i = int(np.searchsorted(self.t, t + TIME_TOL_S, side="right")) - 1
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
    def read_csv(cls, path: Path, max_rows: int | None = None) -> Timeseries:
        """The table of a timeseries.csv; with `max_rows`, every k-th row only (k the
        smallest that keeps at most max_rows, the last row always kept), so that plotting a
        long run reads it in bounded memory."""
        stride, n = 1, None
        if max_rows:
            with open(path, "rb") as f:
                n = sum(block.count(b"\n") for block in iter(lambda: f.read(1 << 20), b"")) - 1
            stride = max(1, -(-n // max_rows))
        with open(path, newline="") as f:
            reader = csv.reader(f)
            header = next(reader)
            raw: list[list[str]] = [[] for _ in header]
            for i, row in enumerate(reader):
                if i % stride and (n is None or i != n - 1):
                    continue
                for col, value in zip(raw, row, strict=False):
                    col.append(value)
        cols: dict[str, Any] = {}
        for name, values in zip(header, raw, strict=True):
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
log = logging.getLogger("vshp_ros.results")
_NUMERIC_STATE = STATE_COLUMNS
_state_values = operator.itemgetter(*STATE_COLUMNS)  # a PlantState's fields dict -> its row values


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
        self.csv_path = csv_path
        self._good_bytes, self._t_csv, self._csv_failed = 0, None, False
        self._file = open(csv_path, "w", newline="") if csv_path is not None else None  # noqa: SIM115
        self._csv = csv.writer(self._file) if self._file is not None else None
        if self._csv is not None:
            try:
                self._csv.writerow(self.columns)
                self._file.flush()
                self._good_bytes = self._file.tell()
            except OSError as err:
                self._disk_full(err)
        self.ticks = 0
        self.t0: float | None = None
        self.t_last: float | None = None
        self.p_g0 = math.nan
        self.p_g_at_2s = math.nan
        self.peak_df, self.t_peak_df = -1.0, math.nan
        self.extremes = {name: _Extreme() for name in STATE_COLUMNS}
        self.violations = _Violations(limits)
        self.events: list[dict[str, Any]] = []
        self.mpc_steps = 0
        self.mpc_statuses: dict[str, int] = {}
        self.mpc_solve_ms, self.mpc_step_ms = Samples(), Samples()
        self.mpc_iterations_max = 0
        self.mpc_slack_max = {k: -math.inf for k in SLACKS}
        self.mpc_slack_steps = {k: 0 for k in SLACKS}
        self.mpc_slack_t_max = {k: math.nan for k in SLACKS}
        self._truth: tuple[int, dict[str, Any]] | None = None
        self.kf_sq = {s: 0.0 for s in KF_STATES}
        self.kf_n = 0
        #: messages a bag held that came later than REORDER_WINDOW_S behind the newest (per topic)
        self.late: dict[str, int] = {}
        self.closed = False

    # -- in ------------------------------------------------------------------------------------
    def __call__(self, topic: str, msg: Any) -> None:
        """A runtime's recorder callback: one message as published. Only the topics the table
        and the metrics read (RESULT_TOPICS, as from a bag) are taken apart."""
        if topic in _RESULT_TOPIC_SET:
            self.message(topic, m.stamp_ns(msg), _scalars(msg))

    def message(self, topic: str, stamp: int, fields: dict[str, Any]) -> None:
        if topic == topics.STATE:
            self._row_done()
            self._pending = (stamp, fields)
            self._truth = (stamp, fields)
            self.violations.state(fields)
            return
        self._latest[topic] = fields
        if topic == topics.SETPOINTS:
            self.violations.setpoint(stamp, fields)
        if topic == topics.EVENTS:
            self.events.append({"t": stamp * 1e-9, **fields})
        elif topic == topics.MPC_DIAGNOSTICS:
            self._mpc(stamp, fields)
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

    def _mpc(self, stamp: int, f: Mapping[str, Any]) -> None:
        self.mpc_steps += 1
        self.mpc_statuses[f["status"]] = self.mpc_statuses.get(f["status"], 0) + 1
        self.mpc_solve_ms.append(f["solve_time_ms"])
        self.mpc_step_ms.append(f["step_time_ms"])
        self.mpc_iterations_max = max(self.mpc_iterations_max, int(f["iterations"]))
        for k in SLACKS:
            slack = float(f[f"slack_{k}"])
            if slack > self.mpc_slack_max[k]:  # when the largest was planned (its first step)
                self.mpc_slack_max[k], self.mpc_slack_t_max[k] = slack, stamp * 1e-9
            self.mpc_slack_steps[k] += slack > SLACK_USED

    def _row_done(self) -> None:
        if self._pending is None:
            return
        stamp, state = self._pending
        self._pending = None
        row: list[Any] = [stamp * 1e-9, *_state_values(state)]
        latest = self._latest
        for topic, field in self.estimates.values():
            f = latest.get(topic)
            row.append(f[field] if f is not None else None)
        self._rows.append(row)
        if len(self._rows) >= CHUNK_ROWS:
            self._flush()

    def _flush(self) -> None:
        rows, self._rows = self._rows, []
        if not rows or self._csv_failed:  # after a full disk the metrics stay those of the table
            return
        if self._csv is not None:
            try:
                self._csv.writerows(map(_cells, rows))
                self._file.flush()
                self._good_bytes = self._file.tell()
                self._t_csv = rows[-1][0]
            except OSError as err:
                self._disk_full(err)
        n_state = 1 + len(STATE_COLUMNS)
        block = np.array([r[:n_state] for r in rows], dtype=float)
        t = block[:, 0]
        if self.t0 is None:
            self.t0, self.p_g0 = float(t[0]), float(block[0, 1 + STATE_COLUMNS.index("p_g")])
        self.t_last = float(t[-1])
        self.ticks += len(rows)
        for j, name in enumerate(STATE_COLUMNS, start=1):
            self.extremes[name].update(t, block[:, j])
        self.violations.rows(t, block[:, 1 + STATE_COLUMNS.index("g_ref")])
        df = np.abs(block[:, 1 + STATE_COLUMNS.index("delta_f")])
        i = int(np.argmax(df))
        if float(df[i]) > self.peak_df or math.isnan(df[i]):
            self.peak_df, self.t_peak_df = float(df[i]), float(t[i])
        upto = np.nonzero(t <= self.t0 + 2.0 + TIME_TOL_S)[0]  # ts.at(): the last row at or before t0 + 2 s
        if upto.size:
            self.p_g_at_2s = float(block[upto[-1], 1 + STATE_COLUMNS.index("p_g")])

    def _disk_full(self, err: OSError) -> None:
        """A write of timeseries.csv failed: cut the file back to its last whole row (which
        needs no space) and stop writing it; DiskFull names the file and the last row's t."""
        file, self._file, self._csv, self._csv_failed = self._file, None, None, True
        with contextlib.suppress(OSError, ValueError):
            file.close()  # its flush may write part of what is buffered, or fail
        with contextlib.suppress(OSError, ValueError, AttributeError):
            file.buffer.raw.close()  # closed even when the flush failed
        with contextlib.suppress(OSError, ValueError):
            os.truncate(self.csv_path, self._good_bytes)  # back to the last whole row
        if is_enospc(err):
            raise DiskFull(self.csv_path, self.t_csv) from None
        raise err

    @property
    def t_csv(self) -> float | None:
        """t of the last row timeseries.csv holds whole (None: no row yet)."""
        return self._t_csv

    def close(self) -> None:
        """Write the last rows and close timeseries.csv (also after a failed run: it then holds
        every tick up to the failure)."""
        if self.closed:
            return
        self.closed = True
        self._row_done()
        self._flush()
        if self._file is not None:
            file, self._file = self._file, None
            try:
                file.close()
            except OSError as err:
                self._file = file
                self._disk_full(err)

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
        out["violations"] = self.violations.result(ex)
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
                # slack use over the run: steps whose plan used a slack, and when the largest was planned
                "slack_steps": dict(self.mpc_slack_steps),
                "slack_t_max_s": dict(self.mpc_slack_t_max),
            }
        if self.kf_n:
            out["kalman_rmse"] = {s: math.sqrt(self.kf_sq[s] / self.kf_n) for s in KF_STATES}
        out["events"] = self.events
        if self.late:
            out["late_messages"] = dict(sorted(self.late.items()))
        return out


#: a bag recorded by `ros2 bag record` is in the order the messages arrived, which can trail
#: their stamps by the transport's latency, topic against topic; the merge by stamp holds
#: this much (simulated time) of messages back, so memory stays bounded whatever the run's
#: length. A message arriving later than that behind the newest is counted and left out.
REORDER_WINDOW_S = 2.0
#: the topics a result stream reads (the plant's state, every estimate column's topic, events
#: and MPC diagnostics)
RESULT_TOPICS = tuple(dict.fromkeys((topics.STATE, topics.EVENTS, topics.MPC_DIAGNOSTICS,
                                     *(t for t, _ in ESTIMATE_COLUMNS.values()))))
_RESULT_TOPIC_SET = frozenset(RESULT_TOPICS)


def merge_by_stamp(stream: Iterable[tuple[str, Any]], window_s: float = REORDER_WINDOW_S,
                   late: dict[str, int] | None = None) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """(topic, stamp ns, scalar fields) of every message of `stream` (roughly in stamp order:
    a bag's record order) in stamp order with the plant's state first at each stamp, through a
    heap that holds at most `window_s` of simulated time. Messages more than the window
    behind are counted in `late` (per topic) and dropped."""
    window = int(window_s * 1e9)
    heap: list[tuple[int, int, int, str, dict[str, Any]]] = []
    newest = emitted = -(1 << 63)
    for seq, (topic, msg) in enumerate(stream):
        if topic == topics.CLOCK:
            continue
        stamp = m.stamp_ns(msg)
        if stamp < emitted:
            if late is not None:
                late[topic] = late.get(topic, 0) + 1
            continue
        heapq.heappush(heap, (stamp, 0 if topic == topics.STATE else 1, seq, topic, _scalars(msg)))
        newest = max(newest, stamp)
        while heap[0][0] < newest - window:
            s, _, _, t, f = heapq.heappop(heap)
            emitted = s + 1  # the next message at this stamp would be out of order
            yield t, s, f
    while heap:
        s, _, _, t, f = heapq.heappop(heap)
        yield t, s, f


def stream_bag(path: Path, sink: ResultStream, namespace: str | None = None) -> dict[str, int]:
    """Every message of a run's bag into `sink`, in one streaming pass merged by stamp
    (bag.read_messages: one MCAP chunk decoded at a time); returns the late messages per
    topic (see REORDER_WINDOW_S). `namespace`: the run's (topics /NS/...)."""
    from .bag import read_messages

    late = sink.late
    for topic, stamp, fields in merge_by_stamp(read_messages(path, RESULT_TOPICS, namespace=namespace),
                                               late=late):
        sink.message(topic, stamp, fields)
    if late:
        log.warning("%s: %d messages arrived more than %.1f s (simulated) behind the newest and are "
                    "left out of the results: %s", path, sum(late.values()), REORDER_WINDOW_S, late)
    return late


def compute_metrics(rec: Recorder, limits: Mapping[str, float], csv_path: Path | None = None) -> dict[str, Any]:
    """metrics.json of a recorded run (a bag read back), through the same ResultStream as a
    live run; also writes timeseries.csv to `csv_path` if given."""
    stream = ResultStream(limits, [t for t, msgs in rec.topics.items() if msgs], csv_path)
    stream.feed_recorder(rec)
    return stream.metrics()


def _fmt_cell(v: Any) -> str:
    return "" if v is None else _fmt(v)


def _cells(row: Sequence[Any]) -> list[str]:
    """[_fmt_cell(v) for v in row], with a float (nearly every cell) formatted in line."""
    return [(repr(v) if v == v else "") if type(v) is float else _fmt_cell(v) for v in row]


class _Violations:
    """Amount by which each hard constraint was exceeded (0 = never), in bounded memory, twice:
    `commanded`, from the /vshp/setpoints messages the controllers sent (whether or not the
    plant took them), and `applied`, from what the plant applied (PlantState: g_ref, p_g_ref,
    p_g_cmd, p_g), against the plant's own limits (models/servo.py: the end stops, and any two
    applied g* less than the rate window apart differ by at most rate x window; the
    converter's range). The plant enforces the second, so it is 0 by construction. The
    commanded figures also stand at the top level, as before."""

    def __init__(self, limits: Mapping[str, float]):
        self.limits = limits
        self.g0: float | None = None  # the plant's first g: the first setpoint moves from it
        self.sp_prev: tuple[float, float] | None = None  # (t_s, g_ref) of the previous setpoint
        self.sp_g = [math.inf, -math.inf]
        self.sp_p = [math.inf, -math.inf]
        self.sp_rate_max = 0.0
        self.sp_dg_max = 0.0
        self.n_sp = 0
        self.window = limits.get("servo_rate_window_s", limits["setpoint_period_s"])
        self.tail_t = np.empty(0)
        self.tail_g = np.empty(0)
        self.applied_dg_max = 0.0  # largest change of the applied g* within one window

    def state(self, fields: Mapping[str, Any]) -> None:
        if self.g0 is None:
            self.g0 = float(fields["g"])

    def setpoint(self, stamp: int, f: Mapping[str, Any]) -> None:
        t, g, p = stamp * 1e-9, float(f["g_ref"]), float(f["p_g_ref"])
        self.n_sp += 1
        self.sp_g = [min(self.sp_g[0], g), max(self.sp_g[1], g)]
        self.sp_p = [min(self.sp_p[0], p), max(self.sp_p[1], p)]
        if self.sp_prev is not None and g == self.sp_prev[1]:
            return  # the same g* re-sent (the local governor re-sends the applied setpoint each period): no new command
        if self.sp_prev is None:
            t_prev = t - self.limits["setpoint_period_s"]
            g_prev = self.g0 if self.g0 is not None else g
        else:
            t_prev, g_prev = self.sp_prev
        dg, dt = abs(g - g_prev), t - t_prev
        rate = dg / dt if dt > 0 else (0.0 if dg == 0 else math.inf)  # two setpoints with one stamp
        self.sp_rate_max = max(self.sp_rate_max, rate)
        self.sp_dg_max = max(self.sp_dg_max, dg)
        self.sp_prev = (t, g)

    def rows(self, t: np.ndarray, g_ref: np.ndarray) -> None:
        """A chunk of applied g*: the windowed change, with the previous chunk's last window."""
        t = np.concatenate((self.tail_t, t))
        g = np.concatenate((self.tail_g, g_ref))
        for lag in range(1, len(t)):
            close = t[lag:] - t[:-lag] < self.window - TIME_TOL_S
            if not close.any():
                break
            self.applied_dg_max = max(self.applied_dg_max, float(np.abs(g[lag:] - g[:-lag])[close].max()))
        keep = t > t[-1] - self.window
        self.tail_t, self.tail_g = t[keep], g[keep]

    def result(self, extremes: Mapping[str, Mapping[str, float]]) -> dict[str, Any]:
        lim = self.limits

        def excess(lo_hi: Sequence[float], lo: float, hi: float) -> float:
            return float(max(0.0, lo_hi[1] - hi, lo - lo_hi[0])) if lo_hi[0] <= lo_hi[1] else 0.0

        def column(name: str) -> tuple[float, float]:
            return extremes[name]["min"], extremes[name]["max"]

        commanded: dict[str, float] = {
            "g_ref_range": 0.0, "g_ref_rate_per_s": 0.0,
            "p_g_range": excess(column("p_g"), lim["p_g_min"], lim["p_g_max"]), "p_g_ref_range": 0.0,
        }
        if self.n_sp:
            commanded["g_ref_range"] = excess(self.sp_g, lim["g_ref_min"], lim["g_ref_max"])
            commanded["p_g_ref_range"] = excess(self.sp_p, lim["p_g_min"], lim["p_g_max"])
            commanded["g_ref_rate_per_s"] = float(max(0.0, self.sp_rate_max
                                                      - lim["g_ref_rate_max_per_s"] * (1 + REL_TOL)))
            commanded["max_abs_dg_ref"] = self.sp_dg_max
        rate_max = lim.get("servo_rate_max_per_s", lim["g_ref_rate_max_per_s"])
        dg_max = rate_max * self.window
        applied = {
            "g_ref_range": excess(column("g_ref"), lim.get("servo_g_ref_min", lim["g_ref_min"]),
                                  lim.get("servo_g_ref_max", lim["g_ref_max"])),
            "g_ref_rate_per_s": (float(max(0.0, self.applied_dg_max - dg_max * (1 + REL_TOL)) / self.window)
                                 if math.isfinite(dg_max) else 0.0),
            "max_abs_dg_ref_per_window": self.applied_dg_max,
            "p_g_range": excess(column("p_g"), lim["p_g_min"], lim["p_g_max"]),
            "p_g_ref_range": excess(column("p_g_ref"), lim["p_g_min"], lim["p_g_max"]),
            "p_g_cmd_range": excess(column("p_g_cmd"), lim["p_g_min"], lim["p_g_max"]),
        }
        return {**commanded, "commanded": dict(commanded), "applied": applied}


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
    """metrics.json, whole or not at all (temporary file renamed over it: never 0 bytes)."""
    atomic_write_text(path, dump_json(metrics))


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))

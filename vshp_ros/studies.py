"""`vshp study governor-tradeoff`: the conventional governor's design freedom against the MPC.

Each governor design (PI gains K_p, K_i = K_p/T_R and a symmetric g* rate limit) runs the paper's
two cases in-process: the 1 % droop load decrease and the loss of half of G2. For each design:
(a) the h_st peak over the load decrease, (b) the h_st minimum and the ω minimum after the unit
loss, (c) the time for g to rise half-way to its peak after the unit loss, and P_m over the first
seconds. The MPC runs the same two cases for its point on the same axes. The fair baseline is
picked from the sweep by a rule that does not need h_st (`pick_baseline`).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import functools
import itertools
import json
from collections.abc import Callable, Collection, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .config import read_yaml, resolve
from .errors import InputError
from .nodes import base as topics
from .nodes.registry import create_nodes
from .parallel import default_jobs, run_tasks
from .paths import config_dir
from .results import Recorder, Timeseries
from .settings.base import SettingsError, build, param
from .settings.mpc import MpcSettings
from .transport.inproc import LockstepRuntime

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class SweepGrid:
    k_p: tuple[float, ...] = param("PI proportional gains K_p (= 1/R_T)", unit="pu/pu", lo=0, lo_open=True)
    reset_time_s: tuple[float, ...] = param("reset times T_R (K_i = K_p/T_R)", unit="s", lo=0, lo_open=True)
    rate_max_per_s: tuple[float, ...] = param("symmetric g* rate limits", unit="pu/s", lo=0, lo_open=True)

    def __post_init__(self) -> None:
        for name in ("k_p", "reset_time_s", "rate_max_per_s"):
            if not getattr(self, name):
                raise SettingsError(name, "needs at least one value")


@dataclass(frozen=True)
class TradeoffSettings:
    """config/studies/governor-tradeoff.yaml."""

    k_p: tuple[float, ...] = param("PI proportional gains K_p (= 1/R_T)", unit="pu/pu", lo=0, lo_open=True)
    reset_time_s: tuple[float, ...] = param("reset times T_R (K_i = K_p/T_R)", unit="s", lo=0, lo_open=True)
    rate_max_per_s: tuple[float, ...] = param("symmetric g* rate limits", unit="pu/s", lo=0, lo_open=True)
    coarse: SweepGrid
    load_scenario: str = param("PID load-decrease scenario", unit="-")
    mpc_load_scenario: str = param("MPC load-decrease scenario", unit="-")
    load_window_s: float = param("simulated time of the load decrease", unit="s", lo=0, lo_open=True)
    trip_scenario: str = param("PID unit-loss scenario", unit="-")
    mpc_trip_scenario: str = param("MPC unit-loss scenario", unit="-")
    trip_window_s: float = param("simulated time after the unit loss", unit="s", lo=0, lo_open=True)
    p_m_window_s: float = param("window of the mean P_m after the unit loss", unit="s", lo=0, lo_open=True)
    first_dip_window_s: float = param("window of the first ω dip after the unit loss", unit="s", lo=0,
                                      lo_open=True)

    def grid(self, coarse: bool) -> SweepGrid:
        return self.coarse if coarse else SweepGrid(self.k_p, self.reset_time_s, self.rate_max_per_s)


def load_settings(path: Path | None = None) -> TradeoffSettings:
    path = path or config_dir() / "studies" / "governor-tradeoff.yaml"
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise SettingsError(str(path), "expected a mapping of study settings")
    return build(TradeoffSettings, data, "", lambda _k: str(path))


@dataclass(frozen=True)
class Design:
    """One conventional governor: PI gains and a symmetric rate limit."""

    k_p: float
    reset_time_s: float
    rate_max_per_s: float

    @property
    def k_i_per_s(self) -> float:
        return self.k_p / self.reset_time_s

    def overrides(self) -> dict[str, float]:
        return {"pid_governor.k_p": self.k_p, "pid_governor.k_i_per_s": self.k_i_per_s,
                "pid_governor.rate_max_per_s": self.rate_max_per_s}

    def label(self) -> str:
        return f"K_p {self.k_p:g}, T_R {self.reset_time_s:g} s, {self.rate_max_per_s:g} pu/s"


def designs(grid: SweepGrid) -> list[Design]:
    return [Design(k, tr, r) for k, tr, r in itertools.product(grid.k_p, grid.reset_time_s, grid.rate_max_per_s)]


#: what the study's figures read: the plant's state (h_st, omega, g, P_m and the time)
STUDY_TOPICS = (topics.STATE,)


def simulate(scenario: str, overrides: Mapping[str, Any], duration_s: float,
             record: Collection[str] | None = None) -> Timeseries:
    """One in-process lockstep run, kept in memory (no files). `record`: the topics to keep
    (default: all); the table then has only their columns (the plant state always)."""
    sc, cfg = resolve(scenario, dict(overrides))
    nodes = create_nodes(cfg, sc)
    rec = Recorder()
    recorder: Callable[[str, Any], None] = rec
    if record is not None:
        wanted = frozenset(record) | {topics.STATE}

        def recorder(topic: str, msg: Any) -> None:
            if topic in wanted:
                rec(topic, msg)

    LockstepRuntime(nodes, nodes[0].tick_s, recorder).run(int(round(duration_s / nodes[0].tick_s)))
    return Timeseries.from_recorder(rec)


def load_figures(ts: Timeseries) -> dict[str, float]:
    """(a) Over the load decrease: the h_st peak, and the ω extremes."""
    return {"load_h_st_max": float(np.max(ts["h_st"])), "load_omega_max": float(np.max(ts["omega"])),
            "load_omega_min": float(np.min(ts["omega"]))}


def half_rise_time(ts: Timeseries, col: str = "g") -> float:
    """Time for `col` to rise half-way from its initial value to its peak."""
    x = ts[col]
    half = x[0] + 0.5 * (np.max(x) - x[0])
    return float(ts.t[np.argmax(x >= half)] - ts.t[0])


def trip_figures(ts: Timeseries, st: TradeoffSettings) -> dict[str, float]:
    """(b), (c) After the unit loss: h_st minimum, ω minimum and its time, the first ω dip, the
    time for g to rise half-way to its peak, g at 2 s and the mean P_m over the first seconds."""
    first = ts.t <= ts.t[0] + st.p_m_window_s
    dip = ts.t <= ts.t[0] + st.first_dip_window_s
    return {
        "trip_omega_first_dip": float(np.min(ts["omega"][dip])),
        "trip_h_st_min": float(np.min(ts["h_st"])),
        "trip_h_st_max": float(np.max(ts["h_st"])),
        "trip_omega_min": float(np.min(ts["omega"])),
        "trip_t_omega_min_s": float(ts.t[np.argmin(ts["omega"])]),
        "trip_g_half_rise_s": half_rise_time(ts),
        "trip_g_at_2s": ts.at("g", ts.t[0] + 2.0),
        "trip_p_m_mean_first": float(np.mean(ts["p_m"][first])),
        "trip_p_m_at_2s": ts.at("p_m", ts.t[0] + 2.0),
    }


def h_st_limits(overrides: Mapping[str, Any] | None = None) -> tuple[float, float]:
    """The surge tank limits (paper, Table II), as the MPC's slack settings hold them."""
    _, cfg = resolve("steady", dict(overrides or {}))
    s = cfg.node("mpc_controller", MpcSettings).slack
    return s.h_st_min, s.h_st_max


def with_margin(row: dict[str, Any], limits: tuple[float, float]) -> dict[str, Any]:
    """h_st margin: the smaller distance to a limit over both cases (negative: a limit crossed)."""
    lo, hi = limits
    row["h_st_margin_load"] = hi - row["load_h_st_max"]
    row["h_st_margin_trip"] = row["trip_h_st_min"] - lo
    row["h_st_margin"] = min(row["h_st_margin_load"], row["h_st_margin_trip"])
    row["h_st_within_limits"] = row["h_st_margin"] >= 0.0
    return row


def evaluate(design: Design, st: TradeoffSettings, limits: tuple[float, float],
             extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Both cases for one governor design."""
    over = {**dict(extra or {}), **design.overrides()}
    row: dict[str, Any] = {"controller": "pid", **asdict(design), "k_i_per_s": design.k_i_per_s}
    row.update(load_figures(simulate(st.load_scenario, over, st.load_window_s, STUDY_TOPICS)))
    row.update(trip_figures(simulate(st.trip_scenario, over, st.trip_window_s, STUDY_TOPICS), st))
    return with_margin(row, limits)


def mpc_point(st: TradeoffSettings, limits: tuple[float, float], overrides: Mapping[str, Any] | None = None,
              label: str = "mpc") -> dict[str, Any]:
    """The MPC on the same two cases (its own scenarios, optional overrides for variants)."""
    over = dict(overrides or {})
    row: dict[str, Any] = {"controller": label}
    row.update(load_figures(simulate(st.mpc_load_scenario, over, st.load_window_s, STUDY_TOPICS)))
    row.update(trip_figures(simulate(st.mpc_trip_scenario, over, st.trip_window_s, STUDY_TOPICS), st))
    return with_margin(row, limits)


def design_tasks(st: TradeoffSettings, coarse: bool = False,
                 extra: Mapping[str, Any] | None = None) -> list[Callable[[], dict[str, Any]]]:
    """One task per governor design: `evaluate` bound to the design and the settings (plain,
    picklable data), so it runs the same here, in a worker process or on a cluster."""
    limits = h_st_limits(extra)
    extra = dict(extra or {})
    return [functools.partial(evaluate, d, st, limits, extra) for d in designs(st.grid(coarse))]


def sweep(st: TradeoffSettings, coarse: bool = False, progress: Progress | None = None,
          extra: Mapping[str, Any] | None = None, jobs: int = 1, scheduler: str | None = None) -> list[dict[str, Any]]:
    """Every design of the grid (`evaluate`), in the grid's order, run as `parallel.run_tasks`
    runs them (`jobs` local processes, or the Dask cluster at `scheduler`)."""
    return run_tasks(design_tasks(st, coarse, extra), jobs, scheduler, progress)


def pick_baseline(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The fair baseline, as a hydropower engineer commissions a governor: among the designs whose
    h_st stays within its limits in both the load decrease and the unit loss (checked in design
    studies of the worst cases, not measured by the governor), the fastest one after the unit
    loss: the shortest time for g to rise half-way, then the highest ω minimum."""
    ok = [r for r in rows if r["controller"] == "pid" and r["h_st_within_limits"]]
    if not ok:
        return None
    return min(ok, key=lambda r: (round(r["trip_g_half_rise_s"], 6), -r["trip_omega_min"]))


COLUMNS = ("controller", "k_p", "reset_time_s", "k_i_per_s", "rate_max_per_s", "load_h_st_max",
           "load_omega_min", "load_omega_max", "trip_h_st_min", "trip_h_st_max", "trip_omega_min",
           "trip_t_omega_min_s", "trip_g_half_rise_s", "trip_g_at_2s",
           "trip_p_m_mean_first", "trip_p_m_at_2s", "h_st_margin_load", "h_st_margin_trip", "h_st_margin",
           "h_st_within_limits", "baseline")
VARIANT_COLUMNS = (*COLUMNS[:1], *COLUMNS[5:12], "trip_omega_first_dip", *COLUMNS[12:-1])


def write_csv(rows: list[dict[str, Any]], path: Path, columns: tuple[str, ...] = COLUMNS) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in columns})


def plot_frontier(rows: list[dict[str, Any]], mpc: dict[str, Any], baseline: dict[str, Any] | None,
                  path: Path) -> Path:
    """ω min after the unit loss against the h_st margin (both cases), one marker per design,
    coloured by rate limit; the MPC's point and the baseline marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plots import save_figure

    pid = [r for r in rows if r["controller"] == "pid"]
    rates = sorted({r["rate_max_per_s"] for r in pid})
    markers = dict(zip(sorted({r["k_p"] for r in pid}), "ov^sDP*X", strict=False))
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5))
    for i, rate in enumerate(rates):
        for r in (r for r in pid if r["rate_max_per_s"] == rate):
            for a, y in ((ax, "trip_omega_min"), (bx, "trip_g_half_rise_s")):
                a.scatter(r["h_st_margin"], r[y], color=f"C{i}", marker=markers[r["k_p"]], s=36,
                          edgecolor="k" if r["h_st_within_limits"] else "none", linewidth=0.6)
    for i, rate in enumerate(rates):
        ax.scatter([], [], color=f"C{i}", marker="s", label=f"PID, rate {rate:g} pu/s")
    for k, mk in markers.items():
        ax.scatter([], [], color="0.5", marker=mk, label=f"PID, K_p {k:g}")
    for a, y in ((ax, "trip_omega_min"), (bx, "trip_g_half_rise_s")):
        a.scatter(mpc["h_st_margin"], mpc[y], color="k", marker="*", s=220, label="MPC", zorder=5)
        if baseline is not None:
            a.scatter(baseline["h_st_margin"], baseline[y], facecolor="none", edgecolor="r", marker="o", s=240,
                      linewidth=1.8, label="baseline PID", zorder=6)
        a.axvline(0.0, color="r", lw=0.8, ls="--")
        a.set_xlabel("h_st margin to the Table II limits, worst of load decrease and unit loss [pu]")
        a.grid(True, alpha=0.3)
    ax.set_ylabel("ω min after the unit loss [pu]")
    bx.set_ylabel("time for g to rise half-way after the unit loss [s] (lower is faster)")
    ax.legend(fontsize=7, loc="best")
    save_figure(fig, path, "Conventional governor designs against the MPC "
                "(left of the dashed line: h_st limit crossed)")
    return path


def governor_tradeoff(out: Path, coarse: bool = False, progress: Progress | None = None,
                      settings: TradeoffSettings | None = None, jobs: int = 1,
                      scheduler: str | None = None) -> dict[str, Any]:
    """Sweep, MPC point, baseline; write out/governor_tradeoff.csv, .json and .png. The designs
    and the MPC point run as `parallel.run_tasks` runs them (`jobs`, `scheduler`); the files
    are the same whichever way."""
    st = settings or load_settings()
    out.mkdir(parents=True, exist_ok=True)
    # the MPC point is one more task, the first: the longest, it should not start last
    mpc, *rows = run_tasks([functools.partial(mpc_point, st, h_st_limits()), *design_tasks(st, coarse)],
                           jobs, scheduler, progress)
    base = pick_baseline(rows)
    for r in rows:
        r["baseline"] = r is base
    mpc["baseline"] = False
    write_csv([*rows, mpc], out / "governor_tradeoff.csv")
    plot_frontier(rows, mpc, base, out / "governor_tradeoff.png")
    result = {"designs": len(rows), "mpc": mpc, "baseline": base,
              "within_limits": sum(r["h_st_within_limits"] for r in rows)}
    (out / "governor_tradeoff.json").write_text(json.dumps(result, indent=2, default=float) + "\n")
    return result


def load_variants(path: Path | None = None) -> dict[str, dict[str, Any]]:
    """config/studies/mpc-variants.yaml: variant name -> parameter overrides."""
    path = path or config_dir() / "studies" / "mpc-variants.yaml"
    data = read_yaml(path)
    variants = data.get("variants") if isinstance(data, dict) else None
    if not isinstance(variants, dict) or not variants:
        raise SettingsError("variants", "expected a mapping of variant name -> overrides", str(path))
    out = {}
    for name, over in variants.items():
        over = over or {}
        if not isinstance(over, dict):
            raise SettingsError(f"variants.{name}", "expected a mapping of dotted keys -> values", str(path))
        resolve("gen-trip-mpc", over)  # every key and value checked before anything runs
        out[str(name)] = over
    return out


def mpc_variants(out: Path, progress: Progress | None = None, settings: TradeoffSettings | None = None,
                 variants: Mapping[str, Mapping[str, Any]] | None = None, jobs: int = 1,
                 scheduler: str | None = None) -> list[dict[str, Any]]:
    """Each MPC variant on the study's two cases; out/mpc_variants.csv."""
    st = settings or load_settings()
    variants = variants if variants is not None else load_variants()
    out.mkdir(parents=True, exist_ok=True)
    limits = h_st_limits()
    tasks = [functools.partial(mpc_point, st, limits, dict(over), f"mpc:{name}") for name, over in variants.items()]
    rows = [{**row, "baseline": False} for row in run_tasks(tasks, jobs, scheduler, progress)]
    write_csv(rows, out / "mpc_variants.csv", VARIANT_COLUMNS)
    return rows


# -- command line (`vshp study ...`) --------------------------------------------------------------
def add_study_parser(sub: Any) -> None:
    s = sub.add_parser("study", help="parameter studies: governor-tradeoff (the PID's design freedom vs the MPC)")
    s.add_argument("name", choices=("governor-tradeoff", "mpc-variants"),
                   help="governor-tradeoff: the PID's design freedom vs the MPC; mpc-variants: "
                        "the MPC formulations of config/studies/mpc-variants.yaml on the same cases")
    s.add_argument("--out", default="runs/study", help="output folder (CSV, JSON, PNG)")
    s.add_argument("--coarse", action="store_true", help="the coarse grid (a few designs, as the tests use)")
    s.add_argument("--jobs", type=_jobs, default=None, metavar="N",
                   help=f"run the designs in N local processes (default: the number of cores, here {default_jobs()}); "
                        "the results equal --jobs 1 exactly")
    s.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the designs on the Dask distributed cluster whose scheduler is at ADDRESS "
                        "(e.g. tcp://10.0.0.5:8786; needs the 'cluster' extra here and on the workers)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_study)


def _jobs(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"'{text}' is not a whole number of processes of at least 1")
    return n


def cmd_study(args: argparse.Namespace) -> int:
    from .progress import ProgressBar

    if args.scheduler is not None and args.jobs is not None:
        raise InputError("--jobs and --scheduler: give one (the cluster's workers set the parallelism)")
    jobs = args.jobs if args.jobs is not None else default_jobs()
    where = f"on {args.scheduler}" if args.scheduler else f"{jobs} process{'es' if jobs > 1 else ''}"
    st = load_settings()
    if args.name == "mpc-variants":
        variants = load_variants()
        bar = None if args.quiet else ProgressBar(f"mpc-variants: {len(variants)} variants x 2 cases, {where}",
                                                 count=True)
        with bar if bar is not None else contextlib.nullcontext():
            rows = mpc_variants(Path(args.out), bar, st, variants, jobs, args.scheduler)
        for r in rows:
            print(f"{r['controller']:28s} ω first dip {r['trip_omega_first_dip']:.4f}, min {r['trip_omega_min']:.4f} "
                  f"at {r['trip_t_omega_min_s']:.1f} s; g half-way {r['trip_g_half_rise_s']:.2f} s, "
                  f"g(2 s) {r['trip_g_at_2s']:.3f}, mean P_m {r['trip_p_m_mean_first']:.3f}; "
                  f"load h_st max {r['load_h_st_max']:.4f}")
        print(f"written to {args.out}/mpc_variants.csv")
        return 0
    n = len(designs(st.grid(args.coarse)))
    bar = None if args.quiet else ProgressBar(f"governor-tradeoff: {n} designs and the MPC x 2 cases, {where}",
                                              count=True)
    with bar if bar is not None else contextlib.nullcontext():
        res = governor_tradeoff(Path(args.out), args.coarse, bar, st, jobs, args.scheduler)
    m, b = res["mpc"], res["baseline"]
    print(f"{res['designs']} designs, {res['within_limits']} keep h_st within its limits in both cases")
    if b is not None:
        print(f"baseline PID: K_p {b['k_p']:g}, K_i {b['k_i_per_s']:.3g} 1/s, rate {b['rate_max_per_s']:g} pu/s: "
              f"ω min {b['trip_omega_min']:.4f}, g half-way {b['trip_g_half_rise_s']:.2f} s, "
              f"h_st margin {b['h_st_margin']:+.4f}")
    print(f"MPC: ω min {m['trip_omega_min']:.4f}, g half-way {m['trip_g_half_rise_s']:.2f} s, "
          f"h_st margin {m['h_st_margin']:+.4f}")
    print(f"written to {args.out}/ (governor_tradeoff.csv, .json, .png)")
    return 0

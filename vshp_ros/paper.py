"""`vshp run paper`: every case of the paper, its figures and a table of its numbers."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .config import resolve
from .errors import InputError
from .orchestrator import RunRequest, execute, plan
from .plots import plot_case3, plot_kalman, plot_panels
from .progress import ProgressBar
from .results import Timeseries
from .settings.mpc import MpcSettings

LOAD_STEPS = {"1 % droop": "load-step-1pct", "4 % droop": "load-step-4pct",
              "ω ∈ [0.85, 1.10]": "load-step-tight-omega"}
GEN_TRIP = {"MPC": "gen-trip-mpc", "PID governor (baseline)": "gen-trip-pid"}
CASE3 = {"ω ∈ [0.85, 1.10] (case 3)": "load-step-tight-omega", "ω ∈ [0.90, 1.05]": "load-step-tighter-omega"}
# The PID on the load decrease: the other half of the governor comparison (h_st peak).
EXTRA = ("load-step-tighter-omega", "load-step-1pct-pid")

# What the paper reports (text of Section V), for the table beside ours.
PAPER_SAYS = {
    "load-step-1pct": "P_g falls ≈ 0.4 pu within 2 s; peak Δf ≈ 0.4 %",
    "load-step-4pct": "peak Δf ≈ 3× the 1 % case",
    "load-step-tight-omega": "ω kept in [0.85, 1.10]; MPC raises P_g* when h_st and ω both bind",
    "gen-trip-mpc": "g opens faster than the PID governor; smaller ω dip",
    "gen-trip-pid": "conventional governor: same speed opening and closing",
    "load-step-tighter-omega": "(not in the paper) ω limits the guide vane alone cannot hold",
    "load-step-1pct-pid": "(not in the paper) case 1 with the baseline PID governor",
}


def run_paper(out: Path, backend: str = "inproc", clock: str = "sync", overrides: dict[str, Any] | None = None,
              overwrite: bool = False, quiet: bool = False, duration_s: float | None = None,
              realtime_factor: float = 1.0) -> dict[str, Any]:
    """Run the paper's five cases and two more (tighter ω limits; case 1 with the PID) into
    out/<scenario>/, draw out/figures/fig6-9 and write out/summary.json and out/summary.md (the
    numbers beside the paper's, and the MPC against the baseline PID). Every case is checked
    before the first runs, so bad input leaves nothing behind."""
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: is a file, not a folder")
    names = [*LOAD_STEPS.values(), *GEN_TRIP.values(), *EXTRA]
    plans = [plan(RunRequest(scenario=name, out=out / name, backend=backend, clock=clock,
                             overrides=dict(overrides or {}), overwrite=overwrite, duration_s=duration_s,
                             realtime_factor=realtime_factor))
             for name in names]
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    for name, planned in zip(names, plans, strict=True):
        if quiet:
            results[name] = execute(planned)
        else:
            with ProgressBar(f"{name} ({backend})") as progress:
                results[name] = execute(planned, progress)
    figures = out / "figures"
    figures.mkdir(exist_ok=True)
    plot_kalman(results["load-step-1pct"].timeseries, figures / "fig6_kalman.png",
                "Fig. 6: Kalman filter, 1 % droop load step: true (solid), estimated (dashed)")
    plot_panels({label: results[n].timeseries for label, n in LOAD_STEPS.items()}, figures / "fig7_load_steps.png",
                "Fig. 7: load -160 MW at 0 s, +160 MW at 60 s")
    comparison = compare(results["gen-trip-mpc"].timeseries, results["gen-trip-pid"].timeseries,
                         results["load-step-1pct"].metrics, results["load-step-1pct-pid"].metrics)
    plot_panels({label: results[n].timeseries for label, n in GEN_TRIP.items()}, figures / "fig8_gen_trip.png",
                "Fig. 8: loss of half of G2 at 0 s, VSG 1 % droop", note=comparison_note(comparison))
    plot_case3({label: (results[n].timeseries, soft_limits(n, overrides)) for label, n in CASE3.items()},
               figures / "fig9_case3.png")
    summary: dict[str, Any] = {name: summarise(r.metrics) for name, r in results.items()}
    (out / "summary.md").write_text(summary_table(summary) + "\n" + comparison_table(comparison))
    summary["comparison"] = comparison
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def soft_limits(scenario: str, overrides: dict[str, Any] | None = None) -> dict[str, float]:
    """The MPC's soft limits (Table II, with the scenario's and the given overrides) on ω and h_st."""
    _, cfg = resolve(scenario, overrides)
    s = cfg.node("mpc_controller", MpcSettings).slack
    return {"omega_min": s.omega_min, "omega_max": s.omega_max, "h_st_max": s.h_st_max, "h_st_min": s.h_st_min}


def trip_numbers(ts: Timeseries) -> dict[str, float]:
    """After the unit loss: ω min, time for g to rise half-way to its peak, g at 2 s, P_m mean
    over the first seconds and at 2 s, integrated |ω − ω*|."""
    from .studies import half_rise_time, load_settings

    first = ts.t <= ts.t[0] + load_settings().p_m_window_s
    return {"omega_min": float(np.min(ts["omega"])), "g_half_rise_s": half_rise_time(ts),
            "g_at_2s": ts.at("g", 2.0), "p_m_mean_first": float(np.mean(ts["p_m"][first])),
            "p_m_at_2s": ts.at("p_m", 2.0),
            "speed_error_integral": float(np.trapezoid(np.abs(ts["omega"] - ts["omega_ref"]), ts.t))}


def compare(mpc: Timeseries, pid: Timeseries, mpc_load: dict[str, Any], pid_load: dict[str, Any]) -> dict[str, Any]:
    """MPC against the baseline PID: after the unit loss, and the h_st peak of the load decrease.
    `margin` is MPC minus PID (for the half-way time, PID minus MPC: positive = MPC faster)."""
    a, b = trip_numbers(mpc), trip_numbers(pid)
    out: dict[str, Any] = {"mpc": a, "pid": b, "margin": {}}
    for k in a:
        out["margin"][k] = (b[k] - a[k]) if k in ("g_half_rise_s", "speed_error_integral") else (a[k] - b[k])
    out["mpc"]["load_h_st_max"] = mpc_load["paper"]["h_st_max"]
    out["pid"]["load_h_st_max"] = pid_load["paper"]["h_st_max"]
    out["mpc_better"] = {k: v > 0 for k, v in out["margin"].items()}
    return out


def comparison_note(c: dict[str, Any]) -> str:
    a, b, m = c["mpc"], c["pid"], c["margin"]
    window = load_settings_window()
    return (f"unit loss, MPC vs baseline PID:  ω min {a['omega_min']:.4f} vs {b['omega_min']:.4f} "
            f"({m['omega_min']:+.4f});  g half-way {a['g_half_rise_s']:.2f} vs {b['g_half_rise_s']:.2f} s;  "
            f"mean P_m 0-{window:g} s {a['p_m_mean_first']:.3f} vs {b['p_m_mean_first']:.3f}\n"
            f"load decrease, h_st max: MPC {a['load_h_st_max']:.4f}, PID {b['load_h_st_max']:.4f}")


def load_settings_window() -> float:
    from .studies import load_settings

    return load_settings().p_m_window_s


def comparison_table(c: dict[str, Any]) -> str:
    names = {"omega_min": "ω min", "g_half_rise_s": "g half-way [s]", "g_at_2s": "g at 2 s",
             "p_m_mean_first": f"mean P_m, 0-{load_settings_window():g} s", "p_m_at_2s": "P_m at 2 s",
             "speed_error_integral": "∫ abs(ω − ω*) dt [pu·s]"}
    rows = ["| after the unit loss | MPC | baseline PID | margin (+ = MPC better) |", "|---|---|---|---|"]
    for k, label in names.items():
        rows.append(f"| {label} | {c['mpc'][k]:.4f} | {c['pid'][k]:.4f} | {c['margin'][k]:+.4f} |")
    rows.append(f"| h_st max, load decrease | {c['mpc']['load_h_st_max']:.4f} | {c['pid']['load_h_st_max']:.4f} | |")
    return "\n".join(rows) + "\n"


def summarise(metrics: dict[str, Any]) -> dict[str, Any]:
    p, v = metrics["paper"], metrics["violations"]
    mpc = metrics.get("mpc", {})
    return {
        "peak_abs_delta_f_pct": p["peak_abs_delta_f_pct"],
        "p_g_change_at_2s": p["p_g_change_at_2s"],
        "h_st_max": p["h_st_max"], "h_st_min": p["h_st_min"],
        "omega_min": p["omega_min"], "omega_max": p["omega_max"],
        "g_min": p["g_min"], "g_max": p["g_max"], "q_min": p["q_min"],
        "violations": v,
        "mpc_solve_ms_p99": mpc.get("solve_time_ms", {}).get("p99"),
        "mpc_failures": mpc.get("failures"),
        "kalman_rmse": metrics.get("kalman_rmse"),
    }


def summary_table(summary: dict[str, dict[str, Any]]) -> str:
    rows = ["| scenario | peak abs(Δf) % | ΔP_g(2 s) pu | h_st max | ω min | ω max | g min | g max | "
            "hard violations | paper says |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for name, s in summary.items():
        worst = max(float(x) for k, x in s["violations"].items() if k != "max_abs_dg_ref" and not isinstance(x, dict))
        rows.append(f"| {name} | {s['peak_abs_delta_f_pct']:.3f} | {s['p_g_change_at_2s']:+.3f} | "
                    f"{s['h_st_max']:.4f} | {s['omega_min']:.4f} | {s['omega_max']:.4f} | {s['g_min']:.3f} | "
                    f"{s['g_max']:.3f} | {worst:.1e} | {PAPER_SAYS.get(name, '')} |")
    return "\n".join(rows) + "\n"

"""`vshp run paper`: every case of the paper, its figures and a table of its numbers."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .errors import InputError
from .orchestrator import RunRequest, execute, plan
from .plots import plot_kalman, plot_panels
from .progress import ProgressBar

LOAD_STEPS = {"1 % droop": "load-step-1pct", "4 % droop": "load-step-4pct",
              "ω ∈ [0.85, 1.10]": "load-step-tight-omega"}
GEN_TRIP = {"MPC": "gen-trip-mpc", "PID governor": "gen-trip-pid"}

# What the paper reports (text of Section V), for the table beside ours.
PAPER_SAYS = {
    "load-step-1pct": "P_g falls ≈ 0.4 pu within 2 s; peak Δf ≈ 0.4 %",
    "load-step-4pct": "peak Δf ≈ 3× the 1 % case",
    "load-step-tight-omega": "ω kept in [0.85, 1.10]; MPC raises P_g* when h_st and ω both bind",
    "gen-trip-mpc": "g opens faster than the PID governor; smaller ω dip",
    "gen-trip-pid": "conventional governor: same speed opening and closing",
}


def run_paper(out: Path, backend: str = "inproc", clock: str = "sync", overrides: dict[str, Any] | None = None,
              overwrite: bool = False, quiet: bool = False, duration_s: float | None = None,
              realtime_factor: float = 1.0) -> dict[str, Any]:
    """Run the paper's five cases into out/<scenario>/, draw out/figures/fig6-8 and write
    out/summary.json and out/summary.md (the numbers beside the paper's). Every case is
    checked before the first runs, so bad input leaves nothing behind."""
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: is a file, not a folder")
    names = [*LOAD_STEPS.values(), *GEN_TRIP.values()]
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
    plot_panels({label: results[n].timeseries for label, n in GEN_TRIP.items()}, figures / "fig8_gen_trip.png",
                "Fig. 8: loss of half of G2 at 0 s, VSG 1 % droop")
    summary = {name: summarise(r.metrics) for name, r in results.items()}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "summary.md").write_text(summary_table(summary))
    return summary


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

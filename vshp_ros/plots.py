"""The paper's figure panels drawn from run tables (matplotlib, PNG)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from .models.layout import KALMAN_ESTIMATE
from .results import KF_STATES, Timeseries

# (column(s), y label): the panels of the paper's Figures 7 and 8.
PANELS = (
    (("p_g", "p_g_ref"), "P_g, P_g* [pu]"),
    (("delta_f",), "Δf [pu]"),
    (("omega", "omega_ref"), "ω, ω* [pu]"),
    (("g_ref", "g"), "g*, g [pu]"),
    (("p_m",), "P_m [pu]"),
    (("h_st",), "h_st [pu]"),
)
STYLES = ("-", "--")
#: a plot reads at most this many rows of timeseries.csv (every k-th): the figures are 1100
#: pixels wide, and a long run then plots in bounded memory
PLOT_MAX_ROWS = 20_000


def save_figure(fig, path, title: str) -> None:
    """Title, lay out, write the PNG (110 dpi, every figure of the project) and free the figure."""
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

def fallback_spans(ts: Timeseries) -> list[tuple[float, float]]:
    """(start, end) of each stretch in which the local governor, not the MPC, was in control
    (setpoint_source "fallback" in timeseries.csv; issue 14)."""
    if "setpoint_source" not in ts:
        return []
    spans: list[tuple[float, float]] = []
    start = None
    for t, src in zip(ts.t, ts["setpoint_source"], strict=True):
        if src == "fallback" and start is None:
            start = float(t)
        elif src != "fallback" and start is not None:
            spans.append((start, float(t)))
            start = None
    if start is not None:
        spans.append((start, float(ts.t[-1])))
    return spans


def mark_fallback(axes, ts: Timeseries, colour: str) -> None:
    """Shade, on every panel, the time the governor was in control; a line at each transfer."""
    for a, b in fallback_spans(ts):
        for ax in axes:
            ax.axvspan(a, b, color=colour, alpha=0.08, lw=0)
            ax.axvline(a, color=colour, ls=":", lw=0.8)
            ax.axvline(b, color=colour, ls=":", lw=0.8)


def plot_panels(runs: Mapping[str, Timeseries], path: Path, title: str = "", note: str = "") -> Path:
    """Six stacked panels (P_g with P_g*, Δf, ω with ω*, g* with g, P_m, h_st), one colour
    per run; a second column in a panel (the reference) is dashed. `note` (measured figures)
    is printed under the panels."""
    fig, axes = plt.subplots(3, 2, figsize=(11, 9.2 if note else 8.5), sharex=True)
    for ax, (cols, label) in zip(axes.T.flat, PANELS, strict=True):
        for i, (name, ts) in enumerate(runs.items()):
            colour = f"C{i}"
            width = 1.2 + 1.2 * (len(runs) - 1 - i) / max(len(runs) - 1, 1)  # earlier runs wider: overlaps show
            for style, col in zip(STYLES, cols, strict=False):
                lab = name if style == "-" else None
                ax.plot(ts.t, ts[col], style, color=colour, lw=width if style == "-" else 0.9, label=lab)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for i, ts in enumerate(runs.values()):
        mark_fallback(axes.flat, ts, f"C{i}")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    if len(runs) > 1 or title:
        axes[0, 0].legend(fontsize=8, loc="best")
    if title:
        fig.suptitle(title)
    if note:
        fig.text(0.01, 0.005, note, fontsize=8.5, family="monospace", va="bottom")
        fig.tight_layout(rect=(0, 0.06, 1, 1))
    else:
        fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_case3(runs: Mapping[str, tuple[Timeseries, Mapping[str, float]]], path: Path,
               t_max_s: float = 120.0) -> Path:
    """Case 3 and its tighter variant: P_g* − P_g0, ω with its soft limits, h_st with its limit,
    and the slacks the MPC planned (from /vshp/mpc/diagnostics). `runs`: label -> (timeseries,
    soft limits {omega_min, omega_max, h_st_max})."""
    fig, axes = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
    for i, (label, (ts, limits)) in enumerate(runs.items()):
        colour = f"C{i}"
        m = ts.t <= t_max_s
        t = ts.t[m]
        axes[0].plot(t, ts["p_g_ref_cmd"][m] - ts["p_g_ref"][0], color=colour, label=label)
        axes[1].plot(t, ts["omega"][m], color=colour, label=label)
        for key in ("omega_min", "omega_max"):
            if key in limits:
                axes[1].axhline(limits[key], color=colour, ls=":", lw=0.9)
        axes[2].plot(t, ts["h_st"][m], color=colour, label=label)
        if "h_st_max" in limits:
            axes[2].axhline(limits["h_st_max"], color="r", ls=":", lw=0.9)
        for style, col in (("-", "mpc_slack_omega"), ("--", "mpc_slack_h_st")):
            if col in ts:
                axes[3].plot(t, ts[col][m], style, color=colour, label=f"{label}: {col[10:]} slack")
    axes[0].set_ylabel("P_g* − P_g0 [pu]")
    axes[1].set_ylabel("ω [pu] (dotted: soft limits)")
    axes[2].set_ylabel("h_st [pu]")
    axes[3].set_ylabel("planned slack [pu]")
    axes[3].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    save_figure(fig, path, "Case 3: does the MPC move P_g* when h_st and ω both bind? "
                "(load −160 MW at 0 s, +160 MW at 60 s)")
    return path


def plot_kalman(ts: Timeseries, path: Path, title: str = "") -> Path | None:
    """Kalman filter estimates (dashed) against the true states (solid): the paper's Fig. 6."""
    if "g_hat" not in ts:
        return None
    n_cols = 2
    n_rows = -(-len(KF_STATES) // n_cols)  # one panel per state, as many rows as they need
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(10, 3 * n_rows), sharex=True, squeeze=False)
    for ax in axes.flat[len(KF_STATES):]:
        ax.set_visible(False)
    for i, (ax, s) in enumerate(zip(axes.flat, KF_STATES, strict=False)):
        ax.plot(ts.t, ts[s], "-", color=f"C{i}", lw=1.3, label=f"{s} (true)")
        ax.plot(ts.t, ts[f"{s}_hat"], "--", color="k", lw=0.9, label=f"{s} (KF)")
        ax.set_ylabel(f"{s} [{KALMAN_ESTIMATE[s].unit}]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    for ax in axes.flat:
        ax.set_xlabel("t [s]")
        ax.xaxis.set_tick_params(labelbottom=True)
    save_figure(fig, path, title or "Kalman filter: true (solid) and estimated (dashed)")
    return path


def plot_run(csv_path: Path, plots_dir: Path, title: str = "", label: str | None = None) -> list[Path]:
    """panels.png and, where the run has a Kalman filter, kalman.png, from a run's
    timeseries.csv read with at most PLOT_MAX_ROWS rows (bounded memory for any length)."""
    ts = Timeseries.read_csv(csv_path, max_rows=PLOT_MAX_ROWS)
    plots_dir.mkdir(parents=True, exist_ok=True)
    out = [plot_panels({label or title or csv_path.parent.name: ts}, plots_dir / "panels.png", title)]
    kalman = plot_kalman(ts, plots_dir / "kalman.png")
    return out + ([kalman] if kalman else [])

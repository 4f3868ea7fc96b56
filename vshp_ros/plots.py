"""The paper's figure panels drawn from run tables (matplotlib, PNG)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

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


def plot_panels(runs: Mapping[str, Timeseries], path: Path, title: str = "") -> Path:
    """Six stacked panels (P_g with P_g*, Δf, ω with ω*, g* with g, P_m, h_st), one colour
    per run; a second column in a panel (the reference) is dashed."""
    fig, axes = plt.subplots(3, 2, figsize=(11, 8.5), sharex=True)
    for ax, (cols, label) in zip(axes.T.flat, PANELS, strict=True):
        for i, (name, ts) in enumerate(runs.items()):
            colour = f"C{i}"
            width = 1.2 + 1.2 * (len(runs) - 1 - i) / max(len(runs) - 1, 1)  # earlier runs wider: overlaps show
            for style, col in zip(STYLES, cols, strict=False):
                lab = name if style == "-" else None
                ax.plot(ts.t, ts[col], style, color=colour, lw=width if style == "-" else 0.9, label=lab)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    if len(runs) > 1 or title:
        axes[0, 0].legend(fontsize=8, loc="best")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_kalman(ts: Timeseries, path: Path, title: str = "") -> Path | None:
    """Kalman filter estimates (dashed) against the true states (solid): the paper's Fig. 6."""
    if "g_hat" not in ts:
        return None
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for i, (ax, s) in enumerate(zip(axes.flat, KF_STATES, strict=True)):
        ax.plot(ts.t, ts[s], "-", color=f"C{i}", lw=1.3, label=f"{s} (true)")
        ax.plot(ts.t, ts[f"{s}_hat"], "--", color="k", lw=0.9, label=f"{s} (KF)")
        ax.set_ylabel(f"{s} [pu]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(title or "Kalman filter: true (solid) and estimated (dashed)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

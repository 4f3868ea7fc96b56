"""Does a realtime run track the lockstep run of the same scenario? (issue 7's definition)

A realtime run (every node on the wall clock, on its own timer, with the newest inputs) tracks
lockstep when, over the run:
1. its P_g stays within `MAX_ABS_DP_G` (0.03 pu) of the lockstep P_g at every common tick;
2. the tick-to-tick standard deviation of the applied converter command p_g_cmd is at most
   `MAX_STD_RATIO` (2) times lockstep's (no jitter amplified into the power);
3. the paper's figures, ΔP_g(2 s) and the peak |Δf|, are within `MAX_REL_ERROR` (5 %) of
   lockstep's.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

MAX_ABS_DP_G = 0.03
MAX_STD_RATIO = 2.0
MAX_REL_ERROR = 0.05


@dataclass(frozen=True)
class Tracking:
    max_abs_dp_g: float  # largest |P_g realtime - P_g lockstep| at a common tick, pu
    t_max_abs_dp_g: float  # where, s
    std_dcmd: float  # tick-to-tick std of p_g_cmd, realtime
    std_dcmd_lockstep: float
    std_ratio: float
    dp_g_2s: float  # P_g(2 s) - P_g(0), realtime
    dp_g_2s_lockstep: float
    dp_g_2s_rel_error: float
    peak_df_pct: float  # peak |delta_f|, %, realtime
    peak_df_pct_lockstep: float
    peak_df_rel_error: float
    common_ticks: int

    def failures(self) -> list[str]:
        """Which bounds are broken (empty: the run tracks lockstep)."""
        out = []
        if not self.max_abs_dp_g <= MAX_ABS_DP_G:
            out.append(f"P_g {self.max_abs_dp_g:.4f} pu from lockstep at t = {self.t_max_abs_dp_g:.2f} s "
                       f"(bound {MAX_ABS_DP_G})")
        if not self.std_ratio <= MAX_STD_RATIO:
            out.append(f"tick-to-tick std of p_g_cmd {self.std_ratio:.2f}x lockstep's (bound {MAX_STD_RATIO}x)")
        if not self.dp_g_2s_rel_error <= MAX_REL_ERROR:
            out.append(f"dP_g(2 s) {self.dp_g_2s:.4f} against {self.dp_g_2s_lockstep:.4f} "
                       f"({100 * self.dp_g_2s_rel_error:.1f} %, bound {100 * MAX_REL_ERROR:.0f} %)")
        if not self.peak_df_rel_error <= MAX_REL_ERROR:
            out.append(f"peak |df| {self.peak_df_pct:.4f} % against {self.peak_df_pct_lockstep:.4f} % "
                       f"({100 * self.peak_df_rel_error:.1f} %, bound {100 * MAX_REL_ERROR:.0f} %)")
        return out

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _at(t: np.ndarray, x: np.ndarray, when: float) -> float:
    i = int(np.searchsorted(t, when + 1e-9, side="right")) - 1
    return float(x[max(i, 0)])


def compare(lockstep: Any, realtime: Any, tick_s: float = 0.01) -> Tracking:
    """The figures above from two Timeseries (results.Timeseries) of the same scenario."""
    t_l, t_r = np.asarray(lockstep.t, float), np.asarray(realtime.t, float)
    k_l, k_r = np.round(t_l / tick_s).astype(np.int64), np.round(t_r / tick_s).astype(np.int64)
    common, i_l, i_r = np.intersect1d(k_l, k_r, return_indices=True)
    pg_l, pg_r = np.asarray(lockstep["p_g"], float), np.asarray(realtime["p_g"], float)
    d = np.abs(pg_r[i_r] - pg_l[i_l])
    worst = int(np.argmax(d)) if d.size else 0
    std_l = float(np.std(np.diff(np.asarray(lockstep["p_g_cmd"], float))))
    std_r = float(np.std(np.diff(np.asarray(realtime["p_g_cmd"], float))))
    dp_l = _at(t_l, pg_l, t_l[0] + 2.0) - float(pg_l[0])
    dp_r = _at(t_r, pg_r, t_r[0] + 2.0) - float(pg_r[0])
    pk_l = float(np.max(np.abs(np.asarray(lockstep["delta_f"], float)))) * 100
    pk_r = float(np.max(np.abs(np.asarray(realtime["delta_f"], float)))) * 100
    return Tracking(
        max_abs_dp_g=float(d[worst]) if d.size else float("inf"),
        t_max_abs_dp_g=float(common[worst] * tick_s) if d.size else float("nan"),
        std_dcmd=std_r, std_dcmd_lockstep=std_l, std_ratio=std_r / std_l if std_l > 0 else float("inf"),
        dp_g_2s=dp_r, dp_g_2s_lockstep=dp_l, dp_g_2s_rel_error=abs(dp_r - dp_l) / abs(dp_l) if dp_l else float("inf"),
        peak_df_pct=pk_r, peak_df_pct_lockstep=pk_l,
        peak_df_rel_error=abs(pk_r - pk_l) / pk_l if pk_l else float("inf"),
        common_ticks=int(common.size),
    )

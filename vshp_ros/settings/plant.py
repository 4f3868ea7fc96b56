"""Physical parameters shared by every node (the `/**` section of config/plant.yaml)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from .base import SettingsError, param

#: grid inertia on the VSHP base that nodes accept (nodes/plausibility.py "h_grid" is 0-1e4 s)
H_GRID_MIN_S = 0.1
H_GRID_MAX_S = 1e4


@dataclass(frozen=True)
class RatingSettings:
    s_v_mva: float = param("VSHP rating, the per-unit base of every plant quantity", unit="MVA",
                           source="inferred from the paper's numbers; bounds: from a 1 MVA unit to the largest "
                                  "hydro units built (about 1000 MW, Baihetan)", lo=1, hi=1500)
    p_g0: float = param("initial converter power", source="inferred from the paper", lo=0, hi=1)
    f_nominal_hz: float = param("nominal grid frequency", unit="Hz", source="50 Hz or 60 Hz grids",
                                lo=45, hi=65)


@dataclass(frozen=True)
class ServoSettings:
    t_g_s: float = param("guide vane servo time constant T_G, eq. (1)", unit="s", lo=0, lo_open=True)
    g_ref_min: float = param("servo end stop: lowest g* the servo applies, whatever it is sent",
                             source="paper, Table I", lo=0)
    g_ref_max: float = param("servo end stop: highest g* the servo applies", source="paper, Table I",
                             lo=0, lo_open=True)
    rate_max_per_s: float = param("servo rate limit of the applied g* (dg_max = rate x window)", unit="pu/s",
                                  source="paper (0.04 per 0.2 s)", lo=0, lo_open=True)
    rate_window_s: float = param("window of the rate limit: applied g* values closer in time than this differ "
                                 "by at most rate_max_per_s x rate_window_s", unit="s",
                                 source="paper (0.04 per 0.2 s)", lo=0, lo_open=True)

    def __post_init__(self) -> None:
        if self.g_ref_min >= self.g_ref_max:
            raise SettingsError("g_ref_min", f"{self.g_ref_min} must be below g_ref_max {self.g_ref_max}")


@dataclass(frozen=True)
class WaterwaySettings:
    t_w2_s: float = param("headrace tunnel water time constant T_w2, eq. (2)", unit="s",
                          source="paper 2.5 s; bounds: tunnels of up to tens of km", lo=0, lo_open=True, hi=100)
    c_s_s: float = param("surge tank capacity C_s, eq. (2)", unit="s",
                         source="paper 25 s; bounds: above the Thoma limit, at most 40x the paper's "
                                "(a larger tank is a reservoir: h_st would not move)",
                         lo=0, lo_open=True, hi=1000)
    f_p1: float = param("penstock friction factor f_p1", lo=0, hi=0.5)
    f_p2: float = param("headrace tunnel friction factor f_p2", lo=0, lo_open=True, hi=0.5)
    f_0: float = param("surge tank throttle loss factor f_0", lo=0, hi=0.5)

    def __post_init__(self) -> None:
        thoma = self.t_w2_s / (2 * self.f_p2)
        if self.c_s_s <= thoma:
            raise SettingsError(
                "c_s_s",
                f"{self.c_s_s} s breaks the Thoma condition C_s > T_w2/(2 f_p2) = {thoma:.3g} s: "
                "the surge tank oscillation would grow",
            )
        if self.f_p1 + self.f_p2 >= 1:
            raise SettingsError("f_p1", "f_p1 + f_p2 must be below 1 (no head left at rated flow)")


@dataclass(frozen=True)
class TurbineSettings:
    t_w1_s: float = param("penstock water time constant T_w1, eq. (3)", unit="s",
                          source="paper 1 s; bounds: Kundur, T_W of 0.5-4 s (at most 20 s)", lo=0, lo_open=True, hi=20)
    alpha_1r_deg: float = param("rated guide vane angle alpha_1R", unit="deg", lo=0, lo_open=True, hi=45)
    sigma: float = param("turbine speed-head coupling sigma", lo=0, hi=0.9)
    q_r_over_q_rt: float = param("rated flow over turbine rated flow Q_R/Q_Rt",
                                 source="paper 1; bounds: a plant's rated flow within 50 % of its turbine's",
                                 lo=0.5, hi=1.5)

    @property
    def alpha_1r(self) -> float:
        return math.radians(self.alpha_1r_deg)

    @property
    def psi(self) -> float:
        """psi = (1 - sigma)/(1 + sigma): puts best efficiency at q = g = omega = 1."""
        return (1 - self.sigma) / (1 + self.sigma)

    @property
    def xi(self) -> float:
        """xi = (1 + psi) cos(alpha_1R): unit power at q = g = omega = 1."""
        return (1 + self.psi) * math.cos(self.alpha_1r)


@dataclass(frozen=True)
class GeneratorSettings:
    h_s: float = param("inertia constant of turbine and generator H, eq. (4)", unit="s",
                       source="paper 3.5 s; bounds: Kundur Table 3.2, hydraulic units 2-4 s, any machine 0.5-20 s",
                       lo=0.5, hi=20)
    d: float = param("generator damping D, eq. (4)", source="paper 0; bounds: Kundur, 0-2 pu (at most 10)",
                     lo=0, hi=10)


@dataclass(frozen=True)
class ConverterSettings:
    t_c_s: float = param("converter power response time constant T_c", unit="s",
                         source="proposed 20 ms; bounds: a power converter responds within 1 s", lo=0, lo_open=True,
                         hi=1)
    p_min: float = param("converter power lower limit (no power from grid to generator)",
                         source="paper, Table I (0); bounds: the converter's rating", lo=0, hi=1)
    p_max: float = param("converter power upper limit",
                         source="paper, Table I (1); bounds: at most a 50 % overload of the rating",
                         lo=0, lo_open=True, hi=1.5)

    def __post_init__(self) -> None:
        if self.p_min >= self.p_max:
            raise SettingsError("p_min", f"{self.p_min} must be below p_max {self.p_max}")


@dataclass(frozen=True)
class OptimalSpeedSettings:
    """omega*(P_g) of eq. (8): piecewise linear through two knots with the paper's slopes."""

    knots_p_g: tuple[float, ...] = param("P_g at the knots of eq. (8)",
                                         source="paper; bounds: the converter's span, 0-1.5 pu", lo=0, hi=1.5)
    knots_omega: tuple[float, ...] = param("omega* at the knots of eq. (8)",
                                           source="paper; bounds: a variable speed unit's speed span, "
                                                  "+-30 % of synchronous", lo=0.7, hi=1.3)
    slope_below: float = param("d omega*/d P_g below the first knot",
                               source="paper (0.15); bounds: omega* rises with the power, at most 5 pu/pu",
                               lo=0, hi=5)
    slope_above: float = param("d omega*/d P_g above the last knot",
                               source="paper (0.6); bounds: omega* rises with the power, at most 5 pu/pu",
                               lo=0, hi=5)

    def __post_init__(self) -> None:
        if len(self.knots_p_g) != len(self.knots_omega) or len(self.knots_p_g) < 1:
            raise SettingsError("knots_omega", "needs one omega* per knot_p_g")
        if len(self.knots_p_g) > 100:
            raise SettingsError("knots_p_g", f"{len(self.knots_p_g)} knots; at most 100")
        if any(b <= a for a, b in zip(self.knots_p_g, self.knots_p_g[1:], strict=False)):
            raise SettingsError("knots_p_g", "knots must increase")


@dataclass(frozen=True)
class PlantSettings:
    rating: RatingSettings
    servo: ServoSettings
    waterway: WaterwaySettings
    turbine: TurbineSettings
    generator: GeneratorSettings
    converter: ConverterSettings
    optimal_speed: OptimalSpeedSettings

    @property
    def h_r_over_h_rt(self) -> float:
        """H_R/H_Rt = 1/(1 - f_p1 - f_p2): rated head over turbine at rated flow."""
        return 1.0 / (1.0 - self.waterway.f_p1 - self.waterway.f_p2)


@dataclass(frozen=True)
class UnitSettings:
    s_mva: float = param("unit rating", unit="MVA", source="Kundur (900 MVA); bounds: 1 MVA to the largest "
                         "units built (about 1.8 GVA)", lo=1, hi=2000)
    h_s: float = param("unit inertia constant on its own rating", unit="s",
                       source="Kundur (6.175-6.5 s); bounds: Kundur Table 3.2, any machine 0.5-20 s", lo=0.5, hi=20)


@dataclass(frozen=True)
class GovernorSettings:
    """Transient-droop hydro governor of each other unit (Kundur, Fig. 9.10)."""

    r_p: float = param("permanent droop R_p", source="proposed (8 %); bounds: grid codes ask 2-12 %, at most 20 %",
                       lo=0.005, hi=0.2)
    r_t: float = param("transient droop R_T",
                       source="Kundur section 9.1.2 (R_T of about 0.2-1 for T_W of 1-4 s); bounds: 0.01-2",
                       lo=0.01, hi=2)
    t_r_s: float = param("reset time T_R", unit="s", lo=0, lo_open=True)
    t_g_s: float = param("gate servo time constant", unit="s", lo=0, lo_open=True)
    t_w_s: float = param("water starting time T_W", unit="s", lo=0, lo_open=True)


@dataclass(frozen=True)
class GridSettings:
    s_sys_mva: float = param("grid base: total rating of the other units", unit="MVA", source="Kundur",
                             lo=0, lo_open=True)
    d_l: float = param("load damping D_l on the grid base", source="Kundur: 1-2 % load change per 1 % "
                       "frequency change (at most 10)", lo=0, hi=10)
    governor: GovernorSettings
    units: dict[str, UnitSettings]
    load_buses: tuple[str, ...] = param("buses where a scenario's load_step may act (the centre-of-inertia "
                                        "model adds every load change to one balance)", unit="-",
                                        source="Kundur")

    def __post_init__(self) -> None:
        total = sum(u.s_mva for u in self.units.values())
        if abs(total - self.s_sys_mva) > 1e-6 * self.s_sys_mva:
            raise SettingsError("s_sys_mva", f"{self.s_sys_mva} MVA differs from the units' sum {total} MVA")


@dataclass(frozen=True)
class TsoSettings:
    """Grid data the TSO supplies to the estimator and the MPC (paper, Section III-F)."""

    h_g_s: float = param("mean grid inertia H_g", unit="s",
                         source="paper (25.35 s on 900 MVA); bounds: a sum of units' H, 0.5-1000 s", lo=0.5, hi=1000)
    h_g_base_mva: float = param("base of H_g", unit="MVA", source="paper; bounds as a grid's rating, "
                                "1 MVA-1000 GVA", lo=1, hi=1e6)
    d_m: float = param("grid damping D_m on the VSHP base", source="paper (0); bounds: at most 100 pu", lo=0, hi=100)


@dataclass(frozen=True)
class VsgSettings:
    """VSG law of eq. (5), P_g = P_g* - k_p delta_f - k_d d(delta_f)/dt, shared with the MPC model."""

    droop: float = param("VSG droop (k_p = 1/droop)",
                         source="paper (1 % and 4 %); bounds: grid codes ask 2-12 %, the paper goes to 1 %; "
                                "0.1 % is already a 1000 pu/pu gain", lo=0.001, hi=1)
    k_d_s: float = param("VSG derivative gain k_d", unit="s",
                         source="proposed (10 s); bounds: at most 10x the grid's 2H on the VSHP base", lo=0, hi=1000)

    @property
    def k_p(self) -> float:
        return 1.0 / self.droop


@dataclass(frozen=True)
class SharedSettings:
    """Everything in the `/**` section: the plant, the grid, the TSO data and the VSG law."""

    plant: PlantSettings
    grid: GridSettings
    tso: TsoSettings
    vsg: VsgSettings

    def __post_init__(self) -> None:
        if self.plant.rating.s_v_mva > self.grid.s_sys_mva:
            raise SettingsError("plant.rating.s_v_mva", f"{self.plant.rating.s_v_mva} MVA is more than the "
                                f"rest of the grid (grid.s_sys_mva = {self.grid.s_sys_mva} MVA)")
        h = self.h_grid_v
        if not H_GRID_MIN_S <= h <= H_GRID_MAX_S:
            raise SettingsError("tso.h_g_s", f"gives a grid inertia of {h:.4g} s on the VSHP base "
                                f"(tso.h_g_s x tso.h_g_base_mva / plant.rating.s_v_mva); a grid has "
                                f"{H_GRID_MIN_S}-{H_GRID_MAX_S:.0f} s")
        # the initial operating point (eq. (8), eqs. (1)-(3)) needs the models, which import these
        # settings: models/steady_state.check_operating_point, called by config.Config.shared

    @property
    def h_grid_v(self) -> float:
        """Grid inertia on the VSHP base, H_g,v = H_g S_base / S_v (no omega_s factor in pu)."""
        return self.tso.h_g_s * self.tso.h_g_base_mva / self.plant.rating.s_v_mva

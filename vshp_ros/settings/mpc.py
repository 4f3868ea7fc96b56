"""Settings of the MPC controller node (config/mpc_controller.yaml), docs/architecture.md §8-§9."""

from __future__ import annotations

from dataclasses import dataclass

from .base import NodeSettings, SettingsError, param


@dataclass(frozen=True)
class HorizonSettings:
    dt_s: float = param("MPC step length", unit="s", source="paper (0.2 s); bounds: at most 10 s",
                        lo=0, lo_open=True, hi=10)
    n_steps: int = param("prediction horizon N (steps)", unit="steps", source="paper", lo=1, hi=400)
    blocks: tuple[int, ...] = param("input blocking: steps per input block, summing to n_steps",
                                    unit="steps", source="paper ([1]x10 + [2]x5 + [3]x3 + [4]x3)", lo=1)
    discretisation: str = param("zoh: exact zero-order hold (expm); euler: the paper's eq. (dis)",
                                unit="-", choices=("zoh", "euler"))

    def __post_init__(self) -> None:
        if sum(self.blocks) != self.n_steps:
            raise SettingsError("blocks", f"the blocks sum to {sum(self.blocks)}, not n_steps = {self.n_steps}")


@dataclass(frozen=True)
class CostSettings:
    """Table III of the paper plus two small rate costs; costs are (1/2) w (value - reference)^2
    per prediction step (rate costs per block boundary)."""

    delta_f: float = param("weight of delta_f (reference 0)", source="paper, Table III", lo=0)
    omega: float = param("weight of omega - omega*(P_g), eq. (8)", source="paper, Table III", lo=0)
    p_g_ref: float = param("weight of P_g* - P_g0 (the scheduled power, plant.rating.p_g0)",
                           source="paper, Table III", lo=0, lo_open=True)
    delta_g_ref: float = param("weight of the change of g* between blocks (stops jitter)",
                               source="proposed (docs/architecture.md §9)", lo=0, lo_open=True)
    delta_p_g_ref: float = param("weight of the change of P_g* between blocks", lo=0)


@dataclass(frozen=True)
class SlackSettings:
    """Soft state limits of Table II: one slack per variable over the horizon, cost (1/2) S eps^2;
    the converter power P_g in [plant.converter.p_min, p_max] is soft as well."""

    q_min: float = param("lower soft limit of the turbine flow q",
                         source="paper, Table II; bounds: nodes/plausibility.py", lo=0, hi=3)
    q_max: float = param("upper soft limit of q",
                         source="paper, Table II; bounds: nodes/plausibility.py", lo=0, hi=3)
    q_cost: float = param("slack cost S_q (the paper's 1 lets q fall to 0.1; see README)",
                          source="recalibrated (docs/architecture.md §9)", lo=0, lo_open=True)
    h_st_min: float = param("lower soft limit of the surge tank head h_st",
                            source="paper, Table II; bounds: nodes/plausibility.py", lo=0, hi=3)
    h_st_max: float = param("upper soft limit of h_st",
                            source="paper, Table II; bounds: nodes/plausibility.py", lo=0, hi=3)
    h_st_cost: float = param("slack cost S_h_st", source="paper, Table II", lo=0, lo_open=True)
    omega_min: float = param("lower soft limit of the turbine speed omega",
                             source="paper, Table II; bounds: nodes/plausibility.py", lo=0.05, hi=3)
    omega_max: float = param("upper soft limit of omega",
                             source="paper, Table II; bounds: nodes/plausibility.py", lo=0.05, hi=3)
    omega_cost: float = param("slack cost S_omega", source="paper, Table II", lo=0, lo_open=True)
    p_g_cost: float = param("slack cost of the converter power rows P_g in [p_min, p_max]",
                            lo=0, lo_open=True)

    def __post_init__(self) -> None:
        for name in ("q", "h_st", "omega"):
            if getattr(self, f"{name}_min") >= getattr(self, f"{name}_max"):
                raise SettingsError(f"{name}_min", f"must be below {name}_max")


@dataclass(frozen=True)
class LimitSettings:
    """Hard input limits (Table I and the rate limit of Section III-G)."""

    g_ref_min: float = param("lowest guide vane reference g*", source="paper, Table I", lo=0, hi=2)
    g_ref_max: float = param("highest guide vane reference g*", source="paper, Table I; bounds: a guide vane "
                             "opens at most to 2 pu of rated (nodes/plausibility.py)", lo=0, lo_open=True, hi=2)
    delta_g_ref_max: float = param("largest change of g* per MPC step and at every block boundary",
                                   source="paper (0.2 pu/s x 0.2 s)", lo=0, lo_open=True)
    p_g_ref_min: float = param("lowest VSG power reference P_g*", source="added (docs/architecture.md §9); "
                               "bounds: the converter's span with a 50 % overload", lo=-1.5, hi=1.5)
    p_g_ref_max: float = param("highest VSG power reference P_g*", source="added (docs/architecture.md §9); "
                               "bounds: the converter's span with a 50 % overload", lo=-1.5, hi=1.5)

    def __post_init__(self) -> None:
        if self.g_ref_min >= self.g_ref_max:
            raise SettingsError("g_ref_min", "must be below g_ref_max")
        if self.p_g_ref_min >= self.p_g_ref_max:
            raise SettingsError("p_g_ref_min", "must be below p_g_ref_max")


@dataclass(frozen=True)
class StationarySettings:
    """Linearisation point: P_g,s = -P_pb clipped to this range (outside it there is no
    stationary point: the affine term f(x_s, u_s) is kept in the model)."""

    p_g_min: float = param("lowest P_g of the linearisation point (the hydraulics need P_m > 0)",
                           source="proposed; bounds: the converter's span", lo=0, lo_open=True, hi=1.5)
    p_g_max: float = param("highest P_g of the linearisation point", source="proposed; bounds: the converter's "
                           "span", lo=0, lo_open=True, hi=1.5)

    def __post_init__(self) -> None:
        if self.p_g_min >= self.p_g_max:
            raise SettingsError("p_g_min", "must be below p_g_max")


@dataclass(frozen=True)
class DaqpSettings:
    primal_tol: float = param("DAQP primal feasibility tolerance", unit="-", lo=0, lo_open=True)
    dual_tol: float = param("DAQP dual feasibility tolerance", unit="-", lo=0, lo_open=True)
    iter_limit: int = param("DAQP iteration limit", unit="-", lo=1)
    warm_start: bool = param("reuse the previous step's active set")


@dataclass(frozen=True)
class OsqpSettings:
    eps_abs: float = param("OSQP absolute tolerance", unit="-", lo=0, lo_open=True)
    eps_rel: float = param("OSQP relative tolerance", unit="-", lo=0)
    max_iter: int = param("OSQP iteration limit", unit="-", lo=1)
    polishing: bool = param("OSQP solution polishing (active-set refinement)")
    adaptive_rho: bool = param("OSQP adaptive step size")
    scaling: int = param("OSQP Ruiz scaling iterations", unit="-", lo=0, hi=100)
    warm_start: bool = param("start from the previous step's primal and dual solution")


@dataclass(frozen=True)
class SolverSettings:
    name: str = param("QP path: daqp (condensed, active set) or osqp (sparse, ADMM)",
                      unit="-", choices=("daqp", "osqp"))
    time_limit_ms: float = param("a solve taking longer counts as late: the shifted plan is applied",
                                 unit="ms", lo=0, lo_open=True)
    daqp: DaqpSettings
    osqp: OsqpSettings


@dataclass(frozen=True)
class MpcSettings(NodeSettings):
    """period_s must equal horizon.dt_s (paper: 0.2 s)."""

    horizon: HorizonSettings
    cost: CostSettings
    slack: SlackSettings
    limits: LimitSettings
    stationary: StationarySettings
    solver: SolverSettings

    def __post_init__(self) -> None:
        if abs(self.period_s - self.horizon.dt_s) > 1e-12:
            raise SettingsError("horizon.dt_s", f"{self.horizon.dt_s} s differs from period_s {self.period_s} s")

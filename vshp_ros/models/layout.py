"""The state layouts, declared once: the plant's true state (PlantState) and the Kalman
estimate of the hydraulic state x = [g, q, q_hr, h_st] of eqs. (1)-(3) (HydraulicEstimate).

Each field has its name, unit and plausibility range (the span outside which a reading is a
fault of its sender, nodes/plausibility.py). From these follow the timeseries.csv columns
(results.py), the Kalman filter's and the MPC's state vector (models/hydraulics.STATES), the
estimate columns and the Kalman figure (plots.py), and the input limits of the MPC; a test
(test/test_layout.py) checks msg_defs/msg/PlantState.msg and HydraulicEstimate.msg against
them. Adding a hydraulic state touches 7 files (measured with a dummy state, issue 18 item 5):
its Field here, its line in PlantState.msg and HydraulicEstimate.msg (and the covariance's
n*n), its equation in models/hydraulics.py and in the plant's inlined right-hand side
(models/plant.py), its stationary value in models/steady_state.py (HydraulicPoint), and its
process and initial noise in config/kalman_filter.yaml. The results' columns, the KF, the MPC's
state and inputs, plausibility and the plots follow. Two tests name each state on purpose: the
fast-path references of test/test_model_fast_paths.py and the per-state tolerances of
test/test_mpc_prediction.py.

timeseries.csv is a user contract: its first columns keep the names and the order they have
always had (TIMESERIES_STATE_COLUMNS, ESTIMATE_COLUMN_ORDER); a field added later becomes a new
column at the end of its group, never in between.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass


@dataclass(frozen=True)
class Field:
    """One float64 field of a state message."""

    name: str
    unit: str  # "pu" unless named
    meaning: str
    limits: tuple[float, float] | None  # plausible span of a reading (outside: the sender is
    # faulty); None for a field no node reads as an input
    column: bool = True  # written to timeseries.csv


@dataclass(frozen=True)
class Layout:
    msg_type: str
    fields: tuple[Field, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)

    def __getitem__(self, name: str) -> Field:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(f"{self.msg_type} has no field '{name}'")

    def index(self, name: str) -> int:
        return self.names.index(name)

    def limits(self) -> dict[str, tuple[float, float]]:
        return {f.name: f.limits for f in self.fields if f.limits is not None}


FLOW = (-1.0, 3.0)
POWER = (-2.0, 3.0)

#: x of eqs. (1)-(3), in the order of the filter's and the MPC's state vector
HYDRAULIC_FIELDS = (
    Field("g", "pu", "guide vane opening", (-0.5, 2.0)),
    Field("q", "pu", "turbine (penstock) flow", FLOW),
    Field("q_hr", "pu", "headrace tunnel flow", FLOW),
    Field("h_st", "pu", "surge tank head", FLOW),
)

PLANT_STATE = Layout("vshp_msgs/msg/PlantState", (
    Field("delta_f", "pu", "grid frequency deviation f - f*", (-0.5, 0.5)),
    Field("rocof", "pu/s", "d(delta_f)/dt", (-10.0, 10.0)),
    HYDRAULIC_FIELDS[0],
    # a requested opening beyond the end stops is plausible: the plant's servo clips it
    Field("g_ref", "pu", "guide vane reference applied (after range clipping)", (-1.0, 3.0)),
    *HYDRAULIC_FIELDS[1:],
    Field("h", "pu", "head over the turbine", FLOW),
    # near standstill or beyond runaway: a sensor fault
    Field("omega", "pu", "turbine rotational speed", (0.05, 3.0)),
    Field("omega_ref", "pu", "optimal speed omega*(P_g), equation (8)", None),
    Field("p_m", "pu", "turbine mechanical power", POWER),
    Field("p_g", "pu", "converter output power", POWER),
    Field("p_g_cmd", "pu", "converter power command applied (after [0, 1] clipping)", POWER),
    Field("p_g_ref", "pu", "VSG power reference P_g* last received", POWER),
    Field("p_load", "pu", "load change plus generation lost, on the VSHP base", None),
    Field("p_units", "pu", "mechanical power change of the other units, on the VSHP base", None),
    Field("h_grid", "s", "grid inertia constant on the VSHP base, after any unit loss", (0.0, 1e4)),
    Field("angle", "rad", "voltage angle against the nominal frame", (-math.pi, math.pi), column=False),
))

KALMAN_ESTIMATE = Layout("vshp_msgs/msg/HydraulicEstimate", HYDRAULIC_FIELDS)
#: the hydraulic state vector's names (the KF estimate, the MPC's initial state)
HYDRAULIC_STATES = KALMAN_ESTIMATE.names
N_HYDRAULIC = len(HYDRAULIC_STATES)

#: timeseries.csv's PlantState columns as they have always been (a user contract)
TIMESERIES_STATE_COLUMNS = ("delta_f", "p_g", "p_g_ref", "g_ref", "g", "q", "q_hr", "h_st", "h", "omega",
                            "omega_ref", "p_m", "p_load", "p_g_cmd", "rocof", "p_units", "h_grid")
#: and its estimate columns' order
ESTIMATE_COLUMN_ORDER = ("g_hat", "q_hat", "q_hr_hat", "h_st_hat", "p_pb_hat", "delta_f_hat", "rocof_hat",
                         "p_g_ref_cmd", "g_ref_cmd", "setpoint_source", "vsg_saturated", "mpc_status",
                         "mpc_solve_ms", "mpc_slack_q", "mpc_slack_h_st", "mpc_slack_omega")


def contract_order(names: Iterable[str], contract: tuple[str, ...]) -> tuple[str, ...]:
    """`names` with those of the contract first, in its order, then the others as given."""
    names = tuple(names)
    return tuple(n for n in contract if n in names) + tuple(n for n in names if n not in contract)


def state_columns() -> tuple[str, ...]:
    """The PlantState columns of timeseries.csv: the contract's, then any field added since."""
    return contract_order((f.name for f in PLANT_STATE.fields if f.column), TIMESERIES_STATE_COLUMNS)

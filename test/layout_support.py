"""Test helpers that build state vectors by name, in the order of models/layout.py, so a test
stays valid when a state is added."""

from __future__ import annotations

import numpy as np

from vshp_ros.models.layout import HYDRAULIC_STATES


def hyd_vector(**named: float) -> np.ndarray:
    """A hydraulic state in the layout's order (HYDRAULIC_STATES) from values by name; a state
    not named is 0."""
    unknown = set(named) - set(HYDRAULIC_STATES)
    assert not unknown, f"not hydraulic states: {sorted(unknown)}"
    return np.array([float(named.get(s, 0.0)) for s in HYDRAULIC_STATES])


def mpc_x(delta_f: float, omega: float, **hydraulic: float) -> np.ndarray:
    """The MPC's state x = [Δf, the hydraulic state, ω] (control/mpc/model.py)."""
    return np.array([delta_f, *hyd_vector(**hydraulic), omega])

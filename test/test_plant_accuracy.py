"""The plant simulator's 10 ms integration against fine-step references (issue 2, item 4)."""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.integrate import solve_ivp

from vshp_ros import messages as m
from vshp_ros.config import resolve
from vshp_ros.models.converter import clip_command
from vshp_ros.models.plant import G, PlantModel
from vshp_ros.nodes.base import SETPOINTS, STATE, VSG_COMMAND
from vshp_ros.nodes.plant_simulator import PlantSimulator
from vshp_ros.settings.nodes import PlantSimulatorSettings

STATES = ("delta_f", "g", "q", "q_hr", "h_st", "omega", "p_g")


def closed_loop(substeps: int, seconds: float = 120.0) -> np.ndarray:
    """The load-step scenario with a droop law on P_g and a slow speed loop on g*, both fed
    back every tick from the plant's own state, so every state of the plant moves."""
    scenario, cfg = resolve("open-loop-load-step")
    own = dataclasses.replace(cfg.node("plant_simulator", PlantSimulatorSettings), substeps=substeps)
    plant = PlantSimulator(cfg.shared(), own, scenario.events)
    rows, g_ref, integral = [], None, 0.0
    for k in range(int(round(seconds / own.period_s)) + 1):
        t = k * own.period_s
        state = plant.tick(t)[STATE]
        rows.append([getattr(state, s) for s in STATES])
        g_ref = state.g if g_ref is None else g_ref
        error = state.omega - state.omega_ref
        integral += error * own.period_s
        g_ref_new = min(1.3, max(0.1, 0.7597 - 2.0 * error - 0.5 * integral))
        plant.receive(SETPOINTS, m.make(m.SETPOINTS, t, g_ref=g_ref_new, p_g_ref=0.8))
        plant.receive(VSG_COMMAND, m.make(m.CONVERTER_COMMAND, t, p_g_cmd=0.8 - 100 * state.delta_f
                                          - 10 * state.rocof))
    return np.array(rows)


def test_error_against_a_fine_step_reference_is_below_1e_5_over_the_load_step():
    default = closed_loop(substeps=2)
    reference = closed_loop(substeps=16)  # RK4 error falls as h^4: 4096 times smaller
    moved = np.ptp(default, axis=0)
    assert np.all(moved[:6] > 1e-3), "every state must move in this test"
    error = np.max(np.abs(default - reference), axis=0)
    assert np.all(error < 1e-5), dict(zip(STATES, error, strict=True))


def test_exact_converter_lag_matches_an_independent_ode_solver(shared):
    """P_g advanced by its exact lag solution against scipy's DOP853 with P_g as a state."""
    model = PlantModel(shared)
    x0, p_g0 = model.stationary_state()
    c = shared.plant.converter
    tick, n = 0.01, 300
    commands = [0.8 - 0.3 * np.sin(0.7 * k * tick) for k in range(n)]
    g_refs = [x0[G] - 0.05 * np.sin(0.3 * k * tick) for k in range(n)]

    x, p_g = list(x0), p_g0
    for k in range(n):
        x, p_g = model.advance(x, p_g, g_refs[k], commands[k], tick, 2)

    y = np.array(list(x0) + [p_g0])
    for k in range(n):
        cmd = clip_command(commands[k], c.p_min, c.p_max)

        def rhs(_t, z, cmd=cmd, g_ref=g_refs[k]):
            dx, _ = model.rates(list(z[:-1]), z[-1], g_ref)
            return dx + [(cmd - z[-1]) / c.t_c_s]

        y = solve_ivp(rhs, (0, tick), y, method="DOP853", rtol=1e-12, atol=1e-13).y[:, -1]
    np.testing.assert_allclose(x, y[:-1], atol=1e-8)
    assert abs(p_g - y[-1]) < 1e-9

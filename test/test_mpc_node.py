"""The mpc_controller node: its messages, stale inputs, scenario overrides and a short closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from vshp_ros import messages as m
from vshp_ros.config import resolve
from vshp_ros.nodes.base import (
    FREQUENCY,
    KALMAN,
    MEASUREMENT,
    MPC_DIAGNOSTICS,
    MPC_SETPOINTS,
    POWER_BALANCE,
    SETPOINTS,
)
from vshp_ros.nodes.registry import create_node, create_nodes
from vshp_ros.transport.inproc import LockstepRuntime


@pytest.fixture
def node():
    scenario, cfg = resolve("load-step-1pct")
    return create_node("mpc_controller", cfg, scenario)


G0 = 0.759687628617767  # the stationary point at P_g = 0.8


def feed(node, t, shared, p_pb=-0.8, delta_f=0.0):
    node.receive(KALMAN, m.make(m.HYDRAULIC_ESTIMATE, t, g=G0, q=0.7766660628361541,
                                q_hr=0.7766660628361541, h_st=0.9577752878787011))
    node.receive(FREQUENCY, m.make(m.FREQUENCY_ESTIMATE, t, delta_f=delta_f, rocof=0.0))
    node.receive(POWER_BALANCE, m.make(m.POWER_BALANCE, t, p_pb=p_pb, h_grid=shared.h_grid_v))
    node.receive(MEASUREMENT, m.make(m.PLANT_MEASUREMENT, t, g=0.7597, h_st=0.9578, h=0.9457, p_m=0.8,
                                     omega=0.985, p_g=0.8))


def test_node_contract(node):
    assert node.name == "mpc_controller" and node.period_ticks == 20
    assert node.period_s == pytest.approx(0.2)
    assert {p.topic for p in node.outputs} == {MPC_SETPOINTS, MPC_DIAGNOSTICS}
    lim = node.hard_limits()
    assert lim["g_ref_rate_max_per_s"] == pytest.approx(0.2) and lim["g_ref_min"] == 0.1


def test_waits_for_inputs_then_publishes(node, shared):
    assert node.tick(0.0) == {}
    feed(node, 0.2, shared, p_pb=-0.7, delta_f=0.001)
    out = node.tick(0.2)
    sp, diag = out[MPC_SETPOINTS], out[MPC_DIAGNOSTICS]
    assert sp.source == "mpc" and diag.status == "solved" and diag.solver == "daqp"
    assert 0.1 <= sp.g_ref <= 1.3 and abs(sp.g_ref - G0) <= 0.04 + 1e-12
    assert len(diag.predicted_omega) == 41 and len(diag.predicted_g_ref) == 41
    assert diag.omega_ref == pytest.approx(0.985) and diag.step_time_ms > 0
    for typ, msg in ((m.SETPOINTS, sp), (m.MPC_DIAGNOSTICS, diag)):  # valid on the wire
        back = m.deserialize(m.serialize(msg), typ)
        assert back.header.stamp.sec == 0 and back.header.stamp.nanosec == 200_000_000
    np.testing.assert_allclose(m.deserialize(m.serialize(diag), m.MPC_DIAGNOSTICS).predicted_h_st,
                               diag.predicted_h_st)


def test_stale_inputs_keep_the_shifted_plan(node, shared):
    feed(node, 0.0, shared, p_pb=-0.6, delta_f=0.002)
    first = node.tick(0.0)
    plan = node.controller.plan.copy()
    out = node.tick(1.0)  # no new inputs for 1 s > 2 periods
    assert node.stale
    assert out[MPC_DIAGNOSTICS].status == "fallback_stale" and out[MPC_SETPOINTS].source == "fallback"
    assert out[MPC_SETPOINTS].g_ref == pytest.approx(plan[1, 1])
    assert out[MPC_DIAGNOSTICS].stale_inputs == 1
    assert node.diagnostics()["stale"] == 1 and first[MPC_SETPOINTS].source == "mpc"


def test_scenario_overrides_reach_the_settings():
    scenario, cfg = resolve("load-step-tight-omega")
    node = create_node("mpc_controller", cfg, scenario)
    assert (node.own.slack.omega_min, node.own.slack.omega_max) == (0.85, 1.10)
    _, cfg = resolve("load-step-1pct", {"mpc_controller.solver.name": "osqp"})
    assert create_node("mpc_controller", cfg, scenario).controller.path.name == "osqp"


def test_short_closed_loop_load_drop():
    """3 s of the 1 % load step through every node: the MPC solves every step, closes the vane
    at its rate limit from the first step and never leaves its hard limits."""
    scenario, cfg = resolve("load-step-1pct")
    nodes = create_nodes(cfg, scenario)
    got = {MPC_SETPOINTS: [], SETPOINTS: [], MPC_DIAGNOSTICS: []}
    LockstepRuntime(nodes, 0.01, lambda topic, msg: got[topic].append(msg) if topic in got else None).run(300)
    g = np.array([s.g_ref for s in got[MPC_SETPOINTS]])
    # the local governor applies each request as it is, re-sent every 20 ms until the next
    applied = {m.stamp_ns(s): s for s in got[SETPOINTS]}
    assert all(applied[m.stamp_ns(s)].g_ref == s.g_ref and applied[m.stamp_ns(s)].source == "mpc"
               for s in got[MPC_SETPOINTS])
    assert len(g) == 16 and all(d.status == "solved" for d in got[MPC_DIAGNOSTICS])
    steps = np.diff(g)
    assert np.all(np.abs(steps) <= 0.04 + 1e-12) and np.all((g >= 0.1) & (g <= 1.3))
    assert np.allclose(steps[1:8], -0.04, atol=1e-9)  # rate limit in the first steps
    assert all(0.0 <= s.p_g_ref <= 1.0 for s in got[MPC_SETPOINTS])
    mpc = next(n for n in nodes if n.name == "mpc_controller")
    assert mpc.diagnostics()["solves"] == 16 and mpc.diagnostics()["failures"] == 0


@pytest.mark.parametrize("clock, status", [("lockstep", "solved"), ("sync", "solved"), ("realtime", "fallback_late")])
def test_a_slow_solve_is_late_only_on_the_realtime_clock(node, cfg, monkeypatch, clock, status):
    """Lockstep and sync runs give the same numbers whatever the machine's load, so a solve
    slower than solver.time_limit_ms counts as late (shifted plan) only in realtime."""
    ctl = node.controller
    node.set_clock(clock)
    shared = cfg.shared()
    feed(node, 0.0, shared)
    node.step(0.0, {p.topic: node._latest.get(p.topic) for p in node.inputs})
    real = ctl.path.solve

    def slow(data):
        res = real(data)
        res.solve_ms = ctl.s.solver.time_limit_ms * 3  # as if the machine had stalled the solve
        return res

    monkeypatch.setattr(ctl.path, "solve", slow)
    feed(node, 0.2, shared)
    out = node.step(0.2, {p.topic: node._latest.get(p.topic) for p in node.inputs})
    assert out[MPC_DIAGNOSTICS].status == status

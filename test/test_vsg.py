"""VSG law of eq. (5) (delta_f = f - f*) and the vsg_controller node."""

from __future__ import annotations

import numpy as np
import pytest

from vshp_ros import messages as m
from vshp_ros.config import resolve
from vshp_ros.control.vsg import vsg_power
from vshp_ros.nodes import vsg_controller
from vshp_ros.nodes.base import FREQUENCY, SETPOINTS, VSG_COMMAND


def test_law_is_the_droop_law_inside_the_limits():
    rng = np.random.default_rng(3)
    for _ in range(200):
        p_ref, df, rocof = rng.uniform(0.3, 0.7), rng.uniform(-2e-3, 2e-3), rng.uniform(-5e-3, 5e-3)
        out = vsg_power(p_ref, df, rocof, k_p=100.0, k_d_s=10.0, p_min=0.0, p_max=1.0)
        assert out.p_g_cmd == pytest.approx(p_ref - 100.0 * df - 10.0 * rocof, abs=1e-15)
        assert not out.saturated


def test_low_frequency_raises_power_and_high_frequency_lowers_it():
    low = vsg_power(0.8, -1e-3, 0.0, 100.0, 10.0, 0.0, 1.0)
    high = vsg_power(0.8, 1e-3, 0.0, 100.0, 10.0, 0.0, 1.0)
    falling = vsg_power(0.8, 0.0, -1e-3, 100.0, 10.0, 0.0, 1.0)
    assert low.p_g_cmd == pytest.approx(0.9)
    assert high.p_g_cmd == pytest.approx(0.7)
    assert falling.p_g_cmd == pytest.approx(0.81)


@pytest.mark.parametrize(("df", "expected"), [(-5e-3, 1.0), (9e-3, 0.0)])
def test_saturates_at_the_converter_limits_and_says_so(df, expected):
    out = vsg_power(0.8, df, 0.0, 100.0, 10.0, 0.0, 1.0)
    assert out.p_g_cmd == expected
    assert out.saturated
    assert out.p_g_law == pytest.approx(0.8 - 100.0 * df)


def _node(overrides=None):
    scenario, cfg = resolve("steady", overrides)
    return vsg_controller.create(cfg, scenario), cfg


def test_node_uses_p_g0_before_setpoints_and_k_p_from_the_shared_droop():
    node, cfg = _node({"vsg.droop": 0.04})
    assert node.period_ticks == 1
    freq = m.make(m.FREQUENCY_ESTIMATE, 0.0, delta_f=-1e-3, rocof=0.0)
    node.receive(FREQUENCY, freq)
    cmd = node.tick(0.0)[VSG_COMMAND]
    assert cmd.p_g_cmd == pytest.approx(cfg.shared().plant.rating.p_g0 + 25.0 * 1e-3)
    assert not cmd.saturated


def test_node_follows_setpoints_and_reports_saturation():
    node, _ = _node()
    node.receive(SETPOINTS, m.make(m.SETPOINTS, 0.0, p_g_ref=0.5, g_ref=0.7, source="mpc"))
    node.receive(FREQUENCY, m.make(m.FREQUENCY_ESTIMATE, 0.0, delta_f=1e-3, rocof=0.0))
    assert node.tick(0.0)[VSG_COMMAND].p_g_cmd == pytest.approx(0.4)
    node.receive(FREQUENCY, m.make(m.FREQUENCY_ESTIMATE, 0.01, delta_f=-1e-2, rocof=0.0))
    cmd = node.tick(0.01)[VSG_COMMAND]
    assert cmd.p_g_cmd == 1.0 and cmd.saturated
    assert node.diagnostics()["saturated_steps"] == 1


def test_stale_setpoints_hold_the_last_reference_and_are_reported():
    node, _ = _node()
    node.receive(SETPOINTS, m.make(m.SETPOINTS, 0.0, p_g_ref=0.6, g_ref=0.7, source="mpc"))
    node.receive(FREQUENCY, m.make(m.FREQUENCY_ESTIMATE, 0.0, delta_f=0.0, rocof=0.0))
    node.tick(0.0)
    t = node.stale_after_s + 0.1
    node.receive(FREQUENCY, m.make(m.FREQUENCY_ESTIMATE, t, delta_f=0.0, rocof=0.0))
    cmd = node.tick(t)[VSG_COMMAND]
    assert SETPOINTS in node.stale
    assert cmd.p_g_cmd == pytest.approx(0.6)
    diag = node.diagnostics()
    assert diag["held_reference_steps"] == 1
    assert diag["inputs"][SETPOINTS]["stale_steps"] == 1


def test_node_rejects_a_nan_frequency_and_keeps_the_last_good_one():
    node, _ = _node()
    node.receive(FREQUENCY, m.make(m.FREQUENCY_ESTIMATE, 0.0, delta_f=-1e-3, rocof=0.0))
    assert not node.receive(FREQUENCY, m.make(m.FREQUENCY_ESTIMATE, 0.01, delta_f=float("nan"), rocof=0.0))
    assert node.tick(0.01)[VSG_COMMAND].p_g_cmd == pytest.approx(0.9)

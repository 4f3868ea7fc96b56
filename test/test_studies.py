"""`vshp study governor-tradeoff` on its coarse grid (a corner of the full sweep, the same code
and scenarios): the conventional governor's trade-off and the baseline rule."""

from __future__ import annotations

import csv

import pytest

from vshp_ros.cli import main
from vshp_ros.config import resolve
from vshp_ros.settings.controllers import PidGovernorSettings
from vshp_ros.studies import COLUMNS, designs, load_settings, pick_baseline


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    assert main(["study", "governor-tradeoff", "--coarse", "--out", str(out), "-q"]) == 0
    with open(out / "governor_tradeoff.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return out, rows


def _num(r, k):
    return float(r[k])


def test_the_study_writes_a_row_per_design_and_the_mpc_and_the_frontier_plot(study):
    out, rows = study
    n = len(designs(load_settings().grid(coarse=True)))
    assert [r["controller"] for r in rows] == ["pid"] * n + ["mpc"]
    assert list(rows[0]) == list(COLUMNS)
    assert (out / "governor_tradeoff.png").stat().st_size > 10_000
    assert (out / "governor_tradeoff.json").exists()


def test_a_slower_symmetric_servo_does_not_protect_the_surge_tank(study):
    """At the same gains, the 0.1 pu/s servo peaks h_st higher on the load decrease than the
    0.2 pu/s one (ω overshoots longer, the PI closes g further) and gives a deeper ω dip after
    the unit loss: in this plant slowing the governor loses on both axes."""
    _, rows = study
    pid = [r for r in rows if r["controller"] == "pid"]
    for k_p in {r["k_p"] for r in pid}:
        slow = next(r for r in pid if r["k_p"] == k_p and _num(r, "rate_max_per_s") == 0.1)
        fast = next(r for r in pid if r["k_p"] == k_p and _num(r, "rate_max_per_s") == 0.2)
        assert _num(slow, "load_h_st_max") > _num(fast, "load_h_st_max")
        assert _num(slow, "trip_omega_min") < _num(fast, "trip_omega_min")
        assert _num(slow, "trip_g_half_rise_s") > _num(fast, "trip_g_half_rise_s")


def test_the_baseline_is_the_configured_governor_and_keeps_h_st_within_its_limits(study):
    _, rows = study
    marked = [r for r in rows if r["baseline"] == "True"]
    assert len(marked) == 1
    base = marked[0]
    assert base["h_st_within_limits"] == "True" and _num(base, "h_st_margin") >= 0
    others = [r for r in rows if r["controller"] == "pid" and r["h_st_within_limits"] == "True"]
    assert all(_num(base, "trip_g_half_rise_s") <= _num(r, "trip_g_half_rise_s") for r in others)
    _, cfg = resolve("gen-trip-pid")
    pid = cfg.node("pid_governor", PidGovernorSettings)
    assert (_num(base, "k_p"), _num(base, "k_i_per_s"), _num(base, "rate_max_per_s")) == pytest.approx(
        (pid.k_p, pid.k_i_per_s, pid.rate_max_per_s))


def test_the_mpc_point_is_not_beyond_the_baseline_after_the_unit_loss(study):
    """The frontier's message (README): the MPC's ω min after the unit loss is below the
    baseline's, and its h_st margin on the load decrease is smaller (it rides its soft limit)."""
    _, rows = study
    mpc = next(r for r in rows if r["controller"] == "mpc")
    base = next(r for r in rows if r["baseline"] == "True")
    assert _num(mpc, "trip_omega_min") < _num(base, "trip_omega_min")
    assert _num(mpc, "h_st_margin") < _num(base, "h_st_margin")


def test_pick_baseline_needs_a_design_within_the_limits():
    row = {"controller": "pid", "h_st_within_limits": False, "trip_g_half_rise_s": 1.0, "trip_omega_min": 0.9}
    assert pick_baseline([row]) is None
    ok = {**row, "h_st_within_limits": True, "trip_g_half_rise_s": 2.0}
    assert pick_baseline([row, ok]) is ok


def test_mpc_variants_are_checked_before_anything_runs(tmp_path):
    from vshp_ros.settings.base import SettingsError
    from vshp_ros.studies import load_variants

    assert "default" in load_variants() and load_variants()["default"] == {}
    bad = tmp_path / "variants.yaml"
    bad.write_text("variants:\n  typo: {mpc_controller.cost.omegaa: 1.0}\n")
    with pytest.raises(SettingsError, match="omegaa"):
        load_variants(bad)
    bad.write_text("variants: [1, 2]\n")
    with pytest.raises(SettingsError, match="variants"):
        load_variants(bad)

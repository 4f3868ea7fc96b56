"""The state layouts (models/layout.py, issue 18 item 5): the .msg files agree with them, the
results, the Kalman filter, the MPC inputs and the plots follow from them, and timeseries.csv
keeps its columns."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from vshp_ros import plots, results
from vshp_ros.config import Config
from vshp_ros.models import hydraulics
from vshp_ros.models.layout import (
    ESTIMATE_COLUMN_ORDER,
    HYDRAULIC_STATES,
    KALMAN_ESTIMATE,
    PLANT_STATE,
    TIMESERIES_STATE_COLUMNS,
    Field,
    Layout,
    contract_order,
)
from vshp_ros.nodes.mpc_controller import MpcControllerNode
from vshp_ros.nodes.plausibility import PLAUSIBLE

MSG = Path(__file__).resolve().parents[1] / "msg_defs" / "msg"
#: how a .msg comment names a unit other than pu
UNIT_WORDS = {"pu/s": ("pu/s", "per unit per second"), "s": ("(s)",), "rad": ("rad",)}
LINE = re.compile(r"^\s*([\w/]+)(\[(\d*)\])?\s+(\w+)\s*(#\s*(.*))?$")


def msg_fields(name: str) -> list[tuple[str, str, int | None, str]]:
    """(type, name, array length, comment) of every field of a .msg file."""
    out = []
    for line in (MSG / name).read_text().splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        mt = LINE.match(line)
        assert mt, f"{name}: cannot read the line {line!r}"
        typ, _, n, field, _, comment = mt.groups()
        out.append((typ, field, int(n) if n else None, comment or ""))
    return out


@pytest.mark.parametrize("layout, msg", [(PLANT_STATE, "PlantState.msg"), (KALMAN_ESTIMATE, "HydraulicEstimate.msg")],
                         ids=["PlantState", "HydraulicEstimate"])
def test_each_msg_file_has_its_layout_s_fields_in_order(layout, msg):
    fields = [f for f in msg_fields(msg) if f[0] != "std_msgs/Header"]
    floats = [f for f in fields if f[0] == "float64" and f[2] is None]
    assert [f[1] for f in floats] == list(layout.names), msg
    assert layout.msg_type.endswith("/" + msg[:-4])
    for _, name, _, comment in floats:  # a unit other than pu is named in the comment
        unit = layout[name].unit
        assert unit == "pu" or any(w in comment for w in UNIT_WORDS[unit]), (msg, name, unit, comment)


def test_the_estimate_covariance_is_n_by_n_of_the_layout():
    (cov,) = [f for f in msg_fields("HydraulicEstimate.msg") if f[1] == "covariance"]
    assert cov[0] == "float64" and cov[2] == len(HYDRAULIC_STATES) ** 2


def test_timeseries_columns_keep_the_user_contract():
    assert TIMESERIES_STATE_COLUMNS == (
        "delta_f", "p_g", "p_g_ref", "g_ref", "g", "q", "q_hr", "h_st", "h", "omega", "omega_ref", "p_m",
        "p_load", "p_g_cmd", "rocof", "p_units", "h_grid")
    # the contract's columns first, in their order; a field added since comes after them
    assert results.STATE_COLUMNS[:len(TIMESERIES_STATE_COLUMNS)] == TIMESERIES_STATE_COLUMNS
    assert set(results.STATE_COLUMNS) == {f.name for f in PLANT_STATE.fields if f.column}
    assert tuple(results.ESTIMATE_COLUMNS)[:len(ESTIMATE_COLUMN_ORDER)] == ESTIMATE_COLUMN_ORDER
    assert {f"{s}_hat" for s in HYDRAULIC_STATES} <= set(results.ESTIMATE_COLUMNS)
    assert results.ESTIMATE_COLUMNS["q_hr_hat"] == ("/vshp/kalman/estimate", "q_hr")


def test_the_kf_mpc_and_plausibility_follow_the_layout():
    assert hydraulics.STATES == results.KF_STATES == HYDRAULIC_STATES
    assert HYDRAULIC_STATES[:4] == ("g", "q", "q_hr", "h_st")  # x of eqs. (1)-(3); a new state comes after
    (kalman_port,) = [p for p in MpcControllerNode.inputs if p.msg_type == KALMAN_ESTIMATE.msg_type]
    assert kalman_port.limits == {s: KALMAN_ESTIMATE[s].limits for s in HYDRAULIC_STATES}
    for f in PLANT_STATE.fields:
        if f.limits is not None:
            assert PLAUSIBLE[f.name] == f.limits


def test_a_field_added_later_is_a_new_column_at_the_end():
    extra = Layout(PLANT_STATE.msg_type, (*PLANT_STATE.fields, Field("x_new", "pu", "a new state", (0.0, 1.0))))
    cols = contract_order((f.name for f in extra.fields if f.column), TIMESERIES_STATE_COLUMNS)
    assert cols[:len(TIMESERIES_STATE_COLUMNS)] == TIMESERIES_STATE_COLUMNS and cols[-1] == "x_new"
    assert "angle" not in cols


def test_the_kalman_figure_draws_a_fifth_state(tmp_path, monkeypatch):
    five = (*HYDRAULIC_STATES, "q_extra")
    monkeypatch.setattr(plots, "KF_STATES", five)
    monkeypatch.setattr(plots, "KALMAN_ESTIMATE",
                        Layout(KALMAN_ESTIMATE.msg_type,
                               (*KALMAN_ESTIMATE.fields, Field("q_extra", "pu", "test", None))))
    t = np.linspace(0, 1, 11)
    cols = {"t": t, **{s: t * 0 + 1 for s in five}, **{f"{s}_hat": t * 0 + 1.01 for s in five}}
    path = plots.plot_kalman(results.Timeseries(cols), tmp_path / "kalman.png")
    assert path is not None and path.stat().st_size > 10_000


def test_the_mpc_inputs_and_the_kf_tuning_follow_the_layout():
    from types import SimpleNamespace

    from vshp_ros.control.mpc.controller import MpcInputs
    from vshp_ros.settings.base import SettingsError

    est = SimpleNamespace(**{s: 0.1 * (i + 1) for i, s in enumerate(HYDRAULIC_STATES)})
    inp = MpcInputs.of(est, delta_f=0.01, rocof=0.0, omega=0.98, p_g=0.8, p_pb=-0.8, h_grid=0.0)
    assert inp.hydraulic == tuple(getattr(est, s) for s in HYDRAULIC_STATES)
    assert inp.x0().tolist() == [0.01, *inp.hydraulic, 0.98] and inp.state("h_st") == est.h_st
    cfg = Config.load()  # its own: the session's Config stays as loaded
    cfg.set("kalman_filter.p0_diag", [1e-4] * (len(HYDRAULIC_STATES) + 1), "--set")
    with pytest.raises(SettingsError, match=rf"p0_diag.*needs {len(HYDRAULIC_STATES)} values"):
        cfg.settings_of("kalman_filter")

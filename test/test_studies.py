"""`vshp study governor-tradeoff` on its coarse grid (a corner of the full sweep, the same code
and scenarios): the conventional governor's trade-off and the baseline rule."""

from __future__ import annotations

import csv
import dataclasses
import functools
import logging

import pytest

from vshp_ros import parallel
from vshp_ros.cli import main
from vshp_ros.config import resolve
from vshp_ros.parallel import BLAS_THREAD_VARIABLES, blas_threads, run_tasks
from vshp_ros.settings.controllers import PidGovernorSettings
from vshp_ros.studies import COLUMNS, designs, governor_tradeoff, load_settings, mpc_variants, pick_baseline


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    assert main(["study", "governor-tradeoff", "--coarse", "--out", str(out), "-q", "--jobs", "2"]) == 0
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


# -- in parallel: local processes and a Dask cluster give the serial results exactly ------------
def short_settings(window_s=4.0):
    """The coarse grid on short windows: the same code paths, a few seconds per case."""
    return dataclasses.replace(load_settings(), load_window_s=window_s, trip_window_s=window_s,
                               p_m_window_s=0.5 * window_s, first_dip_window_s=0.75 * window_s)


def run_short(out, **how):
    calls = []
    governor_tradeoff(out, coarse=True, progress=lambda k, n: calls.append((k, n)), settings=short_settings(), **how)
    return {name: (out / name).read_bytes() for name in ("governor_tradeoff.csv", "governor_tradeoff.json")}, calls


@pytest.fixture(scope="module")
def serial_short(tmp_path_factory):
    return run_short(tmp_path_factory.mktemp("serial"), jobs=1)


def test_jobs_2_gives_the_serial_results_exactly(serial_short, tmp_path):
    files, calls = serial_short
    n = len(designs(load_settings().grid(coarse=True))) + 1  # and the MPC point
    assert calls == [(k, n) for k in range(1, n + 1)]
    parallel, calls = run_short(tmp_path, jobs=2)
    assert parallel == files  # byte for byte: every float written with repr
    assert calls == [(k, n) for k in range(1, n + 1)]  # one tick per finished design, in any order


def test_a_dask_cluster_gives_the_serial_results_exactly(serial_short, tmp_path):
    distributed = pytest.importorskip("distributed")
    files, _ = serial_short
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                  silence_logs=logging.WARNING) as cluster:
        on_cluster, calls = run_short(tmp_path, scheduler=cluster.scheduler_address)
        pinned = run_tasks([functools.partial(blas_threads)] * 2, scheduler=cluster.scheduler_address)
    assert on_cluster == files
    assert calls[-1] == (len(calls), len(calls))
    for info in pinned:  # every task ran with one BLAS thread
        assert info["OPENBLAS_NUM_THREADS"] == "1" and info["OMP_NUM_THREADS"] == "1"
        assert info["pools"] is None or set(info["pools"]) <= {1}


def test_local_workers_run_with_one_blas_thread():
    infos = run_tasks([functools.partial(blas_threads)] * 2, jobs=2)
    for info in infos:
        assert all(info[name] == "1" for name in BLAS_THREAD_VARIABLES)
        assert info["pools"] is None or set(info["pools"]) <= {1}


def test_a_failing_design_stops_the_sweep_with_its_error():
    with pytest.raises(ValueError, match="invalid literal"):
        run_tasks([functools.partial(int, "12"), functools.partial(int, "x")], jobs=2)


def test_mpc_variants_run_in_parallel_in_the_order_given(tmp_path):
    variants = {"b": {"mpc_controller.cost.omega": 1000.0}, "a": {}}
    rows = mpc_variants(tmp_path / "p", settings=short_settings(2.0), variants=variants, jobs=2)
    assert [r["controller"] for r in rows] == ["mpc:b", "mpc:a"]
    serial = mpc_variants(tmp_path / "s", settings=short_settings(2.0), variants=variants, jobs=1)
    assert rows == serial
    assert (tmp_path / "p" / "mpc_variants.csv").read_bytes() == (tmp_path / "s" / "mpc_variants.csv").read_bytes()


@pytest.mark.parametrize("argv, says", [
    (["--jobs", "0"], "at least 1"),
    (["--jobs", "two"], "at least 1"),
])
def test_study_refuses_a_bad_jobs_count(argv, says, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["study", "governor-tradeoff", "--coarse", *argv])
    assert exit_.value.code == 2 and says in capsys.readouterr().err


def test_study_refuses_jobs_with_a_scheduler_and_an_unreachable_scheduler(capsys, monkeypatch, tmp_path):
    assert main(["study", "governor-tradeoff", "--coarse", "--jobs", "2", "--scheduler", "tcp://127.0.0.1:9"]) == 2
    assert "give one" in capsys.readouterr().err
    pytest.importorskip("distributed")
    monkeypatch.setattr(parallel, "CONNECT_TIMEOUT_S", 1)
    assert main(["study", "governor-tradeoff", "--coarse", "-q", "--out", str(tmp_path),
                 "--scheduler", "tcp://127.0.0.1:9"]) == 2
    assert "no Dask scheduler answered" in capsys.readouterr().err


def test_the_study_progress_bar_counts_designs_done():
    import io

    from vshp_ros.progress import ProgressBar

    log = io.StringIO()
    bar = ProgressBar("governor-tradeoff", stream=log, count=True)
    run_tasks([functools.partial(int, str(i)) for i in range(5)], jobs=2, progress=bar)
    lines = log.getvalue().splitlines()
    assert lines[-1].startswith("governor-tradeoff 100% (5/5)")
    assert [line.split("(")[1].split("/")[0] for line in lines] == [str(k) for k in range(1, 6)]

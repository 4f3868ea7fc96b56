"""Bad input (issue 8, item 6) exits 2 before anything runs, with one line naming the flag, key
or file, and leaves nothing behind; a run that fails or is interrupted keeps its folder."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vshp_ros.paths import config_dir

ROOT = Path(__file__).resolve().parents[1]
LOOPBACK = ROOT / "config" / "cyclonedds-loopback.xml"


def vshp(*args: str, cwd: Path | None = None, env: dict[str, str] | None = None,
         timeout: float = 300) -> subprocess.CompletedProcess:
    full = {**os.environ, **(env or {})}
    full = {k: v for k, v in full.items() if v is not None}
    return subprocess.run([sys.executable, "-m", "vshp_ros.cli", *args], capture_output=True, text=True,
                          cwd=cwd, env=full, timeout=timeout)


def tree(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def scenario_file(tmp_path: Path, event: str) -> Path:
    path = tmp_path / "scenario" / "bad-event.yaml"
    path.parent.mkdir(exist_ok=True)
    path.write_text("description: a bad event\nduration_s: 1.0\ncontroller: none\nevents:\n"
                    f"  - {event}\n")
    return path


def assert_refused(res: subprocess.CompletedProcess, *words: str) -> None:
    assert res.returncode == 2, (res.returncode, res.stderr)
    assert "Traceback" not in res.stderr, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr  # one line
    for w in words:
        assert w in lines[0], (w, lines[0])


@pytest.mark.parametrize(
    ("flags", "words"),
    [
        (["--duration", "inf"], ["--duration", "inf"]),
        (["--duration", "nan"], ["--duration", "nan"]),
        (["--duration", "-1"], ["--duration"]),
        (["--duration", "1e12"], ["--duration", "at most"]),
        (["--rtf", "0"], ["--rtf"]),
        (["--rtf", "-1"], ["--rtf"]),
        (["--rtf", "nan"], ["--rtf"]),
        (["--rtf", "inf"], ["--rtf"]),
        (["--backend", "dds", "--rtf", "inf"], ["--rtf"]),
        (["--clock", "realtime"], ["--clock", "inproc"]),
        (["--set", "plant.servo.t_g_s=nan"], ["plant.servo.t_g_s", "--set"]),
    ],
)
def test_bad_flags_exit_2_naming_the_flag_and_leave_nothing(tmp_path, flags, words):
    res = vshp("run", "open-loop-load-step", "--out", str(tmp_path / "runs" / "x"), *flags, "-q")
    assert_refused(res, *words)
    assert tree(tmp_path) == []  # not even an empty runs/


@pytest.mark.parametrize(
    ("event", "words"),
    [
        ("{t_s: 0.0, kind: unit_trip, target: G9, value_mw: 350.0, fraction: 0.5}", ["events[0].target", "G9", "G1"]),
        ("{t_s: 0.0, kind: load_step, target: bus99, value_mw: 10.0, fraction: 0.0}", ["events[0].target", "bus99",
                                                                                       "bus7"]),
    ],
)
def test_an_event_on_an_unknown_unit_or_bus_is_refused_naming_the_file(tmp_path, event, words):
    path = scenario_file(tmp_path, event)
    res = vshp("run", str(path), "--out", str(tmp_path / "runs" / "x"), "-q")
    assert_refused(res, *words, str(path))
    assert tree(tmp_path) == ["scenario", "scenario/bad-event.yaml"]


def test_out_at_a_file_dev_null_or_an_unwritable_place(tmp_path):
    a_file = tmp_path / "a-file"
    a_file.write_text("keep me")
    for out, words in ((a_file, ["--out", "is a file"]), (Path("/dev/null"), ["--out", "/dev/null"]),
                       (a_file / "below", ["--out", "not a folder"]),
                       (Path("/proc/vshp-test/run"), ["--out", "cannot write"])):
        res = vshp("run", "open-loop-load-step", "--out", str(out), "--duration", "1", "-q")
        assert_refused(res, *words)
    assert tree(tmp_path) == ["a-file"] and a_file.read_text() == "keep me"


def test_vshp_config_dir_missing_names_the_variable(tmp_path):
    res = vshp("run", "open-loop-load-step", "--out", str(tmp_path / "x"), env={"VSHP_CONFIG_DIR": "/missing"})
    assert_refused(res, "VSHP_CONFIG_DIR", "/missing")
    res = vshp("scenarios", env={"VSHP_CONFIG_DIR": "/missing"})
    assert_refused(res, "VSHP_CONFIG_DIR")


def test_run_paper_with_a_bad_set_leaves_nothing(tmp_path):
    res = vshp("run", "paper", "--out", str(tmp_path / "runs" / "paper"), "--set", "vsg.droop=-1", "-q")
    assert_refused(res, "vsg.droop", "--set")
    assert tree(tmp_path) == []


def test_yaml_1_2_floats_are_numbers(tmp_path):
    from vshp_ros.config import parse_value, resolve

    assert [parse_value(v) for v in ("1e-2", "1E5", ".5", "-3.", "+2.5e+1", "7")] == [0.01, 1e5, 0.5, -3.0, 25.0, 7]
    _, cfg = resolve("open-loop-load-step", {"vsg.droop": parse_value("1e-2")})
    assert cfg.shared().vsg.droop == 0.01
    res = vshp("run", "open-loop-load-step", "--out", str(tmp_path / "x"), "--duration", "0.5",
               "--set", "vsg.droop=1e-2", "--set", "plant.servo.t_g_s=2E-1", "-q", "--no-plots")
    assert res.returncode == 0, res.stderr


@pytest.mark.parametrize(
    ("uri", "words"),
    [
        ("file:///no/such/cyclone.xml", ["CYCLONEDDS_URI", "/no/such/cyclone.xml"]),
        ("file://{bad}", ["CYCLONEDDS_URI", "not valid XML"]),
        ("<CycloneDDS><Domain>", ["CYCLONEDDS_URI", "inline XML"]),
        ("", ["CYCLONEDDS_URI", "empty"]),
    ],
)
def test_a_bad_cyclonedds_uri_is_refused_before_any_process_starts(tmp_path, uri, words):
    bad = tmp_path / "bad.xml"
    bad.write_text("<CycloneDDS><Domain>")
    out = tmp_path / "runs" / "x"
    res = vshp("run", "open-loop-load-step", "--backend", "dds", "--out", str(out), "-q",
               env={"CYCLONEDDS_URI": uri.format(bad=bad), "ROS_DOMAIN_ID": "133"})
    assert_refused(res, *words)
    assert tree(tmp_path) == ["bad.xml"]
    node = vshp("node", "plant_simulator", "--backend", "dds", "--duration", "1",
                env={"CYCLONEDDS_URI": uri.format(bad=bad), "ROS_DOMAIN_ID": "133"})
    assert node.returncode == 2 and "CYCLONEDDS_URI" in node.stderr and "Traceback" not in node.stderr


def test_node_schedule_missing_or_malformed_names_the_file(tmp_path):
    env = {"CYCLONEDDS_URI": f"file://{LOOPBACK}", "ROS_DOMAIN_ID": "133"}
    missing = tmp_path / "none.json"
    res = vshp("node", "plant_simulator", "--schedule", str(missing), "--duration", "1", env=env)
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert f"--schedule {missing}" in res.stderr
    for text in ("{not json", '{"tick_s": 0.01}', "[]"):
        bad = tmp_path / "bad.json"
        bad.write_text(text)
        res = vshp("node", "plant_simulator", "--schedule", str(bad), "--duration", "1", env=env)
        assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
        assert f"--schedule {bad}" in res.stderr


def test_an_unstable_run_stops_at_the_first_non_finite_state(tmp_path):
    out = tmp_path / "run"
    res = vshp("run", "load-step-1pct", "--out", str(out), "--duration", "5", "-q",
               "--set", "grid.governor.t_g_s=1.0e-9")
    assert res.returncode == 1, res.stderr
    assert "Traceback" not in res.stderr
    assert "delta_f" in res.stderr and "t = 0.0" in res.stderr  # the state and the time
    kept = tmp_path / "run.partial"
    assert str(kept) in res.stderr and not out.exists()
    failure = json.loads((kept / "failure.json").read_text())
    assert failure["error"] == "NumericalInstability" and failure["ticks_recorded"] > 0

    def no_nan(token: str) -> None:
        raise AssertionError(f"bare {token} in metrics.json")

    metrics = json.loads((kept / "metrics.json").read_text(), parse_constant=no_nan)
    assert metrics["ticks"] == failure["ticks_recorded"]
    res = vshp("run", "load-step-1pct", "--out", str(out), "--duration", "5", "-q",
               "--set", "plant.servo.t_g_s=1.0e-9", "--overwrite")
    assert res.returncode == 1 and "Traceback" not in res.stderr and "became" in res.stderr, res.stderr


def test_an_unstable_dds_run_is_stopped_by_the_plant_with_the_same_message(tmp_path):
    from test_dds_support import dds_env

    res = vshp("run", "load-step-1pct", "--backend", "dds", "--out", str(tmp_path / "run"), "--duration", "2",
               "-q", "--set", "grid.governor.t_g_s=1.0e-9", env=dds_env())
    assert res.returncode == 1, res.stderr
    assert "Traceback" not in res.stderr, res.stderr
    assert "plant_simulator" in res.stderr and "'delta_f' became nan at t = 0.0" in res.stderr, res.stderr
    assert not (tmp_path / "run").exists()


def test_metrics_json_is_valid_json_with_null_for_non_finite(tmp_path):
    from vshp_ros.results import write_metrics

    write_metrics({"a": float("nan"), "b": [float("inf"), 1.0], "c": {"d": -float("inf")}}, tmp_path / "m.json")
    text = (tmp_path / "m.json").read_text()
    assert json.loads(text) == {"a": None, "b": [None, 1.0], "c": {"d": None}}
    assert "NaN" not in text and "Infinity" not in text


def test_a_second_run_into_an_out_in_use_is_refused_and_a_stale_lock_is_taken_over(tmp_path):
    out = tmp_path / "run"
    lock = tmp_path / "run.lock"
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        import socket

        lock.write_text(json.dumps({"pid": holder.pid, "host": socket.gethostname()}))
        res = vshp("run", "open-loop-load-step", "--out", str(out), "--duration", "1", "-q")
        assert_refused(res, "--out", "in use", str(holder.pid))
        assert tree(tmp_path) == ["run.lock"]
    finally:
        holder.kill()
        holder.wait()
    # the holder is gone: its lock is stale
    res = vshp("run", "open-loop-load-step", "--out", str(out), "--duration", "1", "-q", "--no-plots")
    assert res.returncode == 0, res.stderr
    assert (out / "metrics.json").exists() and not lock.exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_run_keeps_its_folder(tmp_path, sig):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "vshp_ros.cli", "run", "load-step-1pct", "--out", str(out),
                             "-q", "--no-plots", "--duration", "600"], stderr=subprocess.PIPE, text=True)
    csv_path = tmp_path / "run.partial" / "timeseries.csv"
    try:
        deadline = time.monotonic() + 120
        while not (csv_path.exists() and csv_path.stat().st_size > 0) and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(1.0)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and str(tmp_path / "run.partial") in err
    failure = json.loads((tmp_path / "run.partial" / "failure.json").read_text())
    assert failure["interrupted"] is True
    assert not out.exists() and not (tmp_path / "run.lock").exists()
    # a new run does not silently delete the kept one
    res = vshp("run", "load-step-1pct", "--out", str(out), "--duration", "1", "-q")
    assert_refused(res, "--out", "failure.json")
    assert (tmp_path / "run.partial" / "failure.json").exists()


def test_only_input_errors_exit_2_a_bug_keeps_its_traceback(monkeypatch, tmp_path):
    from vshp_ros import cli, orchestrator

    def buggy(*_a, **_k):
        raise ValueError("a bug, not bad input")

    monkeypatch.setattr(orchestrator, "execute", buggy)
    with pytest.raises(ValueError, match="a bug"):
        cli.main(["run", "open-loop-load-step", "--out", str(tmp_path / "x"), "-q"])


def test_config_dir_env_is_used_when_it_exists(tmp_path, monkeypatch):
    import shutil

    dest = tmp_path / "cfg"
    shutil.copytree(config_dir(), dest)
    monkeypatch.setenv("VSHP_CONFIG_DIR", str(dest))
    assert config_dir() == dest

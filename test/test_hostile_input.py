"""Hostile files and values (issue 17, items 1-3): each case is a fixture the test makes, and
`vshp` refuses it with exit 2 and one line naming the key, flag or file, before any process
starts, leaving nothing behind that blocks the next run.

Every command runs under resource limits, so a regression fails instead of eating the
machine: 500 MB of address space (RLIMIT_AS) and 10 s of CPU time (RLIMIT_CPU, which a
loaded machine does not stretch as it does wall time), and a wall-clock timeout for a hang.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from vshp_ros.paths import config_dir

ROOT = Path(__file__).resolve().parents[1]
LOOPBACK = ROOT / "config" / "cyclonedds-loopback.xml"
MEMORY_BYTES = 500 * 1024 * 1024
CPU_S = 10
HANG_S = 120  # wall clock: only a hang (a process using no CPU) reaches it

SCENARIO = "description: a hostile scenario\nduration_s: 1.0\ncontroller: none\n"


def _limits() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_BYTES, MEMORY_BYTES))
    resource.setrlimit(resource.RLIMIT_CPU, (CPU_S, CPU_S))


def vshp(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    full = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", **(env or {})}
    return subprocess.run([sys.executable, "-m", "vshp_ros.cli", *args], capture_output=True, text=True,
                          env=full, timeout=HANG_S, preexec_fn=_limits)


def dds_env() -> dict[str, str]:
    from test_dds_support import session_domain_id

    return {"CYCLONEDDS_URI": f"file://{LOOPBACK}", "ROS_DOMAIN_ID": str(session_domain_id())}


def tree(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def refused(res: subprocess.CompletedProcess, *words: str, max_chars: int = 400) -> str:
    """Exit 2, no traceback, one line of at most `max_chars` holding every word."""
    assert res.returncode == 2, (res.returncode, res.stderr[-2000:])
    assert "Traceback" not in res.stderr, res.stderr[-2000:]
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr[-2000:]
    assert len(lines[0]) <= max_chars, lines[0][:1000]
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def run_scenario(tmp_path: Path, path: Path, *flags: str) -> subprocess.CompletedProcess:
    return vshp("run", str(path), "--out", str(tmp_path / "runs" / "x"), "--duration", "0.1", "-q", "--no-plots",
                *flags)


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def bomb(levels: int = 9) -> str:
    """A "billion laughs" flow list: 9^levels strings from a few hundred bytes."""
    text = '[&a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]'
    prev = "a"
    for name in "bcdefghijk"[: levels - 1]:
        text += f", &{name} [" + ",".join([f"*{prev}"] * 9) + "]"
        prev = name
    return text + "]"


# -- item 1: limits on what is read ------------------------------------------------------------
@pytest.mark.parametrize("where", ["description", "parameter"])
def test_an_alias_bomb_is_refused_at_once(tmp_path, where):
    text = (f"description: {bomb()}\nduration_s: 1.0\ncontroller: none\n" if where == "description"
            else SCENARIO + f"parameters:\n  vsg.droop: {bomb()}\n")
    path = write(tmp_path, "bomb.yaml", text)
    refused(run_scenario(tmp_path, path), str(path), "anchors")
    assert tree(tmp_path) == ["bomb.yaml"]


def test_an_alias_alone_is_refused_too(tmp_path):
    path = write(tmp_path, "alias.yaml", SCENARIO + "parameters:\n  vsg.droop: *x\n")
    refused(run_scenario(tmp_path, path), str(path), "aliases")


def test_deeply_nested_yaml_is_refused_naming_the_limit(tmp_path):
    path = write(tmp_path, "deep.yaml", SCENARIO + "parameters: " + "[" * 100_000 + "]" * 100_000 + "\n")
    refused(run_scenario(tmp_path, path), str(path), "nest")
    res = vshp("run", "steady", "--out", str(tmp_path / "x"), "--set", "vsg.droop=" + "[" * 100 + "]" * 100)
    refused(res, "vsg.droop", "--set", "nested deeper")
    assert tree(tmp_path) == ["deep.yaml"]


def test_a_million_events_or_a_100_mb_file_is_refused_by_its_size(tmp_path):
    event = "  - {t_s: 0.5, kind: load_step, target: bus7, value_mw: 1.0, fraction: 0.0}\n"
    many = write(tmp_path, "many.yaml", SCENARIO + "events:\n" + event * 10**6)
    big = tmp_path / "big.yaml"
    with big.open("w") as f:  # 100 MB, sparse: the tail is never read
        f.write(SCENARIO + "# ")
        f.seek(100 * 10**6)
        f.write("\n")
    try:
        for path in (many, big):
            refused(run_scenario(tmp_path, path), str(path), "larger than 256 kB")
        assert tree(tmp_path) == ["big.yaml", "many.yaml"]
    finally:
        many.unlink()
        big.unlink()


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_a_pipe_or_device_as_scenario_is_refused_not_read(tmp_path, kind):
    path = tmp_path / "s.yaml"
    if kind == "fifo":
        os.mkfifo(path)  # reading it would block for ever
    else:
        path.symlink_to("/dev/zero")  # reading it would never end
    refused(run_scenario(tmp_path, path), str(path), "not a regular file")
    assert tree(tmp_path) == ["s.yaml"]


def test_more_events_than_the_limit_are_refused_and_the_limit_itself_loads(tmp_path):
    from vshp_ros.config import load_scenario
    from vshp_ros.settings.scenario import MAX_EVENTS

    def events(n: int) -> str:
        return SCENARIO + "events:\n" + "".join(
            f"  - {{t_s: {i * 1e-4:.4f}, kind: load_step, target: bus7, value_mw: 1.0, fraction: 0.0}}\n"
            for i in range(n))

    over = write(tmp_path, "over.yaml", events(MAX_EVENTS + 1))
    refused(run_scenario(tmp_path, over), str(over), "events", str(MAX_EVENTS))
    at = write(tmp_path, "at.yaml", events(MAX_EVENTS))
    assert len(load_scenario(str(at)).events) == MAX_EVENTS


def test_a_duplicate_key_names_the_key_and_the_file(tmp_path):
    path = write(tmp_path, "dup.yaml", SCENARIO + "duration_s: 2.0\n")
    refused(run_scenario(tmp_path, path), str(path), "duplicate key 'duration_s'", "line 4")
    cfg = tmp_path / "cfg"
    shutil.copytree(config_dir(), cfg)
    plant = cfg / "plant.yaml"
    plant.write_text(plant.read_text().replace("        p_g0: 0.8", "        p_g0: 0.8\n        p_g0: 0.7"))
    res = vshp("run", "steady", "--out", str(tmp_path / "x"), env={"VSHP_CONFIG_DIR": str(cfg)})
    refused(res, str(plant), "duplicate key 'p_g0'")


@pytest.mark.parametrize(
    ("pair", "words"),
    [
        ("vsg.droop=" + "1" * 100_000, ["vsg.droop", "--set", "100000 characters"]),
        ("vsg.droop=" + "1" * 1000, ["vsg.droop", "--set", "more than 40 digits"]),
        ("vsg.droop=0." + "1" * 500, ["vsg.droop", "--set", "more than 40 digits"]),
        ("k" * 100_000 + "=1", ["--set", "key of 100000 characters"]),
        ("vsg.droop=" + "x" * 20_000, ["vsg.droop", "--set", "at most 10000"]),
        ("vsg droop=0.04", ["--set", "not a parameter key"]),
    ],
)
def test_long_set_values_and_keys_are_refused_quoting_at_most_100_characters(tmp_path, pair, words):
    res = vshp("run", "steady", "--out", str(tmp_path / "x"), "-q", "--set", pair)
    refused(res, *words, max_chars=400)
    assert tree(tmp_path) == []


def test_a_long_key_in_a_scenario_is_quoted_short(tmp_path):
    path = write(tmp_path, "key.yaml", SCENARIO + "parameters:\n  ? " + "k" * 100_000 + "\n  : 1\n")  # explicit key
    refused(run_scenario(tmp_path, path), "100000 characters", max_chars=400 + len(str(path)))


def test_the_yaml_reader_limits_in_process():
    import yaml

    from vshp_ros.config import load_yaml

    assert load_yaml("a: 1e-2\nb: [1, {c: 2}]\n") == {"a": 0.01, "b": [1, {"c": 2}]}
    for text, problem in (("a: 1\na: 2\n", "duplicate key 'a'"), ("{a: 1, a: 2}", "duplicate key"),
                          ("a: &x 1\nb: *x\n", "anchors"), ("b: *x\n", "aliases"),
                          ("a: {<<: {b: 1}}\n", "merge"), ("[" * 40 + "]" * 40, "nested"),
                          ("a: " + "9" * 41, "digits")):
        with pytest.raises(yaml.YAMLError, match=problem):
            load_yaml(text)


def test_a_dumped_config_reads_back_even_with_a_value_used_twice(tmp_path):
    from vshp_ros.config import Config, resolve

    _, cfg = resolve("steady")
    shared = [1.0, 1.0, 1.0, 1.0]
    cfg.set("kalman_filter.r_diag", shared, "--set")
    cfg.set("kalman_filter.p0_diag", shared, "--set")  # one object twice: a plain dump writes an alias
    cfg.dump(tmp_path / "params.yaml")
    back = Config.from_params_file(tmp_path / "params.yaml")
    assert back.sections["kalman_filter"]["p0_diag"] == shared


# -- item 2: physical plausibility at load ------------------------------------------------------
@pytest.mark.parametrize(
    ("pair", "words"),
    [
        ("plant.rating.s_v_mva=1e-300", ["plant.rating.s_v_mva", "--set", "out of range"]),
        ("vsg.droop=1e-12", ["vsg.droop", "--set", "out of range"]),
        ("plant.waterway.c_s_s=1e300", ["plant.waterway.c_s_s", "--set", "out of range"]),
        ("plant.converter.p_max=1e300", ["plant.converter.p_max", "--set", "out of range"]),
        ("plant.optimal_speed.slope_above=-100", ["plant.optimal_speed.slope_above", "--set"]),
        ("plant.optimal_speed.knots_omega=[-1.0,-0.5]", ["plant.optimal_speed.knots_omega[0]", "--set"]),
        ("plant.servo.g_ref_max=0.5", ["plant.optimal_speed", "end stops"]),
        ("plant.generator.h_s=1e9", ["plant.generator.h_s", "--set"]),
        ("tso.h_g_s=1e-3", ["tso.h_g_s", "--set"]),
        ("kalman_filter.r_diag=[-1,1,1,1]", ["kalman_filter.r_diag[0]", "(from --set)"]),
        ("plant_simulator.period_s=5", ["plant_simulator.period_s", "(from --set)", "pll_estimator.period_s"]),
        ("plant_simulator.period_s=1000", ["plant_simulator.period_s", "(from --set)", "<= 10 s"]),  # NodeSettings
        ("pll_estimator.period_s=0.015", ["pll_estimator.period_s", "(from --set)", "base tick"]),
    ],
)
def test_absurd_values_are_refused_naming_the_key_and_where_it_came_from(tmp_path, pair, words):
    res = vshp("run", "load-step-1pct", "--out", str(tmp_path / "x"), "-q", "--set", pair)
    refused(res, *words)
    assert tree(tmp_path) == []


@pytest.mark.parametrize(
    ("value_mw", "words"), [("1.0e9", ["events[0].value_mw", "out of range"]),
                            ("5000.0", ["events[0].value_mw", "whole generation"])],
)
def test_a_load_step_larger_than_the_grid_is_refused(tmp_path, value_mw, words):
    path = write(tmp_path, "step.yaml", SCENARIO + "events:\n  - {t_s: 0.0, kind: load_step, target: bus7, "
                 f"value_mw: {value_mw}, fraction: 0.0}}\n")
    refused(run_scenario(tmp_path, path), *words, str(path))


def test_every_shipped_scenario_and_study_variant_is_inside_the_ranges():
    from vshp_ros.config import list_scenarios, read_yaml, resolve
    from vshp_ros.nodes.registry import create_nodes

    for name in list_scenarios():
        scenario, cfg = resolve(name)
        assert create_nodes(cfg, scenario)
    variants = read_yaml(ROOT / "config" / "studies" / "mpc-variants.yaml")["variants"]
    for overrides in variants.values():
        scenario, cfg = resolve("gen-trip-mpc", overrides)
        assert create_nodes(cfg, scenario)


def test_an_incomplete_params_file_is_named_as_the_params_file(tmp_path):
    from vshp_ros.config import resolve

    _, cfg = resolve("steady")
    cfg.sections.pop("/**")
    params = tmp_path / "params.yaml"
    cfg.dump(params)
    res = vshp("node", "plant_simulator", "--params-file", str(params), "--duration", "0.1", env=dds_env())
    line = refused(res, "'plant'", f"--params-file {params}")
    assert "config/" not in line.split(":")[1]  # the origin is the file, not config/
    assert tree(tmp_path) == ["params.yaml"]


# -- item 3: early checks ----------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["long name", "long path", "lock is a folder"])
def test_an_out_that_cannot_be_written_is_refused_before_the_run(tmp_path, kind):
    if kind == "long name":
        out, words = tmp_path / ("x" * 250), ["--out", ".partial", "at most 255"]
    elif kind == "long path":
        out, words = tmp_path / ("x/" * 3000), ["--out", "a path of"]
    else:
        out, words = tmp_path / "run", ["--out", "run.lock", "is a folder"]
        (tmp_path / "run.lock").mkdir()
    res = vshp("run", "steady", "--out", str(out), "--duration", "0.1", "-q")
    refused(res, *words)
    assert tree(tmp_path) == (["run.lock"] if kind == "lock is a folder" else [])


@pytest.mark.parametrize(("report", "words"), [("/proc/vshp-x.json", ["--report", "cannot be written"]),
                                               ("{tmp}/missing/r.json", ["--report", "does not exist"]),
                                               ("{tmp}", ["--report", "is a folder"])])
def test_a_node_report_that_cannot_be_written_is_refused_before_the_node_runs(tmp_path, report, words):
    res = vshp("node", "plant_simulator", "--duration", "0.1", "--report", report.format(tmp=tmp_path),
               env=dds_env())
    refused(res, *words)
    assert tree(tmp_path) == []


def test_a_running_runs_out_is_said_to_be_in_use_not_failed(tmp_path):
    """The state a concurrent in-process run leaves while it runs: `<out>.partial/` and a lock
    held by a live process."""
    out = tmp_path / "run"
    (tmp_path / "run.partial").mkdir()
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (tmp_path / "run.lock").write_text(json.dumps({"pid": holder.pid, "host": socket.gethostname()}))
        res = vshp("run", "steady", "--out", str(out), "--duration", "0.1", "-q")
        line = refused(res, "--out", "in use by a running run", str(holder.pid))
        assert "failed" not in line
    finally:
        holder.kill()
        holder.wait()
    assert tree(tmp_path) == ["run.lock", "run.partial"]


CYCLONE_BAD = {
    "interface": ('<CycloneDDS><Domain><General><Interfaces><NetworkInterface name="vshp-no-such-if0"/>'
                  "</Interfaces></General></Domain></CycloneDDS>", "vshp-no-such-if0"),
    "root": ("<Foo><Domain/></Foo>", "Foo: unknown element"),
    "element": ("<CycloneDDS><Domain><Bogus>1</Bogus></Domain></CycloneDDS>", "Bogus: unknown element"),
}


@pytest.mark.parametrize("case", sorted(CYCLONE_BAD))
@pytest.mark.parametrize("inline", [True, False])
def test_a_cyclone_config_cyclone_refuses_is_exit_2_before_any_process(tmp_path, case, inline):
    xml, reason = CYCLONE_BAD[case]
    fixture = tmp_path / "cyclone.xml"
    fixture.write_text(xml)
    uri = xml if inline else f"file://{fixture}"
    out = tmp_path / "runs" / "x"
    res = vshp("run", "steady", "--backend", "dds", "--out", str(out), "--duration", "0.1", "-q",
               env={**dds_env(), "CYCLONEDDS_URI": uri})
    refused(res, "CYCLONEDDS_URI", "Cyclone DDS refuses", reason, max_chars=600)
    assert tree(tmp_path) == ["cyclone.xml"]


def test_a_huge_cyclone_file_is_refused_unread(tmp_path):
    big = tmp_path / "big.xml"
    with big.open("w") as f:  # sparse: 2 GB of nothing
        f.write("<CycloneDDS>")
        f.seek(2 * 10**9)
        f.write("</CycloneDDS>")
    res = vshp("run", "steady", "--backend", "dds", "--out", str(tmp_path / "x"), "--duration", "0.1", "-q",
               env={**dds_env(), "CYCLONEDDS_URI": f"file://{big}"})
    refused(res, "CYCLONEDDS_URI", "larger than 1 MB")
    big.unlink()
    assert tree(tmp_path) == []


def test_a_configuration_cyclone_accepts_is_accepted(tmp_path):
    from vshp_ros.transport.backend import check_cyclonedds_uri

    env = dds_env()
    fragment = ('<General><Interfaces><NetworkInterface name="lo"/></Interfaces><AllowMulticast>false'
                '</AllowMulticast></General><Discovery><Peers><Peer address="localhost"/></Peers></Discovery>')
    check_cyclonedds_uri({**env, "CYCLONEDDS_URI": fragment})  # an inline fragment, no root: Cyclone takes it
    whole = f"<?xml version='1.0'?><CycloneDDS><Domain>{fragment}</Domain></CycloneDDS>"
    check_cyclonedds_uri({**env, "CYCLONEDDS_URI": whole})
    check_cyclonedds_uri(env)  # the loopback file of the tests

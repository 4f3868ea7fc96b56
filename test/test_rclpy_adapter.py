"""The rclpy adapter's pure-Python parts, which run without ROS: parameters <-> Config, the
field copy to rosidl-like classes, the entry points' message where rclpy is missing, the
launcher's refusal, and the launch file being loadable."""

from __future__ import annotations

import array
import ast
import dataclasses
import importlib
import importlib.util
import re
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import yaml
from msg_samples import sample

from vshp_ros import messages as m
from vshp_ros.config import SHARED, Config, flatten, resolve
from vshp_ros.nodes import registry
from vshp_ros.nodes.registry import ALL_NODES, create_node
from vshp_ros.paths import config_dir
from vshp_ros.settings.base import SettingsError
from vshp_ros.transport import rclpy_entry
from vshp_ros.transport.rclpy_adapter import convert, params

REPO = Path(__file__).resolve().parents[1]
CONFIG_FILES = sorted(config_dir().glob("*.yaml"))
HAVE_RCLPY = importlib.util.find_spec("rclpy") is not None
no_rclpy = pytest.mark.skipif(HAVE_RCLPY, reason="checks the behaviour where rclpy is missing")


def settings_of(node) -> object:
    """Everything a node was configured with (its settings dataclasses), for comparison."""
    return {k: v for k, v in vars(node).items() if dataclasses.is_dataclass(v)}


def as_rclpy_gives_them(flat: dict) -> dict:
    """Parameter values as rclpy hands them over: arrays as array.array / lists of its type."""
    out = {}
    for name, value in flat.items():
        if isinstance(value, list) and value and all(isinstance(v, float) for v in value):
            value = array.array("d", value)
        out[name] = value
    return out


# -- parameters -------------------------------------------------------------------------------
def test_flatten_and_unflatten_round_trip_every_config_file():
    for path in CONFIG_FILES:
        for section, body in yaml.safe_load(path.read_text()).items():
            tree = body["ros__parameters"]
            flat = flatten(tree, empty_groups=False)
            assert all("." not in k or k.split(".")[0] in tree for k in flat)
            assert params.unflatten(flat) == tree, (path.name, section)
    flat = flatten(Config.load().sections[SHARED], empty_groups=False)
    assert flat["plant.waterway.c_s_s"] == 25.0
    assert flat["grid.units.G2.h_s"] == 6.5
    assert flat["plant.optimal_speed.knots_p_g"] == [0.73, 0.85]


def test_every_config_value_can_be_a_ros2_parameter():
    problems = {}
    for path in CONFIG_FILES:
        for section, body in yaml.safe_load(path.read_text()).items():
            for name, value in flatten(body["ros__parameters"], empty_groups=False).items():
                problem = params.ros_parameter_problem(value)
                if problem:
                    problems[f"{path.name}:{section}.{name}"] = problem
    assert problems == {}
    assert params.ros_parameter_problem([1, 2.5]) is not None
    assert params.ros_parameter_problem([]) is not None
    assert params.ros_parameter_problem(None) is not None
    assert params.ros_parameter_problem({"a": 1}) is not None
    assert params.ros_parameter_problem([True, False]) is None


@pytest.mark.parametrize("name", ALL_NODES)
def test_parameters_from_the_config_files_rebuild_the_same_settings(name):
    scenario, cfg = resolve("gen-trip-pid" if name == "pid_governor" else "load-step-1pct")
    flat = as_rclpy_gives_them(params.parameters_from_files(CONFIG_FILES, name))
    flat.update(use_sim_time=True, start_type_description_service=True)  # rclpy's own
    flat["runtime.scenario"] = "load-step-4pct"
    # the other nodes' sections (e.g. the plant's tick) come from `base`; poison the shared and
    # own sections there to prove they are rebuilt from the parameters alone
    base = Config.load()
    base.sections[SHARED] = {"plant": {}, "grid": {}, "tso": {}, "vsg": {}}
    base.sections[name] = {k: None for k in base.sections[name]}
    rebuilt, runtime = params.config_from_parameters(name, flat, base)
    assert rebuilt.sections[SHARED] == cfg.sections[SHARED]
    assert rebuilt.sections[name] == cfg.sections[name]
    assert settings_of(create_node(name, rebuilt, scenario)) == settings_of(create_node(name, cfg, scenario))
    assert rebuilt.shared() == cfg.shared()
    assert runtime.scenario == "load-step-4pct" and runtime.clock == "sync"


def test_only_the_nodes_own_and_shared_sections_reach_it():
    flat = params.parameters_from_files(CONFIG_FILES, "vsg_controller")
    assert "period_s" in flat and "vsg.droop" in flat
    assert not any(k.startswith(("horizon.", "noise.", "pll.")) for k in flat)
    assert flat["period_s"] == 0.01


def test_a_section_without_parameters_falls_back_to_the_config_folder():
    flat = params.parameters_from_files([config_dir() / "plant.yaml"], "vsg_controller")  # no own section
    cfg, _ = params.config_from_parameters("vsg_controller", flat)
    assert cfg.sections["vsg_controller"] == Config.load().sections["vsg_controller"]


def test_unknown_or_mistyped_parameters_fail_with_their_name():
    flat = params.parameters_from_files(CONFIG_FILES, "vsg_controller")
    with pytest.raises(SettingsError, match=r"'priod_s'.*unknown parameter for vsg_controller"):
        params.config_from_parameters("vsg_controller", {**flat, "priod_s": 0.01})
    with pytest.raises(SettingsError, match=r"runtime\.clock"):
        params.config_from_parameters("vsg_controller", {**flat, "runtime.clock": "fast"})
    with pytest.raises(SettingsError, match=r"runtime\.rtf.*expected a number"):
        params.config_from_parameters("vsg_controller", {**flat, "runtime.rtf": "quick"})
    with pytest.raises(SettingsError, match=r"runtime\.bogus"):
        params.config_from_parameters("vsg_controller", {**flat, "runtime.bogus": 1})
    # a value out of range is caught by the settings classes, naming the ROS 2 parameter
    cfg, _ = params.config_from_parameters("vsg_controller", {**flat, "vsg.droop": -1.0})
    scenario, _ = resolve("load-step-1pct")
    with pytest.raises(SettingsError, match=r"vsg\.droop.*ROS 2 parameter"):
        create_node("vsg_controller", cfg, scenario)


def test_runtime_settings_parse_and_convert_ints():
    rt = params.runtime_settings({"clock": "realtime", "rtf": 2, "duration_s": 3, "progress": True})
    assert rt.clock == "realtime" and rt.rtf == 2.0 and isinstance(rt.rtf, float) and rt.progress
    with pytest.raises(SettingsError, match=r"runtime\.progress"):
        params.runtime_settings({"progress": 1})


def test_scenario_overrides_file_lands_in_the_right_sections(tmp_path):
    path = params.write_scenario_overrides("load-step-4pct", tmp_path / "o.yaml")
    body = yaml.safe_load(path.read_text())
    assert body == {SHARED: {"ros__parameters": {"vsg": {"droop": 0.04}, "runtime": {"scenario": "load-step-4pct"}}}}
    steady = yaml.safe_load(params.write_scenario_overrides("steady", tmp_path / "s.yaml").read_text())
    assert steady == {SHARED: {"ros__parameters": {"runtime": {"scenario": "steady"}}}}
    # config files, then the overrides (later wins), as ros2 launch passes them
    _, cfg = resolve("load-step-4pct")
    flat = params.parameters_from_files([*CONFIG_FILES, path], "vsg_controller")
    rebuilt, _ = params.config_from_parameters("vsg_controller", flat)
    assert rebuilt.shared().vsg == cfg.shared().vsg
    assert rebuilt.shared().vsg.droop == 0.04


def test_overrides_of_a_nodes_own_section_go_to_that_node():
    cfg = Config.load()
    doc = params.overrides_document(cfg, {"mpc_controller.slack.omega_min": 0.85, "vsg.k_d_s": 5.0})
    assert doc == {"/**/mpc_controller": {"ros__parameters": {"slack": {"omega_min": 0.85}}},
                   SHARED: {"ros__parameters": {"vsg": {"k_d_s": 5.0}}}}
    with pytest.raises(SettingsError, match="unknown"):
        params.overrides_document(Config.load(), {"vsg.drop": 0.04})


def test_unflatten_refuses_a_name_that_is_both_value_and_group():
    with pytest.raises(SettingsError, match="both a parameter and a group"):
        params.unflatten({"a.b": 1, "a": 2})


# -- message conversion -----------------------------------------------------------------------
class RosidlLike:
    """Stands in for a rosidl-generated message class: underscore slots behind properties whose
    setters check types the way rosidl's do (float fields take float, int fields int, sequences
    a Sequence of the element type, fixed arrays exactly their length)."""


def rosidl_like_classes() -> tuple[convert.Resolver, dict[str, type]]:
    classes: dict[str, type] = {}
    dtypes = {"float64": float, "float32": float, "int32": int, "uint32": int, "string": str, "bool": bool}

    def make(typename: str) -> type:
        _, fields = m.typestore().fielddefs[typename]
        namespace: dict = {"__slots__": tuple(f"_{n}" for n, _ in fields), "TYPE": typename}

        def prop(name, kind, spec):
            def get(self):
                return getattr(self, f"_{name}")

            def put(self, value):
                if kind.name == "BASE":
                    want = dtypes[spec[0]]
                    assert type(value) is want, (name, value)
                elif kind.name == "NAME":
                    assert type(value) is resolve(spec), (name, value)
                else:
                    (_, (base, _)), size = spec
                    assert isinstance(value, list) and all(type(v) is dtypes[base] for v in value), (name, value)
                    if kind.name == "ARRAY":
                        assert len(value) == size
                        value = np.array(value, dtype=np.float64)  # rosidl keeps fixed arrays as numpy
                    else:
                        value = array.array("d", value)  # and sequences as array.array
                setattr(self, f"_{name}", value)
            return property(get, put)

        for name, (kind, spec) in fields:
            namespace[name] = prop(name, kind, spec)
        return type(typename.rsplit("/", 1)[-1], (RosidlLike,), namespace)

    def resolve(typename: str) -> type:
        if typename not in classes:
            classes[typename] = make(typename)
        return classes[typename]

    return resolve, classes


TYPES = [m.CLOCK, *m.msg_definitions()]


@pytest.mark.parametrize("typename", TYPES)
def test_field_copy_round_trips_every_message_type(typename):
    resolve, classes = rosidl_like_classes()
    msg = sample(typename, t=4.25)
    ros = convert.to_ros(msg, resolve)
    assert type(ros) is classes[typename]
    back = convert.from_ros(ros, typename)
    assert type(back) is m.msg_class(typename)
    assert m.serialize(back) == m.serialize(msg)


def test_field_copy_of_nested_and_array_fields():
    resolve, classes = rosidl_like_classes()
    msg = m.make(m.HYDRAULIC_ESTIMATE, 2.5, g=0.9, covariance=np.arange(16.0))
    ros = convert.to_ros(msg, resolve)
    assert type(ros.header) is classes["std_msgs/msg/Header"]
    assert type(ros.header.stamp) is classes["builtin_interfaces/msg/Time"]
    assert (ros.header.stamp.sec, ros.header.stamp.nanosec) == (2, 500_000_000)
    assert ros.g == 0.9 and list(ros.covariance) == list(range(16))
    diag = convert.from_ros(convert.to_ros(sample(m.MPC_DIAGNOSTICS, t=4.25), resolve), m.MPC_DIAGNOSTICS)
    assert isinstance(diag.predicted_omega, np.ndarray) and diag.predicted_omega.dtype == np.float64


# -- without rclpy ------------------------------------------------------------------------------
@no_rclpy
@pytest.mark.parametrize("name", ALL_NODES)
def test_entry_points_say_how_to_run_the_node_without_ros(name, capsys):
    with pytest.raises(SystemExit) as exit_info:
        getattr(rclpy_entry, name)()
    assert exit_info.value.code == rclpy_entry.EXIT_NO_ROS
    err = capsys.readouterr().err
    assert "rclpy is not available" in err
    assert f"vshp node {name} --backend dds" in err


def _setup_py_namespace() -> dict:
    """setup.py's module namespace without running setup() (its registry_nodes() parses the
    registry file; setup.py must not import the package)."""
    source = (REPO / "setup.py").read_text().split("\nsetup(", 1)[0]
    namespace = {"__file__": str(REPO / "setup.py"), "__name__": "setup_py"}
    exec(compile(source, "setup.py", "exec"), namespace)
    return namespace


def test_setup_py_reads_its_console_scripts_from_the_node_registry():
    assert _setup_py_namespace()["NODES"] == list(registry.NODES) == list(ALL_NODES)
    for name in ALL_NODES:
        assert callable(getattr(rclpy_entry, name))
        assert getattr(rclpy_entry, name).__name__ == name


def test_setup_py_reads_the_registry_without_importing_the_package():
    code = ("import runpy, sys; sys.argv = ['setup.py', '--name']; runpy.run_path('setup.py', run_name='__main__');"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('vshp_ros', 'numpy', 'scipy', 'yaml'));"
            "assert not bad, bad")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "vshp_ros"


def test_every_registry_node_has_its_settings_yaml_and_module():
    cfg = Config.load()
    for name, e in registry.ENTRIES.items():
        assert (REPO / "config" / e.yaml).is_file(), e.yaml
        assert f"/**/{name}" in yaml.safe_load((REPO / "config" / e.yaml).read_text()), e.yaml  # any namespace
        assert callable(importlib.import_module(e.module).create)
        cfg.node(name, e.settings_class())  # the YAML section builds the settings class
    assert set(registry.CONTROLLERS) == {"mpc", "pid"}


def test_the_scenario_controller_choices_are_the_registry_controllers(tmp_path):
    from vshp_ros.settings.scenario import ScenarioSettings

    meta = next(f.metadata for f in dataclasses.fields(ScenarioSettings) if f.name == "controller")
    assert meta["choices"] == (*registry.CONTROLLERS, registry.NO_CONTROLLER)
    assert registry.node_names(types.SimpleNamespace(controller="pid"))[3] == "pid_governor"
    assert registry.node_names(types.SimpleNamespace(controller="none")) == ["plant_simulator"]
    with pytest.raises(ValueError, match="unknown controller 'lqr'"):
        registry.node_names(types.SimpleNamespace(controller="lqr"))


def test_every_package_folder_is_installed():
    """setup.py's find_packages installs only folders with an __init__.py: a folder of modules
    without one (settings/ was) is missing from colcon and non-editable pip installs (issue 9,
    item 1). .ci/run also installs non-editably and runs `vshp run steady`."""
    from setuptools import find_packages

    installed = set(find_packages(str(REPO), include=["vshp_ros", "vshp_ros.*"]))
    folders = {".".join(p.parent.relative_to(REPO).parts) for p in (REPO / "vshp_ros").rglob("*.py")}
    assert folders <= installed, sorted(folders - installed)


def test_docs_run_vshp_in_a_colcon_workspace_through_ros2_run():
    """In a colcon workspace `vshp` is in lib/vshp_ros, not on PATH (issue 9, item 4): every
    rclpy-backend `vshp` command of docs/ros2.md is `ros2 run vshp_ros vshp ...`, and colcon
    installs the `vshp` console script there."""
    text = (REPO / "docs" / "ros2.md").read_text()
    spans = re.findall(r"```(?:bash|sh)\n(.*?)```", text, re.S) + re.findall(r"`([^`\n]+)`", text)
    commands = [line.strip() for span in spans for line in span.splitlines()]
    rclpy_runs = [c for c in commands if re.search(r"(^|\s)vshp \w", c) and "--backend rclpy" in c]
    assert rclpy_runs
    assert all(re.search(r"ros2 run vshp_ros vshp \w", c) for c in rclpy_runs), rclpy_runs
    assert "ros2 run vshp_ros vshp scenarios" in commands
    assert "install_scripts=$base/lib/vshp_ros" in (REPO / "setup.cfg").read_text()
    assert "vshp = vshp_ros.cli:main" in (REPO / "setup.py").read_text()


def test_vshp_params_reads_the_settings_classes_of_the_registry():
    from vshp_ros.paramdoc import parameter_table

    for name in ALL_NODES:
        table = parameter_table(name)
        assert table.startswith(f"[{name}]") and f"{name}.period_s" in table


@no_rclpy
def test_python_m_entry_fails_cleanly():
    proc = subprocess.run([sys.executable, "-m", "vshp_ros.transport.rclpy_entry", "plant_simulator",
                           "--ros-args", "--params-file", "config/plant.yaml"], cwd=REPO,
                          capture_output=True, text=True)
    assert proc.returncode == rclpy_entry.EXIT_NO_ROS
    assert "vshp node plant_simulator --backend dds" in proc.stderr
    assert "Traceback" not in proc.stderr


@no_rclpy
def test_vshp_run_backend_rclpy_says_what_is_missing(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "vshp_ros.cli", "run", "load-step-1pct", "--backend", "rclpy",
                           "--duration", "0.1", "--out", str(tmp_path / "run"), "-q"], cwd=REPO,
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "rclpy backend needs ROS 2 Jazzy" in proc.stderr and "--backend dds" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "run").exists() and not (tmp_path / "run.partial").exists()


def test_launcher_commands_pass_parameters_the_ros_way(tmp_path):
    from vshp_ros.transport.rclpy_adapter import launcher

    cmd = launcher.command("vsg_controller", tmp_path / "params.yaml",
                           {"scenario": "load-step-1pct", "rtf": 1.0, "progress": False})
    assert cmd[1:5] == ["-m", "vshp_ros.transport.rclpy_entry", "vsg_controller", "--ros-args"]
    assert cmd[cmd.index("--params-file") + 1] == str(tmp_path / "params.yaml")
    ps = [cmd[i + 1] for i, a in enumerate(cmd) if a == "-p"]
    assert ps == ["use_sim_time:=false", "runtime.scenario:=load-step-1pct", "runtime.rtf:=1.0",
                  "runtime.progress:=false"]
    realtime = launcher.command("vsg_controller", tmp_path / "params.yaml", {"clock": "realtime"})
    assert realtime[realtime.index("-p") + 1] == "use_sim_time:=true"  # nodes follow /clock
    # every runtime.* name the launcher passes is one the nodes know
    known = {f.name for f in dataclasses.fields(params.RuntimeSettings)}
    assert {"scenario", "clock", "rtf", "duration_s", "config_dir", "diagnostics_dir", "bag_path",
            "expect_recorder", "progress"} <= known


# -- the launch file ----------------------------------------------------------------------------
LAUNCH = REPO / "launch" / "vshp.launch.py"


def test_launch_file_compiles_and_declares_its_arguments():
    source = LAUNCH.read_text()
    tree = ast.parse(source)
    compile(tree, str(LAUNCH), "exec")
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description" for n in tree.body)
    arguments = next(n.value for n in tree.body if isinstance(n, ast.Assign)
                     and getattr(n.targets[0], "id", None) == "ARGUMENTS")
    declared = {k.value: v.elts[0].value for k, v in zip(arguments.keys, arguments.values, strict=True)}
    assert declared["scenario"] == "load-step-1pct"
    assert {"clock", "record", "duration"} <= set(declared)
    assert "use_sim_time" in source and '"-s", "mcap"' in source
    # the runtime.* parameters the launch file sets are ones the nodes know
    known = {f.name for f in dataclasses.fields(params.RuntimeSettings)}
    used = {s.value.split(".", 1)[1] for s in ast.walk(tree)
            if isinstance(s, ast.Constant) and isinstance(s.value, str) and s.value.startswith("runtime.")}
    assert used and used <= known


def test_launch_file_builds_its_description_where_launch_is_installed():
    pytest.importorskip("launch_ros")
    pytest.importorskip("ament_index_python")
    spec = importlib.util.spec_from_file_location("vshp_launch", LAUNCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    names = [getattr(e, "name", None) for e in description.entities]
    assert "scenario" in names and "record" in names


# -- the launcher's process handling (with plain Python children, no ROS) ------------------------
def test_launcher_relays_the_plants_progress_and_keeps_its_other_output(tmp_path):
    from vshp_ros.transport.rclpy_adapter import launcher
    from vshp_ros.transport.supervisor import Supervisor

    script = ("import time; print('VSHP_PROGRESS 1 2', flush=True); print('plant says hello', flush=True); "
              "time.sleep(0.1); print('VSHP_PROGRESS 2 2', flush=True)")
    seen: list[tuple[int, int]] = []
    with Supervisor() as sup:
        plant = sup.start("plant_simulator", [sys.executable, "-c", script], tmp_path / "plant.log", protocol=True)
        launcher.follow(sup, plant, lambda k, n: seen.append((k, n)), limit_s=60.0)
    assert seen == [(1, 2), (2, 2)]
    assert "plant says hello" in (tmp_path / "plant.log").read_text()


def test_launcher_fails_the_run_naming_the_process_that_died(tmp_path):
    from vshp_ros.transport.rclpy_adapter import launcher
    from vshp_ros.transport.supervisor import LaunchError, Supervisor

    with Supervisor(sigterm_timeout_s=1.0, sigkill_timeout_s=1.0) as sup:
        bad = sup.start("kalman_filter", [sys.executable, "-c", "import sys; print('boom: bad input', "
                                          "file=sys.stderr); sys.exit(3)"], tmp_path / "kf.log")
        plant = sup.start("plant_simulator", [sys.executable, "-c", "import time; time.sleep(60)"],
                          tmp_path / "plant.log", protocol=True)
        with pytest.raises(LaunchError, match=r"(?s)kalman_filter exited early \(exit status 3\).*boom"):
            launcher.follow(sup, plant, None, limit_s=60.0)
    assert bad.returncode == 3 and plant.returncode is not None  # stopped, no orphan left behind


def test_launcher_fails_a_process_left_running_after_the_plants_last_tick(tmp_path):
    from vshp_ros.transport.rclpy_adapter import launcher
    from vshp_ros.transport.supervisor import LaunchError, Supervisor

    with Supervisor(sigterm_timeout_s=1.0, sigkill_timeout_s=1.0) as sup:
        stuck = sup.start("kalman_filter", [sys.executable, "-c", "import time; time.sleep(60)"], tmp_path / "kf.log")
        plant = sup.start("plant_simulator", [sys.executable, "-c", "pass"], tmp_path / "plant.log", protocol=True)
        with pytest.raises(LaunchError, match=r"did not end after the plant's last tick.*kalman_filter"):
            launcher.follow(sup, plant, None, limit_s=60.0, finish_grace_s=0.5)
    assert plant.returncode == 0 and stuck.returncode is not None

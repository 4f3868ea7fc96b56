"""Parameter files and scenarios are validated on load with messages naming key and file."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml

from vshp_ros.config import Config, ConfigError, list_scenarios, load_scenario, resolve
from vshp_ros.paths import config_dir
from vshp_ros.settings.base import SettingsError
from vshp_ros.settings.nodes import PlantSimulatorSettings


@pytest.fixture
def config_copy(tmp_path: Path) -> Path:
    dest = tmp_path / "config"
    shutil.copytree(config_dir(), dest)
    return dest


def edit(folder: Path, file: str, path: list[str], value) -> None:
    data = yaml.safe_load((folder / file).read_text())
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    (folder / file).write_text(yaml.safe_dump(data))


SHARED = ["/**", "ros__parameters"]


def test_defaults_load(cfg):
    shared = cfg.shared()
    assert shared.vsg.k_p == pytest.approx(100.0)
    assert shared.h_grid_v == pytest.approx(25.35 * 900 / 350)
    assert shared.plant.turbine.psi == pytest.approx(0.8 / 1.2)
    assert cfg.node("plant_simulator", PlantSimulatorSettings).period_s == 0.01


@pytest.mark.parametrize(
    ("path", "value", "match"),
    [
        (SHARED + ["plant", "servo", "t_g_s"], -0.2, r"plant\.servo\.t_g_s.*out of range"),
        (SHARED + ["plant", "servo", "t_g_s"], "fast", r"plant\.servo\.t_g_s.*expected a number"),
        (SHARED + ["plant", "servo", "t_gs"], 0.2, r"plant\.servo\.t_gs.*unknown parameter.*did you mean"),
        (SHARED + ["plant", "waterway", "c_s_s"], 15.0, r"plant\.waterway\.c_s_s.*Thoma"),
        (SHARED + ["plant", "waterway", "f_p2"], KeyError, r"plant\.waterway\.f_p2.*missing"),
        (SHARED + ["vsg", "droop"], 0.0, r"vsg\.droop.*out of range"),
        (SHARED + ["grid", "s_sys_mva"], 3000.0, r"grid\.s_sys_mva.*units' sum"),
        (["/**/plant_simulator", "ros__parameters", "substeps"], 2.5, r"plant_simulator\.substeps.*integer"),
    ],
)
def test_bad_values_name_the_key_and_the_file(config_copy, path, value, match):
    edit(config_copy, "plant.yaml", path, value)
    cfg = Config.load(config_copy)
    with pytest.raises(SettingsError, match=match) as err:
        cfg.shared()
        cfg.node("plant_simulator", PlantSimulatorSettings)
    assert "plant.yaml" in str(err.value)


def test_not_a_parameter_file(config_copy):
    (config_copy / "broken.yaml").write_text("plant_simulator: {period_s: 0.01}\n")
    with pytest.raises(ConfigError, match=r"broken\.yaml.*ros__parameters"):
        Config.load(config_copy)


def test_invalid_yaml(config_copy):
    (config_copy / "broken.yaml").write_text("a: [1, 2\n")
    with pytest.raises(ConfigError, match=r"broken\.yaml.*not valid YAML"):
        Config.load(config_copy)


def test_overrides_apply_and_typos_fail():
    _, cfg = resolve("open-loop-load-step", {"vsg.droop": 0.04})
    assert cfg.shared().vsg.k_p == pytest.approx(25.0)
    with pytest.raises(SettingsError, match=r"vsg\.drop"):
        resolve("open-loop-load-step", {"vsg.drop": 0.04})
    with pytest.raises(SettingsError, match="unknown parameter group 'vgs'"):
        resolve("open-loop-load-step", {"vgs.droop": 0.04})
    with pytest.raises(SettingsError, match=r"vsg\.droop.*--set"):  # resolve validates the shared section
        resolve("open-loop-load-step", {"vsg.droop": -1})


def test_scenarios_of_the_design_exist():
    names = set(list_scenarios())
    assert {"steady", "load-step-1pct", "load-step-4pct", "load-step-tight-omega", "gen-trip-mpc",
            "gen-trip-pid"} <= names
    trip = load_scenario("gen-trip-mpc")
    assert trip.events[0].kind == "unit_trip" and trip.events[0].fraction == 0.5
    step = load_scenario("load-step-1pct")
    assert [(e.t_s, e.value_mw) for e in step.events] == [(0.0, -160.0), (60.0, 160.0)]


def test_bad_scenario_file(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("description: x\nduration_s: 10\ncontroller: fuzzy\n")
    with pytest.raises(SettingsError, match=r"controller.*bad\.yaml.*not one of"):
        load_scenario(str(path))
    with pytest.raises(ConfigError, match="unknown scenario 'nope'"):
        load_scenario("nope")

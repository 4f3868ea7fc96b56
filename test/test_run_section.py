"""The run section (settings/run.py, issue 18 item 4): the base tick and the transport
settings sit in `run`, validated on load; their old places keep working as aliases."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from vshp_ros.config import Config, ConfigError, resolve
from vshp_ros.paramdoc import parameter_table
from vshp_ros.paths import config_dir
from vshp_ros.settings.base import SettingsError
from vshp_ros.settings.transport import DdsTransportSettings

OLD_TRANSPORT = """dds_transport:
  ros__parameters:
    sync_timeout_s: 3.0
    max_sync_timeouts: 2
    foreign_inputs: fail
    recorder_flush_s: 0.5
    realtime_gc: idle
    restart: {enabled: true, delay_s: 1.0, max_restarts: 3, nodes: [kalman_filter]}
"""


@pytest.fixture
def old_layout(tmp_path: Path) -> Path:
    """A config folder as it was: the tick as plant_simulator.period_s, a dds_transport section."""
    dest = tmp_path / "config"
    shutil.copytree(config_dir(), dest)
    (dest / "run.yaml").unlink()
    (dest / "transport.yaml").write_text(OLD_TRANSPORT)
    plant = (dest / "plant.yaml").read_text()
    (dest / "plant.yaml").write_text(plant.replace("  ros__parameters:\n    substeps:",
                                                   "  ros__parameters:\n    period_s: 0.02\n    substeps:"))
    return dest


def test_the_run_section_holds_the_tick_and_the_transport():
    cfg = Config.load()
    run = cfg.run()
    assert run.base_tick_s == cfg.base_tick_s() == 0.01
    assert run.dds_transport.foreign_inputs == "warn" and run.dds_transport.restart.max_restarts == 3
    assert cfg.get("plant_simulator.period_s") == 0.01  # the plant's period mirrors it
    assert cfg.origin("run.base_tick_s").endswith("run.yaml")


def test_old_keys_are_aliases_of_the_run_section():
    _, cfg = resolve("load-step-1pct", {"dds_transport.foreign_inputs": "fail", "dds_transport.restart.delay_s": 2.0,
                                        "plant_simulator.period_s": 0.02})
    run = cfg.run()
    assert run.dds_transport.foreign_inputs == "fail" and run.dds_transport.restart.delay_s == 2.0
    assert run.base_tick_s == cfg.base_tick_s() == cfg.get("plant_simulator.period_s") == 0.02
    assert cfg.node("dds_transport", DdsTransportSettings) == run.dds_transport
    assert cfg.origin("run.dds_transport.foreign_inputs") == "--set" == cfg.origin("run.base_tick_s")
    _, cfg = resolve("load-step-1pct", {"run.base_tick_s": 0.02, "run.dds_transport.max_sync_timeouts": 4})
    assert cfg.get("plant_simulator.period_s") == 0.02 and cfg.get("dds_transport.max_sync_timeouts") == 4


def test_an_old_config_folder_still_loads(old_layout):
    cfg = Config.load(old_layout)
    assert cfg.run().dds_transport.foreign_inputs == "fail" and cfg.run().dds_transport.sync_timeout_s == 3.0
    assert cfg.base_tick_s() == 0.02 and cfg.origin("run.base_tick_s").endswith("plant.yaml")
    assert cfg.has_section("dds_transport") and "dds_transport" not in cfg.sections


def test_the_tick_set_twice_differently_is_refused(old_layout):
    (old_layout / "run.yaml").write_text("run:\n  ros__parameters:\n    base_tick_s: 0.01\n")
    with pytest.raises(ConfigError, match=r"base tick is set twice.*run\.base_tick_s = 0\.01.*"
                                          r"plant_simulator\.period_s = 0\.02"):
        Config.load(old_layout)


@pytest.mark.parametrize(("key", "value", "words"), [
    ("run.base_tick_s", 1000.0, ["run.base_tick_s", "(from --set)", "<= 10 s"]),
    ("plant_simulator.period_s", -1.0, ["plant_simulator.period_s", "(from --set)", "> 0 s"]),
    ("run.base_tick_s", 0.03, ["run.base_tick_s", "a base tick of 0.03 s", "pll_estimator.period_s", "(from --set)"]),
    ("dds_transport.foreign_inputs", "loud", ["run.dds_transport.foreign_inputs", "not one of warn, fail"]),
])
def test_a_bad_run_value_names_the_key_as_written(key, value, words):
    with pytest.raises(SettingsError) as err:
        _, cfg = resolve("load-step-1pct", {key: value})
        cfg.settings_of("pll_estimator")
    for w in words:
        assert w in str(err.value), (w, str(err.value))


def test_vshp_params_lists_the_run_section():
    table = parameter_table("run")
    assert "run.base_tick_s" in table and "run.dds_transport.foreign_inputs" in table
    assert parameter_table("dds_transport").splitlines()[1].split()[0] == "run.dds_transport.sync_timeout_s"
    assert "alias" in next(line for line in parameter_table("plant_simulator").splitlines()
                       if "plant_simulator.period_s" in line)

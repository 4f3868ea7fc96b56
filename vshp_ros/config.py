"""Load the ROS 2 parameter YAML of config/, apply scenario and command-line overrides, and
turn sections into typed, validated settings.

Parameter keys are dotted: `plant.waterway.c_s_s`, `vsg.droop` (the shared `/**` section) or
`mpc_controller.solver` (a node's own section). The same keys serve scenario files and
`vshp run --set KEY=VALUE`.
"""

from __future__ import annotations

import copy
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .errors import InputError
from .paths import config_dir, scenarios_dir
from .settings.base import SettingsError, build
from .settings.plant import SharedSettings
from .settings.scenario import ScenarioSettings

SHARED = "/**"


class ConfigError(InputError):
    """A config or scenario file cannot be read; the message names the file."""


_FLOAT_TAG = "tag:yaml.org,2002:float"


class Yaml12Loader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2 (core schema) floats: `1e-2`, `1E5`, `.5`, `-3.`
    are numbers (YAML 1.1 reads the first two as strings); `.inf` and `.nan` stay floats so
    that validation can name them. Integers and everything else resolve as in SafeLoader."""


Yaml12Loader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag != _FLOAT_TAG]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
Yaml12Loader.add_implicit_resolver(
    _FLOAT_TAG,
    re.compile(r"""^(?:[-+]?(?:[0-9]+\.[0-9]*(?:[eE][-+]?[0-9]+)?
                   |\.[0-9]+(?:[eE][-+]?[0-9]+)?
                   |[0-9]+[eE][-+]?[0-9]+)
                 |[-+]?\.(?:inf|Inf|INF)
                 |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


def load_yaml(text: str) -> Any:
    """Parse YAML text with YAML 1.2 floats (see Yaml12Loader)."""
    return yaml.load(text, Loader=Yaml12Loader)  # a SafeLoader subclass: safe


def read_yaml(path: Path) -> Any:
    try:
        return load_yaml(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a YAML file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: cannot be read: {err}") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from None


def flatten(tree: Any, prefix: str = "", *, empty_groups: bool = True) -> dict[str, Any]:
    """Nested parameters -> {dotted name: value}, as rcl names the parameters of a YAML file:
    the one flattening of the package (origins, ROS 2 parameters, overrides). An empty group
    gives no name, or, with `empty_groups` False (a ROS 2 parameter), a SettingsError."""
    out: dict[str, Any] = {}
    if not isinstance(tree, Mapping):
        return {prefix: tree} if prefix else out
    for key, value in tree.items():
        name = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, Mapping):
            if not value and not empty_groups:
                raise SettingsError(name, "an empty group cannot be a ROS 2 parameter")
            out.update(flatten(value, name, empty_groups=empty_groups))
        else:
            out[name] = value
    return out


def parse_value(text: str) -> Any:
    """A --set value as YAML 1.2 (numbers, true/false, lists), so `0.04` and `1e-2` are floats,
    `pid` a string."""
    try:
        return load_yaml(text)
    except yaml.YAMLError:
        return text


@dataclass
class Config:
    """Parameters of every node: `sections[node_name]` and `sections['/**']`, with the file
    each key came from."""

    sections: dict[str, dict[str, Any]] = field(default_factory=dict)
    origins: dict[str, str] = field(default_factory=dict)

    @classmethod
    def load(cls, folder: Path | None = None) -> Config:
        folder = Path(folder) if folder else config_dir()
        files = sorted(folder.glob("*.yaml"))
        if not files:
            raise ConfigError(f"{folder}: no parameter files (*.yaml)")
        cfg = cls()
        for path in files:
            cfg.add_file(path)
        return cfg

    def add_file(self, path: Path) -> None:
        data = read_yaml(path)
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: expected 'node_name: ros__parameters: ...' sections")
        for node, body in data.items():
            if not isinstance(body, dict) or set(body) != {"ros__parameters"}:
                raise ConfigError(f"{path}: section '{node}' must hold exactly 'ros__parameters'")
            params = body["ros__parameters"] or {}
            section = self.sections.setdefault(str(node), {})
            for key in params:
                if key in section:
                    raise ConfigError(f"{path}: '{node}.{key}' is also set in another file")
            section.update(copy.deepcopy(params))
            flat = flatten(params, "" if node == SHARED else str(node))
            self.origins.update(dict.fromkeys(flat, str(path)))

    def locate(self, key: str) -> tuple[str, list[str]]:
        """(section, the key's parts inside it) of a dotted key such as `vsg.droop` (shared)
        or `mpc_controller.solver.name` (the node's own): the one lookup of the package."""
        parts = key.split(".")
        if parts[0] in self.sections.get(SHARED, {}):
            return SHARED, parts
        if parts[0] in self.sections and len(parts) > 1:
            return parts[0], parts[1:]
        known = sorted(set(self.sections.get(SHARED, {})) | (set(self.sections) - {SHARED}))
        raise SettingsError(key, f"unknown parameter group '{parts[0]}'; known: {', '.join(known)}")

    def set(self, key: str, value: Any, origin: str) -> None:
        """Override one dotted key; the key must exist already (so typos fail loudly)."""
        section, parts = self.locate(key)
        node = self.sections[section]
        for i, part in enumerate(parts[:-1]):
            if not isinstance(node.get(part), dict):
                raise SettingsError(key, f"'{'.'.join(parts[: i + 1])}' is not a parameter group", origin)
            node = node[part]
        if parts[-1] not in node:
            raise SettingsError(key, "unknown parameter", origin)
        if isinstance(node[parts[-1]], dict):
            raise SettingsError(key, "is a group; set one of its parameters", origin)
        node[parts[-1]] = value
        self.origins[key] = origin

    def origin(self, key: str) -> str:
        """The file that set `key` (or, for a group, one of its parameters)."""
        probe = key
        while probe:
            if probe in self.origins:
                return self.origins[probe]
            probe = probe.rpartition(".")[0]
        inside = next((f for k, f in self.origins.items() if k.startswith(key + ".")), None)
        return inside or "config/"

    def shared(self) -> SharedSettings:
        return build(SharedSettings, self.sections.get(SHARED, {}), "", self.origin)

    def node(self, name: str, cls: type) -> Any:
        if name not in self.sections:
            raise SettingsError(name, "no ros__parameters section for this node in config/")
        return build(cls, self.sections[name], name, self.origin)

    def node_params(self, name: str) -> dict[str, Any]:
        """The ROS 2 parameter file content one node needs: its own section and `/**`."""
        out = {SHARED: {"ros__parameters": copy.deepcopy(self.sections.get(SHARED, {}))}}
        if name in self.sections:
            out[name] = {"ros__parameters": copy.deepcopy(self.sections[name])}
        return out

    def dump(self, path: Path) -> None:
        """Write all sections as one ROS 2 parameter file (for --params-file)."""
        body = {k: {"ros__parameters": v} for k, v in self.sections.items()}
        path.write_text(yaml.safe_dump(body, sort_keys=False))


def scenario_path(name: str) -> Path:
    path = Path(name)
    if path.suffix in (".yaml", ".yml") and path.exists():
        return path
    candidate = scenarios_dir() / f"{name}.yaml"
    if not candidate.exists():
        known = ", ".join(list_scenarios())
        raise ConfigError(f"unknown scenario '{name}'; known: {known}")
    return candidate


def list_scenarios() -> list[str]:
    return sorted(p.stem for p in scenarios_dir().glob("*.yaml"))


def load_scenario(name: str) -> ScenarioSettings:
    path = scenario_path(name)
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping")
    data = {"parameters": {}, "events": [], **{k: v for k, v in data.items() if v is not None}}
    return build(ScenarioSettings, data, "", lambda _k: str(path))


def check_events(scenario: ScenarioSettings, shared: SharedSettings, origin: str) -> None:
    """Every event acts on something the grid has: a unit_trip on one of grid.units, a
    load_step at one of grid.load_buses; raises SettingsError naming the event and its file."""
    for i, e in enumerate(scenario.events):
        known = tuple(shared.grid.units) if e.kind == "unit_trip" else shared.grid.load_buses
        what = "unit" if e.kind == "unit_trip" else "bus"
        where = "grid.units" if e.kind == "unit_trip" else "grid.load_buses"
        if e.target not in known:
            raise SettingsError(f"events[{i}].target",
                                f"{e.kind} at unknown {what} '{e.target}'; {where}: {', '.join(known)}", origin)


def resolve(scenario_name: str, overrides: dict[str, Any] | None = None,
            folder: Path | None = None) -> tuple[ScenarioSettings, Config]:
    """The scenario and the parameters with its overrides, then command-line ones, applied;
    the shared parameters and the scenario's events are validated."""
    scenario = load_scenario(scenario_name)
    cfg = Config.load(folder)
    for key, value in scenario.parameters.items():
        cfg.set(key, value, f"scenario {scenario_path(scenario_name)}")
    for key, value in (overrides or {}).items():
        cfg.set(key, value, "--set")
    check_events(scenario, cfg.shared(), f"scenario {scenario_path(scenario_name)}")
    return scenario, cfg

"""Load the ROS 2 parameter YAML of config/, apply scenario and command-line overrides, and
turn sections into typed, validated settings.

Parameter keys are dotted: `plant.waterway.c_s_s`, `vsg.droop` (the shared `/**` section) or
`mpc_controller.solver` (a node's own section). The same keys serve scenario files and
`vshp run --set KEY=VALUE`.
"""

from __future__ import annotations

import copy
import re
import stat
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from yaml.composer import Composer
from yaml.constructor import SafeConstructor
from yaml.resolver import Resolver

from .errors import InputError
from .nodes.registry import entry
from .paths import config_dir, scenarios_dir
from .settings.base import SettingsError, build, build_field
from .settings.plant import SharedSettings
from .settings.run import BASE_TICK, RunSettings
from .settings.run import SECTION as RUN
from .settings.scenario import MAX_EVENTS, ScenarioSettings
from .settings.transport import SECTION as TRANSPORT

SHARED = "/**"
#: the node whose period is the base tick
TICK_NODE = "plant_simulator"
#: the base tick's home, and its old name (the plant's period, which mirrors it)
TICK_KEY = f"{RUN}.{BASE_TICK}"
TICK_ALIAS = f"{TICK_NODE}.period_s"
#: old section names, now groups of the run section: `dds_transport.x` is `run.dds_transport.x`
SECTION_ALIASES = {TRANSPORT: RUN}
#: a node's section in a parameter file: `/**/NAME` matches the node in any namespace (rcl's
#: wildcard), so a file keeps reaching its node when `__ns` or a launch namespace moves it
ANY_NAMESPACE = "/**/"


def section_key(name: str) -> str:
    """A file's section name as the Config keys it: `/**/vsg_controller` -> `vsg_controller`."""
    return name[len(ANY_NAMESPACE):] if name.startswith(ANY_NAMESPACE) else name


def file_section(key: str) -> str:
    """The section name written to a ROS 2 parameter file: `/**` as is, a node's as `/**/NAME`."""
    return key if key == SHARED or key.startswith("/") else ANY_NAMESPACE + key


class ConfigError(InputError):
    """A config or scenario file cannot be read; the message names the file."""


_FLOAT_TAG = "tag:yaml.org,2002:float"

#: largest parameter, scenario or study file read (a realistic one is a few kB, config/ all
#: together about 20 kB): a bigger file is a mistake, and reading it would take long
MAX_YAML_BYTES = 256_000
#: deepest nesting of mappings and lists (config/ uses 5 levels); deeper is refused before
#: the recursive composer could overflow the stack
MAX_YAML_DEPTH = 32
#: most digits of a number (a double has 17 significant ones): a longer one is a typo, and
#: Python refuses to convert integers over 4300 digits
MAX_NUMBER_DIGITS = 40
#: longest value of --set (the longest list in config/ is under 100 characters)
MAX_SET_VALUE_CHARS = 10_000
#: longest --set key (the longest key in config/ is under 60 characters)
MAX_KEY_CHARS = 200
#: longest excerpt of an offending value or key quoted in a message
QUOTE_CHARS = 100


def quote(value: Any, limit: int = QUOTE_CHARS) -> str:
    """repr(value) (a str as is) cut to about `limit` characters, saying how long it was."""
    text = value if isinstance(value, str) else repr(value)
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text)} characters)"


class _Refused(yaml.YAMLError):
    """A YAML construct the loader does not accept (alias, depth, duplicate key, number)."""

    def __init__(self, problem: str, mark: Any = None):
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        super().__init__(problem + where)
        self.problem = problem + where


class _Limits:
    """The limits of the package's YAML loaders, mixed in before PyYAML's Composer and
    SafeConstructor: no aliases or anchors (`*name`, the "billion laughs" expansion), no
    nesting deeper than MAX_YAML_DEPTH, no duplicate mapping keys (YAML says keys are unique;
    PyYAML would silently keep the last) and no number of more than MAX_NUMBER_DIGITS digits."""

    _depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            raise _Refused(f"YAML aliases (*{quote(event.anchor, 40)}) are not accepted: write the value out",
                           event.start_mark)
        if getattr(event, "anchor", None) is not None:
            raise _Refused(f"YAML anchors (&{quote(event.anchor, 40)}) are not accepted: write the value out",
                           event.start_mark)
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                raise _Refused(f"nested deeper than {MAX_YAML_DEPTH} levels", event.start_mark)
            return Composer.compose_node(self, parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, yaml.MappingNode):
            seen: set[Any] = set()
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    raise _Refused("YAML merge keys (<<) are not accepted", key_node.start_mark)
                key = key_node.value if isinstance(key_node, yaml.ScalarNode) else id(key_node)
                if key in seen:
                    raise _Refused(f"duplicate key '{quote(key)}'", key_node.start_mark)
                seen.add(key)
        return SafeConstructor.construct_mapping(self, node, deep)

    def _digits(self, node: Any) -> None:
        if sum(c.isdigit() for c in node.value) > MAX_NUMBER_DIGITS:
            raise _Refused(f"number {quote(node.value, 40)} has more than {MAX_NUMBER_DIGITS} digits",
                           node.start_mark)

    def construct_yaml_int(self, node: Any) -> Any:
        self._digits(node)
        return SafeConstructor.construct_yaml_int(self, node)

    def construct_yaml_float(self, node: Any) -> Any:
        self._digits(node)
        return SafeConstructor.construct_yaml_float(self, node)


class Yaml12Loader(_Limits, yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2 (core schema) floats: `1e-2`, `1E5`, `.5`, `-3.`
    are numbers (YAML 1.1 reads the first two as strings); `.inf` and `.nan` stay floats so
    that validation can name them. Integers and everything else resolve as in SafeLoader.
    With the limits of _Limits, it is the package's one YAML reader (read_yaml, load_yaml,
    parse_value)."""


Yaml12Loader.add_constructor("tag:yaml.org,2002:int", Yaml12Loader.construct_yaml_int)
Yaml12Loader.add_constructor(_FLOAT_TAG, Yaml12Loader.construct_yaml_float)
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

try:  # libyaml's parser (C) under the same composer, constructor and resolver: ~5x faster
    from yaml._yaml import CParser

    class FastYaml12Loader(_Limits, Composer, SafeConstructor, Resolver, CParser):
        """Yaml12Loader with libyaml's event parser (the Python composer keeps the limits)."""

        yaml_constructors = Yaml12Loader.yaml_constructors
        yaml_implicit_resolvers = Yaml12Loader.yaml_implicit_resolvers

        def __init__(self, stream: str) -> None:
            CParser.__init__(self, stream)
            SafeConstructor.__init__(self)
            Resolver.__init__(self)
            Composer.__init__(self)

    _LOADER: type = FastYaml12Loader
except ImportError:  # PyYAML built without libyaml
    _LOADER = Yaml12Loader


def load_yaml(text: str) -> Any:
    """Parse YAML text with YAML 1.2 floats and the limits of Yaml12Loader (yaml.YAMLError if
    refused)."""
    loader = _LOADER(text)  # SafeConstructor: safe
    try:
        return loader.get_single_data()
    finally:
        loader.dispose()


class _NoAliasDumper(yaml.SafeDumper):
    """SafeDumper that writes a value used twice out twice: read_yaml refuses aliases."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def dump_yaml(data: Any) -> str:
    """YAML text that read_yaml reads back (no anchors or aliases), keys in their order."""
    return yaml.dump(data, Dumper=_NoAliasDumper, sort_keys=False)


def yaml_problem(err: yaml.YAMLError) -> str:
    """A YAML error in one line: what is wrong and where (PyYAML's own text spans lines)."""
    if isinstance(err, yaml.MarkedYAMLError):
        what = "; ".join(str(t) for t in (err.context, err.problem) if t)
        mark = err.problem_mark or err.context_mark
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        return quote(" ".join(what.split()), 300) + where
    return quote(" ".join(str(err).split()), 300)


def read_yaml(path: Path, max_bytes: int = MAX_YAML_BYTES) -> Any:
    """The one way a parameter, scenario or study file is read: at most `max_bytes`, parsed by
    load_yaml; ConfigError naming the file otherwise."""
    path = Path(path)
    try:
        if not path.is_dir() and path.exists() and not stat.S_ISREG(path.stat().st_mode):
            raise ConfigError(f"{quote(str(path))}: not a regular file (a pipe or device would block or never end)")
        with path.open("rb") as f:
            data = f.read(max_bytes + 1)
        if len(data) > max_bytes:
            raise ConfigError(f"{quote(str(path))}: larger than {max_bytes // 1000} kB; a parameter or scenario "
                              "file is a few kB (is this the right file?)")
        return load_yaml(data.decode("utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{quote(str(path))}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{quote(str(path))}: is a folder, not a YAML file") from None
    except _Refused as err:
        raise ConfigError(f"{quote(str(path))}: {err.problem}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{quote(str(path))}: cannot be read: {err}") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{quote(str(path))}: not valid YAML: {yaml_problem(err)}") from None
    except RecursionError:  # a backstop: MAX_YAML_DEPTH stops the composer long before
        raise ConfigError(f"{quote(str(path))}: nested too deeply") from None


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


_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")


def check_key(key: str, origin: str = "--set") -> None:
    """A dotted parameter key: at most MAX_KEY_CHARS, words of letters, digits and `_`
    joined by dots (SettingsError quoting at most QUOTE_CHARS of it)."""
    if len(key) > MAX_KEY_CHARS:
        raise SettingsError(quote(key), f"a key of {len(key)} characters; parameter keys are at most "
                            f"{MAX_KEY_CHARS}", origin)
    if not _KEY.fullmatch(key):
        raise SettingsError(quote(key), "not a parameter key (dotted words, e.g. vsg.droop)", origin)


def parse_value(text: str, key: str = "") -> Any:
    """A --set value as YAML 1.2 (numbers, true/false, lists), so `0.04` and `1e-2` are floats,
    `pid` a string. A value longer than MAX_SET_VALUE_CHARS, or one the loader refuses (an
    alias, deep nesting, a number of too many digits) is a SettingsError naming `key`."""
    name = quote(key) if key else quote(text)
    if len(text) > MAX_SET_VALUE_CHARS:
        raise SettingsError(name, f"a value of {len(text)} characters ({quote(text, 40)}); a --set value is at "
                            f"most {MAX_SET_VALUE_CHARS}", "--set")
    try:
        return load_yaml(text)
    except _Refused as err:
        raise SettingsError(name, err.problem, "--set") from None
    except yaml.YAMLError:
        return text


@dataclass
class Config:
    """Parameters of every node: `sections[node_name]` and `sections['/**']`, with the file
    each key came from."""

    sections: dict[str, dict[str, Any]] = field(default_factory=dict)
    origins: dict[str, str] = field(default_factory=dict)
    #: where a key that no file sets would have come from (named for a missing parameter)
    source: str = "config/"
    #: the base tick's key as an override named it (run.base_tick_s or its alias), for messages
    tick_said: str = TICK_KEY
    #: which of the two the loader filled from the other (a later file may still set it)
    tick_mirrored: str = ""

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

    @classmethod
    def from_params_file(cls, path: Path) -> Config:
        """The parameters of one ROS 2 parameter file (`vshp node --params-file`): every key,
        and every missing one, is said to come from `--params-file PATH`."""
        cfg = cls(source=f"--params-file {path}")
        cfg.add_file(Path(path), origin=cfg.source)
        return cfg

    def add_file(self, path: Path, origin: str | None = None) -> None:
        data = read_yaml(path)
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: expected 'node_name: ros__parameters: ...' sections")
        for node, body in data.items():
            if not isinstance(body, dict) or set(body) != {"ros__parameters"}:
                raise ConfigError(f"{path}: section '{node}' must hold exactly 'ros__parameters'")
            params = body["ros__parameters"] or {}
            node = section_key(str(node))
            if node in SECTION_ALIASES:  # an old section: a group of the run section now
                params, node = {node: params}, SECTION_ALIASES[node]
            section = self.sections.setdefault(node, {})
            mirrored = self.tick_mirrored.split(".")
            if mirrored[0] == node and mirrored[-1] in params:  # set now: compared in _settle_tick
                del section[mirrored[-1]]
                self.tick_mirrored = ""
            for key in params:
                if key in section:
                    raise ConfigError(f"{path}: '{node}.{key}' is also set in another file")
            section.update(copy.deepcopy(params))
            flat = flatten(params, "" if node == SHARED else str(node))
            self.origins.update(dict.fromkeys(flat, origin or str(path)))
        self._settle_tick(path)

    def _settle_tick(self, path: Path) -> None:
        """The base tick is run.base_tick_s; the plant's period_s mirrors it. A file that sets
        only plant_simulator.period_s (its old place) sets the base tick; both, differing: an error."""
        run, plant = self.sections.get(RUN, {}), self.sections.get(TICK_NODE)
        tick, period = run.get(BASE_TICK), (plant or {}).get("period_s")
        if tick is None and period is not None:
            self.sections.setdefault(RUN, {})[BASE_TICK] = period
            self.origins[TICK_KEY] = self.origins.get(TICK_ALIAS, str(path))
            self.tick_mirrored = TICK_KEY
        elif tick is not None and plant is not None and period is None:
            plant["period_s"] = tick
            self.origins[TICK_ALIAS] = self.origins.get(TICK_KEY, str(path))
            self.tick_mirrored = TICK_ALIAS
        elif tick is not None and period is not None and tick != period:
            raise ConfigError(f"{path}: the base tick is set twice, {TICK_KEY} = {quote(tick)} (from "
                              f"{self.origin(TICK_KEY)}) and its alias {TICK_ALIAS} = {quote(period)} (from "
                              f"{self.origin(TICK_ALIAS)}); set {TICK_KEY} only")

    def locate(self, key: str) -> tuple[str, list[str]]:
        """(section, the key's parts inside it) of a dotted key such as `vsg.droop` (shared)
        or `mpc_controller.solver.name` (the node's own): the one lookup of the package. An old
        section name is its group in the run section (`dds_transport.x`: `run.dds_transport.x`)."""
        parts = key.split(".")
        if parts[0] in SECTION_ALIASES and parts[0] not in self.sections:
            parts = [SECTION_ALIASES[parts[0]], *parts]
        if parts[0] in self.sections.get(SHARED, {}):
            return SHARED, parts
        if parts[0] in self.sections and len(parts) > 1:
            return parts[0], parts[1:]
        known = sorted(set(self.sections.get(SHARED, {})) | (set(self.sections) - {SHARED}))
        raise SettingsError(key, f"unknown parameter group '{quote(parts[0])}'; known: {', '.join(known)}")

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
        full = ".".join(parts if section == SHARED else [section, *parts])
        self.origins[full] = origin
        if full in (TICK_KEY, TICK_ALIAS):  # the base tick and its mirror, the plant's period
            self.tick_said = key
            for name in (TICK_KEY, TICK_ALIAS):
                sec, *path = name.split(".")
                if sec in self.sections:
                    self.sections[sec][path[0]] = value
                    self.origins[name] = origin

    def get(self, key: str) -> Any:
        """The value of one dotted key (SettingsError if there is none)."""
        section, parts = self.locate(key)
        node: Any = self.sections[section]
        for part in parts:
            if not isinstance(node, dict) or part not in node:
                raise SettingsError(key, "unknown parameter")
            node = node[part]
        return node

    def origin(self, key: str) -> str:
        """The file that set `key` (or, for a group, one of its parameters)."""
        probe = re.sub(r"(\[\d+\])+$", "", key)  # a list item comes from where its list was set
        while probe:
            if probe in self.origins:
                return self.origins[probe]
            probe = re.sub(r"(\[\d+\])+$", "", probe.rpartition(".")[0])
        inside = list(dict.fromkeys(f for k, f in self.origins.items() if k.startswith(key + "."))) if key else []
        inside.sort(key=lambda f: not f.startswith(("--set", "scenario ")))  # an override first: it changed
        return " and ".join(inside) or self.source

    def shared(self) -> SharedSettings:
        from .models.steady_state import check_operating_point

        shared = build(SharedSettings, self.sections.get(SHARED, {}), "", self.origin)
        try:
            check_operating_point(shared)
        except SettingsError as err:
            raise SettingsError(err.key, err.problem, self.origin(err.key)) from None
        return shared

    def has_section(self, name: str) -> bool:
        """Whether the section `name` (or the run section's group of that old name) is set."""
        if name in SECTION_ALIASES and name not in self.sections:
            return name in self.sections.get(SECTION_ALIASES[name], {})
        return name in self.sections

    def run(self) -> RunSettings:
        """The run section: the base tick and the transport settings, validated."""
        if RUN not in self.sections:
            raise SettingsError(RUN, f"no ros__parameters section 'run' (base tick, transport) in {self.source}")
        try:
            return build(RunSettings, self.sections[RUN], RUN, self.origin)
        except SettingsError as err:
            raise self._tick_said(err) from None

    def _tick_said(self, err: SettingsError) -> SettingsError:
        """`err` about the base tick names it as the user wrote it (its alias, maybe)."""
        if err.key in (TICK_KEY, TICK_ALIAS) and err.key != self.tick_said:
            return SettingsError(self.tick_said, err.problem, self.origin(self.tick_said))
        return err

    def node(self, name: str, cls: type) -> Any:
        if name in SECTION_ALIASES and name not in self.sections:  # dds_transport: run.dds_transport
            group = SECTION_ALIASES[name]
            return build(cls, self.sections.get(group, {}).get(name, {}), f"{group}.{name}", self.origin)
        if name not in self.sections:
            raise SettingsError(name, f"no ros__parameters section for this node in {self.source}")
        try:
            settings = build(cls, self.sections[name], name, self.origin)
        except SettingsError as err:
            raise self._tick_said(err) from None
        self._check_period(name, settings)
        return settings

    def settings_of(self, name: str) -> Any:
        """A node's own settings, of the class the node registry names for it."""
        return self.node(name, entry(name).settings_class())

    def base_tick_s(self) -> float:
        """The base tick T_b, run.base_tick_s (every node period is a whole number of it)."""
        try:
            return build_field(RunSettings, BASE_TICK, self.sections.get(RUN, {}), RUN, self.origin)
        except SettingsError as err:
            raise self._tick_said(err) from None

    def _check_period(self, name: str, settings: Any) -> None:
        """A node's period_s is a whole number of base ticks (run.base_tick_s,
        docs/architecture.md §2): SettingsError naming the key and where it was set."""
        tick = self.sections.get(RUN, {}).get(BASE_TICK)
        period = getattr(settings, "period_s", None)
        if not isinstance(period, float) or isinstance(tick, bool) or not isinstance(tick, int | float):
            return
        if not 0 < tick < float("inf"):
            return  # plant_simulator's own settings name it
        n = round(period / tick)
        if n < 1 or abs(n * tick - period) > 1e-9:
            tick_key = self.tick_said
            tick_from = self.origin(tick_key)
            overridden = tick_from.startswith(("--set", "scenario ")) and \
                not self.origin(f"{name}.period_s").startswith(("--set", "scenario "))
            key = tick_key if overridden else f"{name}.period_s"
            if overridden:
                raise SettingsError(key, f"a base tick of {tick} s does not divide {name}.period_s = {period} s "
                                    f"(from {self.origin(f'{name}.period_s')}): every node period is a whole "
                                    "number of base ticks", tick_from)
            raise SettingsError(key, f"{period} s is not a whole multiple of the base tick "
                                f"{tick_key} = {tick} s (from {tick_from})", self.origin(key))

    def node_params(self, name: str) -> dict[str, Any]:
        """The ROS 2 parameter file content one node needs: its own section and `/**`."""
        out = {SHARED: {"ros__parameters": copy.deepcopy(self.sections.get(SHARED, {}))}}
        if name in self.sections:
            out[file_section(name)] = {"ros__parameters": copy.deepcopy(self.sections[name])}
        return out

    def dump(self, path: Path) -> None:
        """Write all sections as one ROS 2 parameter file (for --params-file)."""
        body = {file_section(k): {"ros__parameters": v} for k, v in self.sections.items()}
        path.write_text(dump_yaml(body))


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
    events = data["events"]
    if isinstance(events, list) and len(events) > MAX_EVENTS:  # before building each one
        raise SettingsError("events", f"{len(events)} events; a scenario has at most {MAX_EVENTS}", str(path))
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
        if e.kind == "unit_trip":
            rating = shared.grid.units[e.target].s_mva
            if not 0 <= e.value_mw <= rating:
                raise SettingsError(f"events[{i}].value_mw", f"a unit_trip of {e.value_mw} MW at {e.target}: "
                                    f"the unit can lose 0 to its rating, {rating} MVA", origin)
        else:
            total = shared.grid.s_sys_mva + shared.plant.rating.s_v_mva
            if abs(e.value_mw) > total:
                raise SettingsError(f"events[{i}].value_mw", f"a load_step of {e.value_mw} MW is more than the "
                                    f"grid's whole generation, {total} MVA (grid.s_sys_mva + "
                                    "plant.rating.s_v_mva)", origin)


def resolve(scenario_name: str, overrides: dict[str, Any] | None = None,
            folder: Path | None = None) -> tuple[ScenarioSettings, Config]:
    """The scenario and the parameters with its overrides, then command-line ones, applied;
    the shared parameters and the scenario's events are validated."""
    scenario = load_scenario(scenario_name)
    cfg = Config.load(folder)
    for key, value in scenario.parameters.items():
        check_key(key, f"scenario {scenario_path(scenario_name)}")
        cfg.set(key, value, f"scenario {scenario_path(scenario_name)}")
    for key, value in (overrides or {}).items():
        cfg.set(key, value, "--set")
    check_events(scenario, cfg.shared(), f"scenario {scenario_path(scenario_name)}")
    cfg.run()  # the base tick and the transport settings
    return scenario, cfg

"""ROS 2 parameters <-> the project's Config (no rclpy needed).

A node started with `--params-file config/plant.yaml ...` gets, as ROS 2 parameters, the
`/**` section and its own section of every file, nested keys flattened with dots
(`plant.waterway.c_s_s`, `noise.enabled`). `config_from_parameters` rebuilds the Config the
node would have had in-process: the shared section and the node's own section from those
parameters (unflattened), the other nodes' sections (e.g. the plant's base tick) from the
config folder. Parameters under `runtime.` configure the adapter itself (RuntimeSettings).
"""

from __future__ import annotations

import array
import copy
import dataclasses
import logging
import re
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from ...config import (
    SHARED,
    TICK_ALIAS,
    TICK_KEY,
    TICK_NODE,
    Config,
    ConfigError,
    dump_yaml,
    file_section,
    flatten,
    load_scenario,
    read_yaml,
)
from ...nodes.registry import controller_choices, entry, node_names
from ...settings.base import SettingsError, build, param, walk
from ...settings.plant import SharedSettings
from ..timeouts import DISCOVERY_TIMEOUT_S, SYNC_INPUT_TIMEOUT_S

log = logging.getLogger("vshp_ros")

ORIGIN = "ROS 2 parameter"
RUNTIME = "runtime"
#: parameters rclpy itself declares or reads, never part of the Config
ROS_OWN = ("use_sim_time", "start_type_description_service")
ROS_OWN_PREFIXES = ("qos_overrides.",)


ADAPTER = "vshp_ros rclpy adapter"


@dataclasses.dataclass(frozen=True)
class RuntimeSettings:
    """How the adapter runs a node (`runtime.*` parameters), declared with param() as every
    setting is (settings/base.py); the defaults are the adapter's, as ROS 2 declares them."""

    spec: str = param("the run spec `vshp run` writes (RUN/run.json): parameters, scenario, clock, ticks, "
                      "schedule; when set, scenario, clock, rtf, duration_s and config_dir are not read",
                      unit="-", source=ADAPTER, default="")
    scenario: str = param("scenario name in config/scenarios or a scenario .yaml path: events, controller, "
                          "duration", unit="-", source=ADAPTER, default="load-step-1pct")
    controller: str = param("the turbine controller in place of the scenario's `controller:` (mpc, pid, none); "
                            "empty: the scenario's", unit="-", source=ADAPTER, default="")
    clock: str = param("sync: every node steps once its owed inputs are in (lockstep numbers); realtime: "
                       "wall clock", unit="-", source=ADAPTER, choices=("sync", "realtime"), default="sync")
    rtf: float = param("realtime clock: real-time factor of the plant's wall timer", unit="-", source=ADAPTER,
                       lo=0, lo_open=True, default=1.0)
    duration_s: float = param("simulated time; <= 0: the scenario's", unit="s", source=ADAPTER, default=0.0)
    timeout_s: float = param("sync: longest wait for an owed input before stepping anyway (counted)", unit="s",
                             source=ADAPTER, lo=0, lo_open=True, default=SYNC_INPUT_TIMEOUT_S)
    discovery_timeout_s: float = param("plant: longest wait for every reader and writer of the run", unit="s",
                                       source=ADAPTER, lo=0, lo_open=True, default=DISCOVERY_TIMEOUT_S)
    config_dir: str = param("folder of the other nodes' parameter files; empty: the installed config/",
                            unit="-", source=ADAPTER, default="")
    diagnostics_dir: str = param("write <node>.json (step times, rejected inputs, timeouts) there at exit; "
                                 "empty: don't", unit="-", source=ADAPTER, default="")
    expect_recorder: bool = param("plant: also wait for a recorder subscribing to every topic", unit="-",
                                  source=ADAPTER, default=False)
    bag_path: str = param("recorder: the bag folder to write", unit="-", source=ADAPTER, default="")
    progress: bool = param("plant: print 'VSHP_PROGRESS k n' lines on stdout", unit="-", source=ADAPTER,
                           default=False)
    rt_priority: int = param("SCHED_FIFO priority of this node's executor thread, with mlockall (exit 2 if the "
                             "OS refuses); 0: off; with runtime.spec, the spec's unless set here", unit="-",
                             source=ADAPTER, lo=0, hi=99, default=0)
    autostart: bool = param("configure and activate the (lifecycle) node by itself at start; false: wait for "
                            "`ros2 lifecycle set` or the launch file's manager", unit="-", source=ADAPTER,
                            default=True)


#: why a live change of a shared (`/**`) parameter is refused, by group (the rest: SHARED_REASON)
SHARED_REASONS = {
    "vsg": "the VSG law's gains are shared: vsg_controller applies them and the MPC's prediction model "
           "uses the same droop and k_d (plant.yaml `vsg`); a live change would split the two, so it is "
           "refused: set it in a params file or a scenario and restart the stack",
}
SHARED_REASON = ("a shared (`/**`) model parameter: every node's model of the plant and grid (and the simulated "
                 "plant) must agree on it, so it is not changed live: set it in a params file or a scenario and "
                 "restart the stack")
READ_ONLY = "read-only: fixed when the node starts (its period, structure or the adapter's runtime)"


@dataclasses.dataclass(frozen=True)
class Declaration:
    """One ROS 2 parameter a node declares, with what `ros2 param describe` shows of it, and
    how it may change while the node runs (`mode`): "live" (validated, applied from the next
    step), "refused" (a set is refused with `reason`) or "read_only"."""

    name: str
    value: Any
    description: str
    unit: str = ""
    source: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple[str, ...] | None = None
    mode: str = "read_only"
    reason: str = READ_ONLY
    kind: Any = None  # the settings field's type (float, int, bool, str, tuple[float, ...]), if known

    @property
    def constraints(self) -> str:
        """The additional_constraints text: unit, source, range, choices and how it may change."""
        parts = [f"unit: {self.unit}"] if self.unit else []
        if self.source:
            parts.append(f"source: {self.source}")
        if self.lo is not None or self.hi is not None:
            lo = "-inf" if self.lo is None else repr(self.lo)
            hi = "inf" if self.hi is None else repr(self.hi)
            parts.append(f"range: {'(' if self.lo_open else '['}{lo}, {hi}]")
        if self.choices:
            parts.append(f"one of: {', '.join(self.choices)}")
        parts.append("live: validated as at start, applied from the next step" if self.mode == "live"
                     else "not changed live: " + self.reason if self.mode == "refused" else self.reason)
        return "; ".join(parts)

    def coerce(self, value: Any) -> Any:
        """`value` in the field's type where YAML or `-p` wrote an int for a float (2 for 2.0):
        ROS 2 parameters have fixed types, so the declared type is the settings field's."""
        value = plain_value(value)
        item = typing.get_args(self.kind)[0] if typing.get_origin(self.kind) in (tuple, list) else None
        if self.kind is float and isinstance(value, int) and not isinstance(value, bool):
            return float(value)
        if item is float and isinstance(value, list) and all(isinstance(v, int | float) and not isinstance(v, bool)
                                                             for v in value):
            return [float(v) for v in value]
        return value


def _in_groups(name: str, groups: Iterable[str]) -> bool:
    return any(name == g or name.startswith(g + ".") for g in groups)


def declarations(node_name: str, base: Config) -> list[Declaration]:
    """Every parameter `node_name` declares: the shared (`/**`) groups its model reads (its
    node class's `shared_groups`) and its own section, with `base`'s values as defaults (a
    --params-file override wins), documented from the settings classes of the node registry,
    then the runtime.* parameters. Own parameters in the node class's `live_parameters` are
    live, shared ones are refused with a reason, the rest read-only."""
    node_entry = entry(node_name)
    node_class = node_entry.node_class()
    out: list[Declaration] = []
    sections = [(SHARED, SharedSettings, node_class.shared_groups)]
    if node_name in base.sections:
        sections.append((node_name, node_entry.settings_class(), None))
    for section, cls, groups in sections:
        rows = {key: (typ, meta) for key, typ, meta in walk(cls)}
        for name, value in flatten(base.sections.get(section, {}), empty_groups=False).items():
            if groups is not None and not _in_groups(name, groups):
                continue
            typ, fm = rows.get(name) or next(((None, v[1]) for k, v in rows.items() if name.startswith(k + ".")),
                                             (None, {}))
            numeric = isinstance(value, int | float) and not isinstance(value, bool)
            if section == SHARED:
                mode, reason = "refused", SHARED_REASONS.get(name.split(".")[0], SHARED_REASON)
            elif name in node_class.live_parameters:
                mode, reason = "live", ""
            else:
                mode, reason = "read_only", READ_ONLY
            d = Declaration(name, value, fm.get("doc", ""), fm.get("unit", ""), fm.get("source", ""),
                            fm.get("lo") if numeric else None, fm.get("hi") if numeric else None,
                            bool(fm.get("lo_open")), fm.get("choices") if isinstance(value, str) else None,
                            mode, reason, typ)
            out.append(dataclasses.replace(d, value=d.coerce(value)))
    for f in dataclasses.fields(RuntimeSettings):
        meta = f.metadata
        out.append(Declaration(f"{RUNTIME}.{f.name}", f.default, meta["doc"], meta.get("unit", ""),
                               meta["source"], choices=meta.get("choices"), kind=type(f.default)))
    return out


class LiveParameters:
    """The set-time rule of one running node's parameters (no rclpy here: node.py turns the
    answer into a SetParametersResult): a refused or read-only one is refused with its reason;
    a live one is validated by the same settings validation as at start (Config.node), then
    queued on the node (nodes.base.Node.retune: applied before its next step) and logged."""

    def __init__(self, node_name: str, decls: Iterable[Declaration], cfg: Config, core: Any,
                 log_info: Any = log.info):
        self.node_name, self.cfg, self.core, self.log_info = node_name, cfg, core, log_info
        self.by_name = {d.name: d for d in decls}

    def refusal(self, changes: Mapping[str, Any]) -> str | None:
        """Why the change {name: value} is refused, or None: then it is applied from the next step."""
        candidate = Config(sections=copy.deepcopy(self.cfg.sections), origins=dict(self.cfg.origins),
                           source=self.cfg.source)
        for name in changes:
            d = self.by_name.get(name)
            if d is None:
                return f"{name}: not a parameter of {self.node_name}"
            if d.mode != "live":
                return f"{name}: {d.reason}"
        try:
            for name, value in changes.items():
                candidate.set(f"{self.node_name}.{name}", self.by_name[name].coerce(value), "ros2 param set")
            own = candidate.node(self.node_name, entry(self.node_name).settings_class())
        except SettingsError as err:  # the same validation as at start
            return str(err)
        old = {name: self.cfg.get(f"{self.node_name}.{name}") for name in changes}
        self.cfg = candidate
        if self.core is None:  # not configured (a lifecycle node): configure reads the new value
            return None
        self.core.retune(own)
        for name, value in changes.items():
            self.log_info(f"parameter {name}: {old[name]!r} -> {plain_value(value)!r}, from the next step")
        return None

    def attach(self, cfg: Config, core: Any) -> None:
        """The configured node (a lifecycle configure): its Config and plain node; None, None
        after a cleanup."""
        self.cfg, self.core = cfg, core


def runtime_settings(values: Mapping[str, Any]) -> RuntimeSettings:
    """RuntimeSettings from `runtime.*` parameter values (names without the prefix): the
    defaults of its param() declarations, then `values`, checked by settings.base.build as every
    setting is (an unknown name, a wrong type, a range or a choice fails naming runtime.NAME)."""
    defaults = {f.name: f.default for f in dataclasses.fields(RuntimeSettings)}
    return build(RuntimeSettings, {**defaults, **values}, RUNTIME, lambda _key: ORIGIN)


# -- flattening (its inverse: config.flatten) --------------------------------------------------
def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """{dotted name: value} -> nested parameters (the inverse of flatten)."""
    tree: dict[str, Any] = {}
    for name in sorted(flat):
        node = tree
        parts = name.split(".")
        for i, part in enumerate(parts[:-1]):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise SettingsError(name, f"'{'.'.join(parts[:i + 1])}' is both a parameter and a group", ORIGIN)
            node = child
        if isinstance(node.get(parts[-1]), dict):
            raise SettingsError(name, "is both a parameter and a group", ORIGIN)
        node[parts[-1]] = flat[name]
    return tree


def plain_value(value: Any) -> Any:
    """A parameter value as YAML would give it: rclpy's array.array / tuples become lists."""
    if isinstance(value, array.array | tuple | list):
        return [plain_value(v) for v in value]
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return value.tolist()
    return value


def ros_parameter_problem(value: Any) -> str | None:
    """Why `value` cannot be a ROS 2 parameter (rcl's YAML parser would refuse it), or None."""
    if value is None:
        return "null is not a ROS 2 parameter value"
    if isinstance(value, list):
        if not value:
            return "an empty list has no ROS 2 parameter type"
        kinds = {bool if isinstance(v, bool) else type(v) for v in value}
        if len(kinds) > 1 or not kinds <= {bool, int, float, str}:
            return f"a ROS 2 array parameter holds one scalar type, got {sorted(k.__name__ for k in kinds)}"
    elif not isinstance(value, bool | int | float | str):
        return f"{type(value).__name__} is not a ROS 2 parameter type"
    return None


# -- what a node receives ----------------------------------------------------------------------
def _matches(section: str, node_name: str) -> bool:
    return section in ("/**", "/*", node_name, f"/{node_name}", f"/**/{node_name}")


def parameters_from_files(files: Iterable[Path | str], node_name: str) -> dict[str, Any]:
    """The parameters rcl gives `node_name` for `--params-file` files in this order (the later
    file wins): the matching sections' ros__parameters, flattened."""
    params: dict[str, Any] = {}
    for path in files:
        data = read_yaml(Path(path)) or {}  # the package's one YAML reader (YAML 1.2, limits)
        for section, body in data.items():
            if _matches(str(section), node_name):
                params.update(flatten((body or {}).get("ros__parameters") or {}, empty_groups=False))
    return params


def split_parameters(node_name: str, params: Mapping[str, Any], base: Config
                     ) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """(shared, own, runtime) parameters, by the groups `base` knows; an unknown name fails."""
    shared_groups = set(base.sections.get(SHARED, {}))
    own_groups = set(base.sections.get(node_name, {}))
    shared: dict[str, Any] = {}
    own: dict[str, Any] = {}
    runtime: dict[str, Any] = {}
    for name, value in params.items():
        first = name.split(".")[0]
        if name in ROS_OWN or name.startswith(ROS_OWN_PREFIXES):
            continue
        if first == RUNTIME:
            runtime[name[len(RUNTIME) + 1:]] = plain_value(value)
        elif first in shared_groups:
            shared[name] = plain_value(value)
        elif first in own_groups:
            own[name] = plain_value(value)
        else:
            known = sorted(shared_groups | own_groups)
            raise SettingsError(name, f"unknown parameter for {node_name}; its groups are {', '.join(known)}",
                                ORIGIN)
    return shared, own, runtime


def _not_overlapping(base: Mapping[str, Any], given: Mapping[str, Any]) -> dict[str, Any]:
    """`base`'s names that are neither a group of a given name nor inside a given one."""
    groups = {".".join(n.split(".")[:i]) for n in given for i in range(1, n.count(".") + 1)}
    return {n: v for n, v in base.items() if n not in groups and not _in_groups(n, given)}


def config_from_parameters(node_name: str, params: Mapping[str, Any], base: Config | None = None
                           ) -> tuple[Config, RuntimeSettings]:
    """The Config a node runs with, from the ROS 2 parameters it was given.

    The shared (`/**`) and the node's own section are rebuilt from the parameters alone; a
    section for which no parameter came falls back to `base` (with a warning). Other nodes'
    sections come from `base` (default: the folder `runtime.config_dir`, else the installed
    config/). The settings classes then validate every value as usual."""
    if base is None:
        folder = params.get(f"{RUNTIME}.config_dir") or None
        base = Config.load(Path(folder) if folder else None)
    shared, own, runtime = split_parameters(node_name, params, base)
    cfg = Config(sections=copy.deepcopy(base.sections), origins=dict(base.origins))
    for section, flat, prefix in ((SHARED, shared, ""), (node_name, own, f"{node_name}.")):
        if not flat:
            continue
        # a node declares the shared groups its model reads: the rest of `/**` is base's
        merged = {**_not_overlapping(flatten(base.sections.get(section, {}), empty_groups=True), flat), **flat}
        cfg.sections[section] = unflatten(merged)
        for name in flat:
            cfg.origins[prefix + name] = ORIGIN
    if node_name == TICK_NODE:  # the plant's period mirrors the base tick; a period_s parameter sets it
        given = "period_s" in own
        cfg.set(TICK_ALIAS, own["period_s"] if given else cfg.get(TICK_KEY), ORIGIN if given else cfg.origin(TICK_KEY))
    return cfg, runtime_settings(runtime)


# -- the other way: files for ros2 launch and ros2 run ---------------------------------------------
def overrides_document(cfg: Config, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """A ROS 2 parameter file body setting `overrides` (dotted keys, as in a scenario's
    `parameters:` or `vshp run --set`) in the sections they belong to."""
    sections: dict[str, dict[str, Any]] = {}
    for key, value in overrides.items():
        cfg.set(key, value, "override")  # the key must exist: a typo fails here, not in a node
        section, parts = cfg.locate(key)
        name = ".".join(parts)
        problem = ros_parameter_problem(value)
        if problem:
            raise SettingsError(key, problem)
        sections.setdefault(section, {})[name] = value
    return {file_section(section): {"ros__parameters": unflatten(flat)} for section, flat in sections.items()}


def write_scenario_overrides(scenario: str, path: Path, folder: Path | None = None) -> Path:
    """Write the scenario's parameter overrides as a ROS 2 parameter file (for the launch file:
    pass it after the config/ files, so it wins)."""
    sc = load_scenario(scenario)
    body = overrides_document(Config.load(folder), sc.parameters)
    # never an empty file (rcl's parser wants a node section): name the scenario there too
    shared = body.setdefault(SHARED, {"ros__parameters": {}})["ros__parameters"]
    shared[RUNTIME] = {"scenario": scenario}
    path.write_text(dump_yaml(body))  # no aliases: read_yaml reads it back
    return path


# -- for the launch file -------------------------------------------------------------------------
def scenario_with(scenario: str, controller: str = "") -> Any:
    """The scenario's settings, its `controller:` replaced by `controller` if given (checked
    against the registry's controllers)."""
    sc = load_scenario(scenario)
    if not controller:
        return sc
    choices = controller_choices()
    if controller not in choices:
        raise SettingsError("controller", f"'{controller}' is not one of {', '.join(choices)}", "launch argument")
    return dataclasses.replace(sc, controller=controller)


def launch_nodes(scenario: Any, nodes: str = "") -> list[str]:
    """The nodes one host starts: those named in `nodes` (comma-separated; empty: every node of
    the run), in the run's dataflow order; a name not in the run fails, naming the run's nodes."""
    names = node_names(scenario)
    wanted = [n.strip() for n in nodes.split(",") if n.strip()]
    unknown = [n for n in wanted if n not in names]
    if unknown:
        raise SettingsError("nodes", f"{', '.join(unknown)} not in this run; its nodes: {', '.join(names)}",
                            "launch argument")
    return [n for n in names if not wanted or n in wanted]


def section_matches(section: str, fq_name: str) -> bool:
    """Whether a parameter file's section reaches the node `fq_name` (/ns/name), as rcl
    matches them: `/**` any node, `/*` one token, a name without a leading `/` is under `/`."""
    pattern = section if section.startswith("/") else "/" + section
    regex = re.escape(pattern).replace(r"/\*\*", "(/[^/]+)*").replace(r"\*", "[^/]+")
    return re.fullmatch(regex, fq_name) is not None


def check_params_file(path: Path, fq_names: Iterable[str]) -> None:
    """A user's parameter file for a launch: every section must reach one of the nodes
    `fq_names`; rcl drops one that does not without a word (ConfigError naming it)."""
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected 'node_name: ros__parameters: ...' sections")
    names = list(fq_names)
    for section in data:
        if not any(section_matches(str(section), n) for n in names):
            node = str(section).rsplit("/", 1)[-1]
            raise ConfigError(f"{path}: section '{section}' matches no node of this launch ({', '.join(names)}); "
                              f"write '/**/{node}' (any namespace) or the full name, e.g. "
                              f"'{names[0].rsplit('/', 1)[0]}/{node}'")

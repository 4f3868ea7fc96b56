"""The run spec: one frozen, serialisable description of a run, resolved once
(docs/architecture.md §6).

`build_spec` turns a resolved scenario and Config (config.resolve) into a RunSpec: the
parameters with every override applied, the scenario, the base tick, the number of ticks, the
clock and real-time factor, and the schedule, built from the ports the node *classes* declare
(nodes/registry.py) and the periods in the settings, so no node is built to learn it. The
orchestrator writes it once into the run folder as run.json; every child (`vshp node --spec`,
the recorders, the rclpy nodes with `runtime.spec`) reads only that and builds only its own
node from it. Nothing is re-resolved on the way, and the same file can be shipped to another
host.

A node started by hand (`vshp node NAME` without --spec, `ros2 run`/`ros2 launch`) builds the
same spec from its own inputs through `build_spec`, so there is one way a run is described.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import InputError
from ..nodes.base import NS, normalize_namespace
from .schedule import NodeSpec, Schedule, run_user_data

#: the file a run's spec is written to, in the run folder
RUN_SPEC = "run.json"
#: the run spec's format; a reader refuses another
SPEC_VERSION = 1
CLOCKS = ("sync", "realtime")


def tick_of(cfg: Any) -> float:
    """The run's base tick T_b in seconds: the plant simulator's period_s (config/plant.yaml)."""
    return cfg.base_tick_s()


def schedule_of(cfg: Any, scenario: Any, tick_s: float, run_id: str = "", namespace: str | None = None) -> Schedule:
    """The run's schedule from the node classes' declared ports (`Node.declared_ports`) and the
    settings' periods, in dataflow order (registry order): no node is built."""
    from ..nodes.plant_simulator import period_ticks
    from ..nodes.registry import entry, node_names

    specs = []
    for i, name in enumerate(node_names(scenario)):
        e = entry(name)
        own = cfg.node(name, e.settings_class())
        inputs, outputs = e.node_class().declared_ports(own, scenario)
        specs.append(NodeSpec(name, i, period_ticks(own.period_s, tick_s),
                              tuple((p.topic, p.msg_type, p.qos) for p in inputs),
                              tuple((p.topic, p.msg_type, p.qos) for p in outputs)))
    run_user_data(run_id)  # validates
    return Schedule(tick_s, tuple(specs), run_id, normalize_namespace(namespace))


def n_ticks_of(duration_s: float, tick_s: float) -> int:
    """Ticks of a run of `duration_s` (the last outputs are at n_ticks * tick_s)."""
    return int(round(duration_s / tick_s))


@dataclass(frozen=True)
class RunSpec:
    """A run, resolved: what every process of it needs, and nothing it has to look up again."""

    scenario_name: str  # as asked for (a name in config/scenarios or a path)
    scenario: dict[str, Any]  # the ScenarioSettings' values
    sections: dict[str, Any]  # Config.sections, every override applied
    origins: dict[str, str]  # Config.origins: where each key came from (for error messages)
    duration_s: float
    tick_s: float
    n_ticks: int
    clock: str
    rtf: float
    schedule: Schedule  # with the run id and namespace
    backend: str = ""
    rt_priority: int = 0  # SCHED_FIFO priority of every node process (0: off; transport/realtime.py)

    @property
    def run_id(self) -> str:
        return self.schedule.run_id

    @property
    def namespace(self) -> str:
        return self.schedule.namespace

    @property
    def node_names(self) -> list[str]:
        return [s.name for s in self.schedule.nodes]

    def config(self) -> Any:
        """The run's config.Config (a copy: a node may not change the run's)."""
        from ..config import Config

        return Config(sections=json.loads(json.dumps(self.sections)), origins=dict(self.origins))

    def scenario_settings(self) -> Any:
        """The run's settings.scenario.ScenarioSettings, from the spec's values (no file read)."""
        from ..settings.base import build
        from ..settings.scenario import ScenarioSettings

        return build(ScenarioSettings, self.scenario, "", lambda _k: f"{RUN_SPEC} (scenario {self.scenario_name})")

    def create_node(self, name: str) -> Any:
        """Build node `name` of this run (in the process that runs it)."""
        from ..nodes.registry import create_node

        return create_node(name, self.config(), self.scenario_settings())

    def create_nodes(self) -> list[Any]:
        """Every node of the run (for the in-process backend, which runs them all here)."""
        cfg, scenario = self.config(), self.scenario_settings()
        from ..nodes.registry import create_node

        return [create_node(n, cfg, scenario) for n in self.node_names]

    def notes(self) -> dict[str, str]:
        """What a bag notes of its run (metadata.yaml custom_data), so that `vshp results BAG`
        rebuilds it with the run's own scenario and parameters, wherever the bag is taken."""
        return {"vshp_ros.scenario": self.scenario_name,
                "vshp_ros.parameters": json.dumps(self.sections, separators=(",", ":"))}

    def with_identity(self, run_id: str | None = None, namespace: str | None = None) -> RunSpec:
        return dataclasses.replace(self, schedule=self.schedule.with_identity(run_id, namespace))

    def with_clock(self, clock: str | None = None, rtf: float | None = None) -> RunSpec:
        return dataclasses.replace(self, clock=self.clock if clock is None else clock,
                                   rtf=self.rtf if rtf is None else rtf)

    # -- the file ---------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {"version": SPEC_VERSION, "scenario_name": self.scenario_name, "scenario": self.scenario,
                "duration_s": self.duration_s, "tick_s": self.tick_s, "n_ticks": self.n_ticks,
                "clock": self.clock, "rtf": self.rtf, "backend": self.backend,
                "run_id": self.run_id, "namespace": self.namespace,
                "schedule": self.schedule.to_dict(), "sections": self.sections, "origins": self.origins,
                "rt_priority": self.rt_priority}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunSpec:
        if data.get("version") != SPEC_VERSION:
            raise ValueError(f"run spec version {data.get('version')!r}, this vshp_ros reads {SPEC_VERSION}")
        return cls(str(data["scenario_name"]), dict(data["scenario"]), dict(data["sections"]),
                   dict(data["origins"]), float(data["duration_s"]), float(data["tick_s"]), int(data["n_ticks"]),
                   str(data["clock"]), float(data["rtf"]), Schedule.from_dict(data["schedule"]),
                   str(data.get("backend", "")), int(data.get("rt_priority", 0)))

    def write(self, path: Path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=1))
        return path

    @classmethod
    def read(cls, path: Path | str, flag: str = "--spec") -> RunSpec:
        """The spec in `path`; InputError naming `flag` if it is missing or not a run spec."""
        path = Path(path)
        try:
            return cls.from_dict(json.loads(path.read_text()))
        except FileNotFoundError:
            raise InputError(f"{flag} {path}: no such file") from None
        except (OSError, UnicodeDecodeError) as err:
            raise InputError(f"{flag} {path}: cannot be read: {err}") from None
        except (ValueError, KeyError, TypeError, IndexError, AttributeError) as err:
            raise InputError(f"{flag} {path}: not a run spec written by `vshp run` "
                             f"({type(err).__name__}: {err})") from None


def _scenario_values(scenario: Any) -> dict[str, Any]:
    values = dataclasses.asdict(scenario)
    values["events"] = [dict(e) for e in values["events"]]
    return json.loads(json.dumps(values))  # plain JSON types (tuples -> lists)


def check_duration(duration_s: Any, flag: str = "--duration") -> float:
    from ..settings.scenario import MAX_DURATION_S

    if not (isinstance(duration_s, int | float) and not isinstance(duration_s, bool) and math.isfinite(duration_s)
            and 0 < duration_s <= MAX_DURATION_S):
        raise InputError(f"{flag} must be positive, finite and at most {MAX_DURATION_S:.0e} s; got {duration_s}")
    return float(duration_s)


def check_rtf(rtf: Any, flag: str = "--rtf") -> float:
    if not (isinstance(rtf, int | float) and not isinstance(rtf, bool) and math.isfinite(rtf) and rtf > 0):
        raise InputError(f"{flag} {rtf}: the real-time factor must be a finite number > 0")
    return float(rtf)


def check_clock(clock: str, flag: str = "--clock") -> str:
    if clock not in CLOCKS:
        raise InputError(f"{flag} {clock}: unknown clock; choose one of {', '.join(CLOCKS)}")
    return clock


def build_spec(scenario_name: str, scenario: Any, cfg: Any, *, duration_s: float | None = None,
               clock: str = "sync", rtf: float = 1.0, run_id: str = "", namespace: str | None = None,
               backend: str = "") -> RunSpec:
    """The run spec of a resolved scenario and Config (config.resolve): every check that needs
    no node built (duration, tick, clock, rtf, namespace, every node's settings and period).
    Raises InputError naming the flag or key."""
    check_clock(clock)
    check_rtf(rtf)
    duration = check_duration(scenario.duration_s if duration_s is None else duration_s)
    tick = tick_of(cfg)
    schedule = schedule_of(cfg, scenario, tick, run_id, namespace)  # every node's settings and period first
    n_ticks = n_ticks_of(duration, tick)
    if n_ticks < 1:
        raise InputError(f"--duration {duration}: shorter than one tick ({tick} s)")
    return RunSpec(scenario_name, _scenario_values(scenario), json.loads(json.dumps(cfg.sections)),
                   dict(cfg.origins), duration, tick, n_ticks, clock, float(rtf), schedule, backend)


__all__ = ["NS", "RUN_SPEC", "RunSpec", "build_spec", "check_clock", "check_duration", "check_rtf", "schedule_of",
           "tick_of"]

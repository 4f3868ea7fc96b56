"""Settings of the distributed (dds) runs: `run.dds_transport` of config/transport.yaml (alias:
`dds_transport`, its old section)."""

from __future__ import annotations

from dataclasses import dataclass

from .base import param

SECTION = "dds_transport"


@dataclass(frozen=True)
class RestartSettings:
    """Realtime runs: the launcher restarts a node of `nodes` that died (issue 14 item 3);
    a sync run never restarts (a death fails it: the run must stay deterministic)."""

    enabled: bool = param("realtime: restart a node of `nodes` that died (false: its death fails the run)",
                          unit="-")
    delay_s: float = param("wall seconds between a node's death and its restart (a crash loop does not "
                           "spin; the governor holds the unit meanwhile)", unit="s", lo=0, hi=60)
    max_restarts: int = param("restarts per node in one run; one more death fails the run", unit="-",
                              lo=0, hi=100)
    nodes: tuple[str, ...] = param("the nodes that may be restarted: estimators and controllers (the "
                                   "plant is the unit itself, not restarted)", unit="-")


@dataclass(frozen=True)
class DdsTransportSettings:
    sync_timeout_s: float = param("sync clock: longest wait for an owed input before a node steps without it "
                                  "(a sync timeout: a warning on stderr, counted in metrics.json)",
                                  unit="s", lo=0, lo_open=True)
    max_sync_timeouts: int = param("sync clock: a run with more sync timeouts than this (over all nodes) "
                                   "fails", unit="-", lo=0)
    foreign_inputs: str = param("what a run does when a node received messages from writers outside "
                                "the run (always rejected and counted), or a second writer claimed the "
                                "run on a topic with one producer (kept apart): warn or fail",
                                choices=("warn", "fail"))
    recorder_flush_s: float = param("the recorder closes an MCAP chunk and flushes bag.mcap at least this "
                                    "often: at most this much is lost if it is killed", unit="s",
                                    lo=0, lo_open=True, hi=60)
    restart: RestartSettings  # realtime: restarting a node that died (transport/restart.py)
    realtime_gc: str = param("realtime clock: idle = start-up objects frozen, garbage collected only between "
                             "steps; auto = Python's own collector (may pause a step)", choices=("idle", "auto"),
                             default="idle")

    def __post_init__(self) -> None:
        from ..nodes.registry import ALL_NODES
        from .base import SettingsError

        for name in self.restart.nodes:
            if name not in ALL_NODES:
                raise SettingsError(f"{SECTION}.restart.nodes", f"unknown node {name!r}; known: {', '.join(ALL_NODES)}")
            if name == "plant_simulator":
                raise SettingsError(f"{SECTION}.restart.nodes", "plant_simulator is the unit itself: a restarted "
                                    "plant would be a different unit; it is never restarted")

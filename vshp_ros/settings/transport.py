"""Settings of the distributed (dds) runs: the `dds_transport` section of config/transport.yaml."""

from __future__ import annotations

from dataclasses import dataclass

from .base import param

SECTION = "dds_transport"


@dataclass(frozen=True)
class DdsTransportSettings:
    sync_timeout_s: float = param("sync clock: longest wait for an owed input before a node steps without it "
                                  "(a sync timeout: a warning on stderr, counted in metrics.json)",
                                  unit="s", lo=0, lo_open=True)
    max_sync_timeouts: int = param("sync clock: a run with more sync timeouts than this (over all nodes) "
                                   "fails", unit="-", lo=0)
    foreign_inputs: str = param("what a run does when a node received messages from writers outside "
                                "the run (always rejected and counted): warn or fail",
                                choices=("warn", "fail"))
    recorder_flush_s: float = param("the recorder closes an MCAP chunk and flushes bag.mcap at least this "
                                    "often: at most this much is lost if it is killed", unit="s",
                                    lo=0, lo_open=True, hi=60)
    realtime_gc: str = param("realtime clock: idle = start-up objects frozen, garbage collected only between "
                             "steps; auto = Python's own collector (may pause a step)", choices=("idle", "auto"),
                             default="idle")

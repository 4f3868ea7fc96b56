"""Settings of a run as a whole: the `run` section (config/run.yaml, config/transport.yaml).

The base tick T_b and the transport settings belong to no node: they sit here, once. Their
older places stay as aliases (config.py): `plant_simulator.period_s` is the base tick (the
plant's period, which it mirrors), and `dds_transport.*` and a file section `dds_transport`
are `run.dds_transport.*`.
"""

from __future__ import annotations

from dataclasses import dataclass

from .base import param
from .transport import DdsTransportSettings

SECTION = "run"
#: the base tick's key inside the run section
BASE_TICK = "base_tick_s"


@dataclass(frozen=True)
class RunSettings:
    base_tick_s: float = param("base tick T_b: the plant's integration step and period; every node period is a "
                               "whole number of it (alias: plant_simulator.period_s)", unit="s",
                               source="docs/architecture.md §3; bounds: at most 10 s, as every node period",
                               lo=0, lo_open=True, hi=10)
    dds_transport: DdsTransportSettings  # distributed runs (alias: dds_transport.*)

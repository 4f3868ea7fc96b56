"""Plausibility ranges of the numeric fields nodes accept on their inputs, per unit unless named.

A message with a field outside its range is rejected and counted (nodes/base.py
`check_message`), as a plant controller rejects a reading outside its sensor's span: it is a
fault of the sender, never a state to act on. The ranges are wide on purpose, well beyond any
state the plant can reach (docs/architecture.md §7: g* end stops 0.1–1.3, converter 0–1), so
that they catch broken or hostile senders, not transients; one field has one range wherever
it is read.
"""

from __future__ import annotations

import math

PLAUSIBLE: dict[str, tuple[float, float]] = {
    "g": (-0.5, 2.0),           # guide vane opening (measured or estimated)
    "g_ref": (-1.0, 3.0),       # requested opening: the plant's servo clips it to its end stops
    "q": (-1.0, 3.0),           # turbine flow
    "q_hr": (-1.0, 3.0),        # headrace flow
    "h_st": (-1.0, 3.0),        # surge tank head
    "h": (-1.0, 3.0),           # turbine head
    "p_m": (-2.0, 3.0),         # mechanical power
    "p_g": (-2.0, 3.0),         # converter power
    "p_g_ref": (-2.0, 3.0),     # VSG power reference: the plant's converter clips it
    "p_g_cmd": (-2.0, 3.0),     # converter command
    "omega": (0.05, 3.0),       # turbine speed: near standstill or beyond runaway is a sensor fault
    "delta_f": (-0.5, 0.5),     # grid frequency deviation (±50 %)
    "rocof": (-10.0, 10.0),     # pu/s
    "p_pb": (-10.0, 10.0),      # grid power balance
    "h_grid": (0.0, 1e4),       # grid inertia on the VSHP base, s
    "magnitude": (0.0, 2.0),    # voltage magnitude
    "angle": (-math.pi, math.pi),  # rad, wrapped
}


def plausible(*fields: str) -> dict[str, tuple[float, float]]:
    """The ranges of `fields`, for a Port's `limits`."""
    return {f: PLAUSIBLE[f] for f in fields}

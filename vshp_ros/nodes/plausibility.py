"""Plausibility ranges of the numeric fields nodes accept on their inputs, per unit unless named.

A message with a field outside its range is rejected and counted (nodes/input_checks.py
`check_message`), as a plant controller rejects a reading outside its sensor's span: it is a
fault of the sender, never a state to act on. The ranges are wide on purpose, well beyond any
state the plant can reach (docs/architecture.md §7: g* end stops 0.1–1.3, converter 0–1), so
that they catch broken or hostile senders, not transients; one field has one range wherever
it is read.
"""

from __future__ import annotations

from ..models.layout import PLANT_STATE

PLAUSIBLE: dict[str, tuple[float, float]] = {
    **PLANT_STATE.limits(),     # every state field's span, declared once (models/layout.py)
    "p_pb": (-10.0, 10.0),      # grid power balance
    "magnitude": (0.0, 2.0),    # voltage magnitude
}


def plausible(*fields: str) -> dict[str, tuple[float, float]]:
    """The ranges of `fields`, for a Port's `limits`."""
    return {f: PLAUSIBLE[f] for f in fields}

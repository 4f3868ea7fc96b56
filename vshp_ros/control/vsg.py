"""Virtual synchronous generator (VSG) power law of the grid converter."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class VsgOutput:
    p_g_cmd: float  # converter power command, clipped to the converter limits
    p_g_law: float  # what eq. (5) asked for before clipping
    saturated: bool  # the law asked for a value outside [p_min, p_max]


def vsg_power(p_g_ref: float, delta_f: float, rocof: float, k_p: float, k_d_s: float,
              p_min: float, p_max: float) -> VsgOutput:
    """Eq. (5) with delta_f = f - f* (docs/architecture.md §7): P_g = P_g* - k_p delta_f - k_d d(delta_f)/dt,
    clipped to the converter range [p_min, p_max]; `saturated` when the clip was active."""
    law = p_g_ref - k_p * delta_f - k_d_s * rocof
    cmd = min(p_max, max(p_min, law))
    return VsgOutput(p_g_cmd=cmd, p_g_law=law, saturated=cmd != law)

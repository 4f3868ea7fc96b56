"""Grid converter active power loop: a fast first-order lag on the VSG command."""

import math


def clip_command(p_g_cmd: float, p_min: float, p_max: float) -> float:
    """The converter delivers power within [p_min, p_max] only."""
    return min(p_max, max(p_min, p_g_cmd))


def converter_power(p_g_start: float, p_g_cmd: float, elapsed_s: float, t_c_s: float) -> float:
    """P_g after `elapsed_s` of the lag dP_g/dt = (P_g,cmd - P_g)/T_c with the command held
    (exact solution, so the fast converter pole sets no limit on the integration step)."""
    return p_g_cmd + (p_g_start - p_g_cmd) * math.exp(-elapsed_s / t_c_s)

"""Guide vane servo."""


def guide_vane_rate(g: float, g_ref: float, t_g_s: float) -> float:
    """Eq. (1): dg/dt = (g* - g)/T_G."""
    return (g_ref - g) / t_g_s

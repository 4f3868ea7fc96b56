"""Turbine and generator rotor."""


def speed_rate(omega: float, p_m: float, p_g: float, omega_ref: float, h_s: float, d: float) -> float:
    """Eq. (4): 2 H omega d(omega)/dt = P_m - P_g - D (omega - omega*) omega."""
    return (p_m - p_g - d * (omega - omega_ref) * omega) / (2.0 * h_s * omega)

"""The contact law of the instrumented tool-target pair, and its closed forms.

The normal force is Hunt-Crossley, ``F = k * delta**n * (1 + alpha * delta_dot)``, clamped at zero
(a contact pulls nothing). The damping ``alpha`` is set per impact from the approach speed
``v_in`` as ``alpha = c(e, n) / v_in``; with that scaling the impact is self-similar in speed, so
the coefficient of restitution is the same at every speed. ``c(e, n)`` is not taken from an
approximate formula (Flores, Lankarani-Nikravesh): it is solved numerically once per (e, n) so that
a mass hitting a rigid wall leaves with exactly ``e`` times its approach speed.

The closed forms (ISO/TS 15066 Annex A linear impact, Hertz contact time, power-law contact time)
are here too, so the tests and the sub-step sizing share one source.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

from scipy.optimize import brentq
from scipy.special import gamma

from envs.validate import check_number, check_positive

__all__ = [
    "HuntCrossley",
    "damping_constant",
    "effective_modulus",
    "hertz_contact_time",
    "hertz_stiffness",
    "linear_half_period",
    "linear_peak_force",
    "power_law_contact_time",
    "power_law_max_indentation",
    "reduced_mass",
]


def reduced_mass(m1_kg: float, m2_kg: float) -> float:
    """Two-body reduced mass ``(1/m1 + 1/m2)**-1`` (ISO/TS 15066 Annex A, mu). ``inf`` is a wall."""
    if math.isinf(m1_kg):
        return m2_kg
    if math.isinf(m2_kg):
        return m1_kg
    return 1.0 / (1.0 / m1_kg + 1.0 / m2_kg)


def linear_peak_force(speed_mps: float, mass_kg: float, stiffness_n_per_m: float) -> float:
    """Peak force of an undamped linear-spring impact, ``F = v * sqrt(mu * k)`` (ISO/TS 15066 A.3)."""
    return speed_mps * math.sqrt(mass_kg * stiffness_n_per_m)


def linear_half_period(mass_kg: float, stiffness_n_per_m: float) -> float:
    """Contact duration of an undamped linear-spring impact, ``T = pi * sqrt(mu / k)``, in s."""
    return math.pi * math.sqrt(mass_kg / stiffness_n_per_m)


def effective_modulus(e1_pa: float, nu1: float, e2_pa: float, nu2: float) -> float:
    """Hertz effective modulus ``E*``, ``1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2``, in Pa."""
    return 1.0 / ((1.0 - nu1**2) / e1_pa + (1.0 - nu2**2) / e2_pa)


def hertz_stiffness(e_star_pa: float, radius_m: float) -> float:
    """Hertz sphere-on-flat stiffness ``k = 4/3 * E* * sqrt(R)``, in N/m^1.5."""
    return 4.0 / 3.0 * e_star_pa * math.sqrt(radius_m)


def hertz_contact_time(mass_kg: float, radius_m: float, e_star_pa: float, speed_mps: float) -> float:
    """Elastic Hertz contact time ``t_c = 2.87 * (m^2 / (R * E*^2 * v))**(1/5)``, in s (Johnson)."""
    return 2.87 * (mass_kg**2 / (radius_m * e_star_pa**2 * speed_mps)) ** 0.2


def power_law_max_indentation(mass_kg: float, stiffness: float, exponent: float, speed_mps: float) -> float:
    """Maximum indentation of an undamped ``F = k delta^n`` impact, from energy balance, in m."""
    return ((exponent + 1.0) * mass_kg * speed_mps**2 / (2.0 * stiffness)) ** (1.0 / (exponent + 1.0))


def power_law_contact_time(mass_kg: float, stiffness: float, exponent: float, speed_mps: float) -> float:
    """Contact time of an undamped ``F = k delta^n`` impact, in s.

    ``t_c = 2 * delta_max / v * I(n)`` with ``I(n) = sqrt(pi) * G(1 + 1/(n+1)) / G(1/2 + 1/(n+1))``;
    it gives ``pi * sqrt(m/k)`` for ``n = 1`` and the Hertz 2.87 law for ``n = 1.5``.

    >>> round(power_law_contact_time(2.0, 8.0e3, 1.0, 0.1) / (math.pi * math.sqrt(2.0 / 8.0e3)), 6)
    1.0
    """
    p = 1.0 / (exponent + 1.0)
    integral = math.sqrt(math.pi) * float(gamma(1.0 + p) / gamma(0.5 + p))
    return 2.0 * power_law_max_indentation(mass_kg, stiffness, exponent, speed_mps) / speed_mps * integral


@lru_cache(maxsize=64)
def damping_constant(restitution: float) -> float:
    """Dimensionless Hunt-Crossley damping ``c`` giving restitution ``e`` against a rigid wall.

    The damping of one impact is ``alpha = c / v_in`` (s/m). Integrating
    ``m v dv/dx = -k x^n (1 + alpha v)`` over a whole contact, the spring work cancels and what is
    left, ``c - ln(1 + c) = -c e - ln(1 - c e)``, holds for every exponent ``n`` and every speed
    (the force never clamps, since ``c e < 1``). This solves it for ``c``.

    Args:
        restitution: target coefficient of restitution, in (0, 1].

    Raises:
        ValueError: ``restitution`` outside (0, 1].

    >>> round(damping_constant(0.5), 4)
    1.4328
    """
    check_number("restitution", restitution, lo=0, hi=1, lo_open=True)
    if restitution == 1.0:
        return 0.0
    e = restitution

    def residual(c: float) -> float:
        return (c - math.log1p(c)) - (-c * e - math.log1p(-c * e))

    # residual ~ c^2 (1 - e^2) / 2 > 0 for small c; it falls to -inf as c e -> 1.
    return brentq(residual, 1e-12, (1.0 - 1e-15) / e, xtol=1e-14, rtol=1e-13)


@dataclass(frozen=True, kw_only=True)
class HuntCrossley:
    """Hunt-Crossley contact law ``F = k delta^n (1 + alpha delta_dot)`` with per-impact damping.

    Attributes:
        stiffness: ``k`` in N/m^n.
        exponent: ``n``, dimensionless.
        restitution: coefficient of restitution ``e`` against a rigid wall, held at every speed.
    """

    stiffness: float
    exponent: float
    restitution: float

    def __post_init__(self) -> None:
        check_positive("stiffness", self.stiffness, unit="N/m^n")
        check_number("exponent", self.exponent, lo=0.5, hi=3)
        check_number("restitution", self.restitution, lo=0, hi=1, lo_open=True)

    @property
    def damping_c(self) -> float:
        """Dimensionless damping constant ``c(e, n)``."""
        return damping_constant(self.restitution)

"""Contact force pulses of the modal paper's impactors: an aluminium impact hammer and a human hand.

* :class:`HammerImpact`: Hertz contact of the hammer's aluminium tip on the aluminium link
  (Johnson, Contact Mechanics, Sec. 11.4): ``δ_max = (15 m v² / (16 E* √R))^(2/5)``,
  ``F_max = (4/3) E* √R δ_max^(3/2)``, contact duration ``t_c = 2.94 δ_max / v``; the force-time
  history is the closed form's close approximation ``F(t) = F_max sin(π t / t_c)^(3/2)`` (the
  indentation ``δ(t) ≈ δ_max sin(π t / t_c)``) [D]. A 0.16 kg hammer [R] (PCB 086C03 class) at
  0.1-0.6 m/s gives 0.2-0.3 ms and 0.15-1.3 kN: a short, broadband pulse (flat to a few kHz).
* :class:`HandImpact`: the project's ISO/TS 15066 hand surrogate (:data:`envs.physics.materials.MATERIALS`
  ``"hand"``: effective spring 75 kN/m, effective mass 0.6 kg, ISO/TS 15066 Table A.2/A.3) in series
  with the much stiffer Shore 70A pad: a linear spring-mass contact [D], ``t_c = π √(m / k)``
  (7.8 ms against the arm's 2 kg), ``F(t) = v √(k m) sin(π t / t_c)``: a long, narrowband pulse (its spectrum falls off
  above ``≈ 1.5 / t_c`` = 170 Hz).

The struck arm's effective mass at a contact (``structure_mass_kg``, 2 kg [D]: a link's few kg
held by the drives) enters both as the reduced mass ``m = m_i m_s / (m_i + m_s)``.

>>> h = HammerImpact()
>>> f, t_c = h.force(0.5, np.arange(0.0, 1e-3, 1e-5))
>>> 1.5e-4 < t_c < 3.5e-4, float(np.trapezoid(f, dx=1e-5) / (2 * h.reduced_mass_kg * 0.5)) > 0.95
(True, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from envs.physics.materials import MATERIALS

__all__ = ["IMPACTORS", "HammerImpact", "HandImpact", "check_impactor"]


def _pos(name: str, v: float) -> None:
    if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a positive number, got {v!r}")


@dataclass(frozen=True, kw_only=True)
class HammerImpact:
    """Hertz contact of an aluminium hammer tip on an aluminium link.

    Attributes:
        hammer_mass_kg: the hammer's head and handle's effective mass (PCB 086C03: 0.16 kg [R]).
        tip_radius_m: the tip's radius (5 mm hemispherical aluminium tip [R]).
        link_radius_m: the struck tube's radius (43 mm, the xArm6 forearm [D]).
        youngs_modulus_pa: aluminium's E for tip and link (70 GPa [R]).
        poisson: aluminium's ν (0.33 [R]).
        structure_mass_kg: the arm's effective mass at the contact [D].
        material: ``info["material"]``'s name of this impactor (the metal tip).
    """

    hammer_mass_kg: float = 0.16
    tip_radius_m: float = 0.005
    link_radius_m: float = 0.043
    youngs_modulus_pa: float = 70e9
    poisson: float = 0.33
    structure_mass_kg: float = 2.0
    material: str = "metal"

    def __post_init__(self) -> None:
        for name in ("hammer_mass_kg", "tip_radius_m", "link_radius_m", "youngs_modulus_pa", "structure_mass_kg"):
            _pos(name, getattr(self, name))
        if not 0.0 <= self.poisson < 0.5:
            raise ValueError(f"poisson must be in [0, 0.5), got {self.poisson!r}")

    @property
    def reduced_mass_kg(self) -> float:
        """``m_h m_s / (m_h + m_s)``, kg."""
        return self.hammer_mass_kg * self.structure_mass_kg / (self.hammer_mass_kg + self.structure_mass_kg)

    @property
    def contact_modulus_pa(self) -> float:
        """``E* = E / (2 (1 - ν²))`` for two equal materials, Pa."""
        return self.youngs_modulus_pa / (2.0 * (1.0 - self.poisson**2))

    @property
    def contact_radius_m(self) -> float:
        """``R* = (1/R_tip + 1/R_link)^-1`` (the tube's curvature across its axis), m."""
        return 1.0 / (1.0 / self.tip_radius_m + 1.0 / self.link_radius_m)

    def peak_and_duration(self, speed_mps: float) -> tuple[float, float]:
        """``(F_max, t_c)`` in N and s for an impact at ``speed_mps``."""
        _pos("speed_mps", speed_mps)
        e, r, m = self.contact_modulus_pa, self.contact_radius_m, self.reduced_mass_kg
        d_max = (15.0 * m * speed_mps**2 / (16.0 * e * math.sqrt(r))) ** 0.4
        return 4.0 / 3.0 * e * math.sqrt(r) * d_max**1.5, 2.94 * d_max / speed_mps

    def force(self, speed_mps: float, t_s: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
        """Force magnitude (N) at times ``t_s`` (s, from the first touch) and the contact duration (s)."""
        f_max, t_c = self.peak_and_duration(speed_mps)
        t = np.asarray(t_s, dtype=np.float64)
        inside = (t >= 0.0) & (t <= t_c)
        return np.where(inside, f_max * np.abs(np.sin(np.pi * np.clip(t, 0.0, t_c) / t_c)) ** 1.5, 0.0), t_c


@dataclass(frozen=True, kw_only=True)
class HandImpact:
    """A hand striking the link: the ISO/TS 15066 hand surrogate as a linear spring-mass contact.

    Attributes:
        structure_mass_kg: the arm's effective mass at the contact [D].
        material: the project's body-surrogate material (its ``body`` region gives k and m).
    """

    structure_mass_kg: float = 2.0
    material: str = "hand"

    def __post_init__(self) -> None:
        _pos("structure_mass_kg", self.structure_mass_kg)
        body = MATERIALS[self.material].body if self.material in MATERIALS else None
        if body is None:
            allowed = [n for n, m in MATERIALS.items() if m.body is not None]
            raise ValueError(f"material {self.material!r} is not a body surrogate; allowed: {allowed}")

    @property
    def stiffness_n_per_m(self) -> float:
        """The body region's effective spring (ISO/TS 15066 Table A.2), N/m."""
        return MATERIALS[self.material].body.stiffness_n_per_m

    @property
    def reduced_mass_kg(self) -> float:
        """The body region's effective mass (Table A.3) against the arm's, kg."""
        m = MATERIALS[self.material].body.mass_kg
        return m * self.structure_mass_kg / (m + self.structure_mass_kg)

    def peak_and_duration(self, speed_mps: float) -> tuple[float, float]:
        """``(F_max, t_c)`` in N and s for an impact at ``speed_mps``."""
        _pos("speed_mps", speed_mps)
        k, m = self.stiffness_n_per_m, self.reduced_mass_kg
        return speed_mps * math.sqrt(k * m), math.pi * math.sqrt(m / k)

    def force(self, speed_mps: float, t_s: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
        """Force magnitude (N) at times ``t_s`` (s, from the first touch) and the contact duration (s)."""
        f_max, t_c = self.peak_and_duration(speed_mps)
        t = np.asarray(t_s, dtype=np.float64)
        inside = (t >= 0.0) & (t <= t_c)
        return np.where(inside, f_max * np.sin(np.pi * np.clip(t, 0.0, t_c) / t_c), 0.0), t_c


IMPACTORS = ("hammer", "hand")


def check_impactor(name: str) -> HammerImpact | HandImpact:
    """The impactor model of ``name``; a ValueError names the allowed ones."""
    if name == "hammer":
        return HammerImpact()
    if name == "hand":
        return HandImpact()
    raise ValueError(f"unknown impactor {name!r}; allowed: {', '.join(IMPACTORS)}")

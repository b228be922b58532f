"""Joint friction of the arms, from a published identification, and where it acts.

**Panda.** Gaz, Cognetti, Oliva, Robuffo Giordano & De Luca, "Dynamic Identification of the Franka
Emika Panda Robot With Retrieval of Feasible Parameters Using Penalty-Based Optimization", IEEE RA-L
4(4):4147-4154, 2019; the values are the authors' public code (``marcocognetti/FrankaEmikaPandaDynModel``,
``franka_model.h``), docs/physics.md section 7.2 [V]. Per joint,

``tau_f(dq) = phi1 / (1 + exp(-phi2 (dq + phi3))) - phi1 / (1 + exp(-phi2 phi3))``,

a sigmoid of total height ``phi1`` centred at ``dq = -phi3``, shifted so that ``tau_f(0) = 0``: it
saturates at ``phi1 (1 - s0)`` for fast positive motion and at ``-phi1 s0`` for fast negative motion,
``s0 = 1 / (1 + exp(-phi2 phi3))`` (about 1/2: nearly odd), with the slope ``phi1 phi2 s0 (1 - s0)`` at
rest (a viscous-like smooth Coulomb term, no stiction).

**Which side of the torque sensor.** The Panda's joint torque sensors sit after the gear, on the link
side (docs/physics.md section 3), and Gaz et al. regressed the *measured* torques ``tau_J`` on
``M(q) ddq + C(q, dq) dq + g(q) + tau_f(dq)``. The gear's own (motor-side) friction is upstream of the
sensor: it never appears in ``tau_J``, and the Panda's joint torque loop, which closes on ``tau_J``,
overcomes it. What Gaz identified is therefore the friction between the sensor and the link (output
bearing, seals, the sensor's own hysteresis as seen in ``tau_J``), and it acts on the **link side**:
the link is driven by ``tau_J - tau_f(dq)`` while the sensor reads ``tau_J``. Consequences:

* the link-side torque observation contains ``tau_J`` = the commanded joint torque (plus the
  transmission's ringing), not the torque that accelerates the link;
* a momentum observer on ``tau_J`` with a friction-free model sees ``r = tau_ext - tau_f(dq)``: a
  residual of up to ``phi1 / 2`` (0.15-0.64 Nm on the Panda) whenever a joint moves faster than
  about ``3 / phi2`` (0.2-0.6 rad/s), and nothing at rest. An observer that subtracts Gaz's model
  removes it.

In the world step this is ``tau_J`` less the friction for the torque handed to PyBullet, with
``tau_J`` kept for the sensors. The world takes the friction linearly implicitly
(:meth:`GazFriction.implicit_link_torque`): near rest the model is a viscous term of slope
``phi1 phi2 s0 (1 - s0)`` (up to 1.8 Nm s/rad), and on a light distal joint (the wrist's last joint,
effective inertia ``1 / (M^-1)_77``, about 5e-4 kg m^2 on the Panda) an explicit 1 ms step of it has ``c dt / I`` of
about 3 and diverges; the implicit form is stable at any step and equals ``tau_f(dq)`` in steady motion.

**iiwa.** Stürz, Affolter & Smith, "Parameter identification of the KUKA LBR iiwa robot including
constraints on physical feasibility", IFAC-PapersOnLine 50(1), 2017, identified Coulomb and viscous
friction per joint (docs/physics.md section 7.2), but their values could not be retrieved (the paper's text was not
reachable from here). The iiwa model is therefore the Panda's, scaled: ``phi1`` per joint by the ratio of
the joints' torque limits (iiwa 14 datasheet 320/320/176/176/110/40/40 Nm over the Panda's
87/87/87/87/12/12/12 Nm), ``phi2`` and ``phi3`` kept. The reason: both arms use strain-wave gears with
link-side torque sensors, and a strain-wave gear's friction torques (catalogue no-load running and
starting torques) grow with its size, which its torque rating sets; the ratio of torque limits is the
ratio of size classes, and the velocity shape has no better source. Tagged [D]; replace it with
Stürz et al.'s values once they are read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = [
    "FRICTION",
    "IIWA_FRICTION",
    "PANDA_FRICTION",
    "GazFriction",
    "check_friction_robot",
    "gaz_friction_torque",
]


@dataclass(frozen=True, kw_only=True)
class GazFriction:
    """Per-joint friction ``tau_f = phi1/(1+exp(-phi2 (dq+phi3))) - phi1/(1+exp(-phi2 phi3))`` (Gaz 2019).

    Acts on the link side of the joint torque sensor (see the module docstring).

    Attributes:
        phi1_nm: sigmoid height per joint, Nm.
        phi2_s_per_rad: sigmoid steepness per joint, s/rad.
        phi3_radps: sigmoid offset per joint, rad/s.
    """

    phi1_nm: tuple[float, ...]
    phi2_s_per_rad: tuple[float, ...]
    phi3_radps: tuple[float, ...]

    def __post_init__(self) -> None:
        n = len(self.phi1_nm)
        if n == 0 or len(self.phi2_s_per_rad) != n or len(self.phi3_radps) != n:
            raise ValueError(
                f"phi1, phi2, phi3 must have one equal, non-zero length, got "
                f"{len(self.phi1_nm)}, {len(self.phi2_s_per_rad)}, {len(self.phi3_radps)}"
            )
        if not all(x >= 0.0 for x in self.phi1_nm):
            raise ValueError(f"phi1_nm must be >= 0, got {self.phi1_nm!r}")
        if not all(x > 0.0 for x in self.phi2_s_per_rad):
            raise ValueError(f"phi2_s_per_rad must be positive, got {self.phi2_s_per_rad!r}")
        if not all(math.isfinite(x) for x in self.phi3_radps):
            raise ValueError(f"phi3_radps must be finite, got {self.phi3_radps!r}")

    @property
    def dof(self) -> int:
        """Number of joints."""
        return len(self.phi1_nm)

    @property
    def arrays(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(phi1, phi2, phi3)`` as float arrays, for :func:`gaz_friction_torque`."""
        return (
            np.asarray(self.phi1_nm, float),
            np.asarray(self.phi2_s_per_rad, float),
            np.asarray(self.phi3_radps, float),
        )

    def torque(self, joint_velocity_radps: NDArray[np.float64]) -> NDArray[np.float64]:
        """Friction torque per joint, Nm, opposing the link's motion (vectorised; shape ``(..., dof)``).

        >>> PANDA_FRICTION.torque(np.zeros(7)).tolist()
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        >>> round(float(PANDA_FRICTION.torque(np.full(7, 0.5))[3]), 4)
        0.5144
        """
        dq = np.asarray(joint_velocity_radps, dtype=float)
        if dq.shape[-1:] != (self.dof,):
            raise ValueError(f"joint_velocity_radps must end in {self.dof} joints, got shape {dq.shape}")
        p1, p2, p3 = self.arrays
        return p1 * (_expit(p2 * (dq + p3)) - _expit(p2 * p3))

    def saturation_nm(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Limits of the friction for fast motion: ``(tau_f(+inf), tau_f(-inf))`` per joint, Nm."""
        p1, p2, p3 = self.arrays
        s0 = _expit(p2 * p3)
        return p1 * (1.0 - s0), -p1 * s0

    def applied_link_torque(
        self, sensor_torque_nm: NDArray[np.float64], joint_velocity_radps: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """The torque that drives the link: the link-side sensor's torque less the friction, Nm."""
        return np.asarray(sensor_torque_nm, dtype=float) - self.torque(joint_velocity_radps)

    def slope(self, joint_velocity_radps: NDArray[np.float64]) -> NDArray[np.float64]:
        """``d tau_f / d dq`` per joint, Nm s/rad (``phi1 phi2 s (1 - s)``, ``s`` the sigmoid at ``dq``)."""
        dq = np.asarray(joint_velocity_radps, dtype=float)
        p1, p2, p3 = self.arrays
        s = _expit(p2 * (dq + p3))
        return p1 * p2 * s * (1.0 - s)

    def implicit_link_torque(
        self,
        sensor_torque_nm: NDArray[np.float64],
        joint_velocity_radps: NDArray[np.float64],
        free_acceleration_radps2: NDArray[np.float64],
        mass_matrix: NDArray[np.float64],
        dt_s: float,
    ) -> NDArray[np.float64]:
        """The links' torque over a step ``dt_s`` with the friction at the step's end velocity (linearised).

        With ``C = diag(slope(dq))``, ``a`` the joints' acceleration without friction and ``M`` the mass
        matrix at the step's start: the end velocity is ``dq + dt (a - M^-1 tau_f)`` and
        ``tau_f(dq_end) ~ tau_f(dq) + C (dq_end - dq)``, so ``(1 + dt C M^-1) tau_f = b`` with
        ``b = tau_f(dq) + dt C a``, i.e. ``tau_f = b - dt C (M + dt C)^-1 b``. In steady motion
        (``a = M^-1 tau_f(dq)``) this is ``tau_f(dq)``; near rest it is the implicit Euler step of coupled
        viscous dampers, stable at any ``dt``.

        Returns:
            ``sensor_torque_nm`` less that friction, Nm.
        """
        dq = np.asarray(joint_velocity_radps, dtype=float)
        c_dt = self.slope(dq) * dt_s
        b = self.torque(dq) + c_dt * np.asarray(free_acceleration_radps2, dtype=float)
        tau_f = b - c_dt * np.linalg.solve(np.asarray(mass_matrix, dtype=float) + np.diag(c_dt), b)
        return np.asarray(sensor_torque_nm, dtype=float) - tau_f

    def scaled(self, factors: tuple[float, ...]) -> GazFriction:
        """The same velocity shape with ``phi1`` multiplied per joint by ``factors``."""
        if len(factors) != self.dof or not all(f > 0.0 for f in factors):
            raise ValueError(f"factors must be {self.dof} positive numbers, got {factors!r}")
        return GazFriction(
            phi1_nm=tuple(p * f for p, f in zip(self.phi1_nm, factors, strict=True)),
            phi2_s_per_rad=self.phi2_s_per_rad,
            phi3_radps=self.phi3_radps,
        )


def _expit(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """The logistic function ``1 / (1 + exp(-x))`` without overflow."""
    x = np.asarray(x, dtype=float)
    e = np.exp(-np.abs(x))
    return np.where(x >= 0.0, 1.0 / (1.0 + e), e / (1.0 + e))


# Gaz et al., RA-L 4(4):4147-4154, 2019; FrankaEmikaPandaDynModel franka_model.h (docs/physics.md section 7.2) [V].
PANDA_FRICTION = GazFriction(
    phi1_nm=(0.54615, 0.87224, 0.64068, 1.2794, 0.83904, 0.30301, 0.56489),
    phi2_s_per_rad=(5.1181, 9.0657, 10.136, 5.5903, 8.3469, 17.133, 10.336),
    phi3_radps=(0.039533, 0.025882, -0.04607, 0.036194, 0.026226, -0.021047, 0.0035526),
)

# Torque limits: Panda URDF / datasheet, LBR iiwa 14 datasheet (envs.model.robots effort_limits_nm).
_PANDA_LIMITS_NM = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
_IIWA_LIMITS_NM = (320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0)
# [D]: the Panda's model scaled by the ratio of torque limits (see the module docstring).
IIWA_FRICTION = PANDA_FRICTION.scaled(tuple(i / p for i, p in zip(_IIWA_LIMITS_NM, _PANDA_LIMITS_NM, strict=True)))

FRICTION: dict[str, GazFriction] = {"panda": PANDA_FRICTION, "iiwa": IIWA_FRICTION}


def check_friction_robot(name: str) -> GazFriction:
    """The friction model of robot ``name``; a ValueError names the allowed robots."""
    if not isinstance(name, str) or name not in FRICTION:
        raise ValueError(f"no friction model for robot {name!r}; allowed: {', '.join(FRICTION)}")
    return FRICTION[name]


@njit(cache=True)
def gaz_friction_torque(dq, phi1, phi2, phi3, out):  # pragma: no cover - compiled
    """Compiled Gaz friction: ``out[i] = tau_f,i(dq[i])`` in Nm for the joint velocities ``dq`` (rad/s)."""
    for i in range(dq.size):
        x = phi2[i] * (dq[i] + phi3[i])
        x0 = phi2[i] * phi3[i]
        if x >= 0.0:
            s = 1.0 / (1.0 + math.exp(-x))
        else:
            e = math.exp(x)
            s = e / (1.0 + e)
        if x0 >= 0.0:
            s0 = 1.0 / (1.0 + math.exp(-x0))
        else:
            e0 = math.exp(x0)
            s0 = e0 / (1.0 + e0)
        out[i] = phi1[i] * (s - s0)

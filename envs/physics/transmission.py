"""Load-dependent strain-wave (harmonic drive) transmissions: torsional stiffness and kinematic error.

**Stiffness.** A harmonic drive is softer near zero torque than under load: the catalogues give its
torque-torsion curve (wave generator locked) as three straight segments, ``K1`` from 0 to ``T1``,
``K2`` from ``T1`` to ``T2``, ``K3`` above ``T2``, with ``K1 < K2 < K3``, symmetric in the sign of the
torque (Harmonic Drive AG, CHA series manual 1018854 12/2015 V01, Table 50.4, section 4.2 "Calculation
of the torsion angle", eqs. 68.1-68.4; the same gear values as Harmonic Drive LLC's "CSF & CSG Series"
catalogue, torsional stiffness Tables 41-43). Tuttle & Seering, IEEE T-RA 12(3):368-374, 1996 [R],
measured this softening near zero torque on a harmonic-drive joint. Here :meth:`HarmonicDriveStiffness.torque`
is the torque at a deflection, :meth:`~HarmonicDriveStiffness.deflection` the catalogue's torsion angle
at a torque, and :meth:`~HarmonicDriveStiffness.tangent` the local slope ``K1``/``K2``/``K3``: the
stiffness that small vibrations about a loaded state see.

**The joint.** A robot joint is the gear in series with the rest of its elasticity (the link-side
torque sensor, bearings, structure). :class:`JointTransmission` keeps the gear per joint and a series
stiffness chosen so that, under high load (the ``K3`` segment), the joint has the robot's nominal
elasticity (``envs.model.robots``'s ``joint_elasticity_nm_per_rad``, docs/physics.md section 3 [R]);
:meth:`JointTransmission.stiffness_at` gives the joint-stiffness vector at a joint-torque load, so the
elastic-joint modes (``envs.world.modes.elastic_joint_modes``) can follow the load: lower for the free
arm whose wrist carries almost nothing, higher while the arm presses on something.

**Kinematic error.** The flexspline's two-lobe meshing gives a transmission error at twice the
wave-generator (motor) angle, ``e(q) = a sin(2 N q + phase)`` at the output (Tuttle & Seering 1996
[R]), with ``N`` the gear ratio: its frequency is ``2 N |dq| / 2 pi``, following the motor speed. Its
amplitude is bounded by the catalogue's transmission accuracy (at most 1 arcmin peak-to-peak over an
output revolution for ratios above 50, CHA manual Table 50.3 [V], which also holds the once-per-output-
revolution errors); the two-per-wave-generator-revolution share used here, 0.1 arcmin amplitude
(0.05-0.25), is [R]; :meth:`JointTransmission.draw_mesh` draws each gear's amplitude log-uniformly in
that range and its phase uniformly, per episode. In an elastic joint it acts as a displacement source
in series with the gear (Tuttle & Seering 1996): with the motor held by its loop and the link blocked,
the torque it drives through the joint is ``K_t(tau) e(q)`` (:meth:`JointTransmission.mesh_torque`), so
it too grows with the load. A free link responds through the elastic-joint modes instead
(``envs.world.structure`` drives them with it where ``StructureSpec.gear_error`` is on: by default for
a robot with a transmission model): below its joint resonance the link mostly follows
``e`` and transmits only the small torque that takes, near and above it the torque approaches
``K e``.

Gear sizes: neither Franka nor KUKA publishes its drives. The sizes here are [R], chosen from the
joints' torque limits (Panda 87 / 12 Nm: sizes 20 / 14; iiwa 14 320 / 176 / 110 / 40 Nm: sizes 32 / 25
/ 20 / 17), ratio above 50 (Panda 100, iiwa 160, as ``envs.model.robots``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = [
    "CATALOGUE_STIFFNESS",
    "TRANSMISSIONS",
    "HarmonicDriveStiffness",
    "JointTransmission",
    "check_transmission_robot",
    "hd_tangent_stiffness",
    "hd_torque",
    "mesh_error_rad",
]

_ARCMIN = math.pi / (180.0 * 60.0)


@dataclass(frozen=True, kw_only=True)
class HarmonicDriveStiffness:
    """Three-segment torsional stiffness of one strain-wave gear (output side, wave generator locked).

    Attributes:
        t1_nm: end of the first segment, Nm.
        t2_nm: end of the second segment, Nm.
        k1_nm_per_rad: stiffness from 0 to ``t1_nm``.
        k2_nm_per_rad: stiffness from ``t1_nm`` to ``t2_nm``.
        k3_nm_per_rad: stiffness above ``t2_nm``.
    """

    t1_nm: float
    t2_nm: float
    k1_nm_per_rad: float
    k2_nm_per_rad: float
    k3_nm_per_rad: float

    def __post_init__(self) -> None:
        if not 0.0 < self.t1_nm < self.t2_nm:
            raise ValueError(f"need 0 < t1_nm < t2_nm, got {self.t1_nm!r}, {self.t2_nm!r}")
        if not 0.0 < self.k1_nm_per_rad <= self.k2_nm_per_rad <= self.k3_nm_per_rad:
            raise ValueError(
                f"need 0 < k1 <= k2 <= k3, got {self.k1_nm_per_rad!r}, {self.k2_nm_per_rad!r}, {self.k3_nm_per_rad!r}"
            )

    @property
    def phi1_rad(self) -> float:
        """Torsion at ``t1_nm``, rad."""
        return self.t1_nm / self.k1_nm_per_rad

    @property
    def phi2_rad(self) -> float:
        """Torsion at ``t2_nm``, rad."""
        return self.phi1_rad + (self.t2_nm - self.t1_nm) / self.k2_nm_per_rad

    @property
    def params(self) -> NDArray[np.float64]:
        """``[t1, t2, k1, k2, k3]`` for the compiled kernels."""
        return np.array([self.t1_nm, self.t2_nm, self.k1_nm_per_rad, self.k2_nm_per_rad, self.k3_nm_per_rad])

    def torque(self, deflection_rad: NDArray[np.float64] | float) -> NDArray[np.float64]:
        """Torque through the gear at a torsion (odd, piecewise linear, continuous), Nm."""
        x = np.asarray(deflection_rad, dtype=float)
        a = np.abs(x)
        p1, p2 = self.phi1_rad, self.phi2_rad
        t = np.where(
            a <= p1,
            self.k1_nm_per_rad * a,
            np.where(a <= p2, self.t1_nm + self.k2_nm_per_rad * (a - p1), self.t2_nm + self.k3_nm_per_rad * (a - p2)),
        )
        return np.sign(x) * t

    def deflection(self, torque_nm: NDArray[np.float64] | float) -> NDArray[np.float64]:
        """Torsion at a torque, rad (the catalogue's eqs. 68.1-68.4, odd).

        >>> g = CATALOGUE_STIFFNESS[32]
        >>> round(float(g.deflection(60.0)) / _ARCMIN, 2)  # the CHA manual's worked example: 2.5 arcmin
        2.46
        """
        t = np.asarray(torque_nm, dtype=float)
        a = np.abs(t)
        d = np.where(
            a <= self.t1_nm,
            a / self.k1_nm_per_rad,
            np.where(
                a <= self.t2_nm,
                self.phi1_rad + (a - self.t1_nm) / self.k2_nm_per_rad,
                self.phi2_rad + (a - self.t2_nm) / self.k3_nm_per_rad,
            ),
        )
        return np.sign(t) * d

    def tangent(self, torque_nm: NDArray[np.float64] | float) -> NDArray[np.float64]:
        """Local stiffness at a torque: ``K1``, ``K2`` or ``K3`` by ``|torque|``, Nm/rad."""
        a = np.abs(np.asarray(torque_nm, dtype=float))
        return np.where(
            a < self.t1_nm, self.k1_nm_per_rad, np.where(a < self.t2_nm, self.k2_nm_per_rad, self.k3_nm_per_rad)
        )

    def secant(self, torque_nm: NDArray[np.float64] | float) -> NDArray[np.float64]:
        """Torque over torsion (``K1`` at zero torque), Nm/rad: the stiffness of a static deflection."""
        t = np.asarray(torque_nm, dtype=float)
        a = np.abs(t)
        safe = np.where(a > 0.0, a, 1.0)
        return np.where(a > 0.0, safe / np.abs(self.deflection(safe)), self.k1_nm_per_rad)


# Harmonic Drive AG CHA manual 1018854 12/2015 V01 Table 50.4 (ratio > 50), the gear values of the
# CSF/CSG catalogue (Harmonic Drive LLC, Tables 41-43) [V]: size -> T1, T2 (Nm), K1, K2, K3 (Nm/rad).
CATALOGUE_STIFFNESS: dict[int, HarmonicDriveStiffness] = {
    14: HarmonicDriveStiffness(t1_nm=2.0, t2_nm=6.9, k1_nm_per_rad=4.7e3, k2_nm_per_rad=6.1e3, k3_nm_per_rad=7.1e3),
    17: HarmonicDriveStiffness(t1_nm=3.9, t2_nm=12.0, k1_nm_per_rad=1.0e4, k2_nm_per_rad=1.4e4, k3_nm_per_rad=1.6e4),
    20: HarmonicDriveStiffness(t1_nm=7.0, t2_nm=25.0, k1_nm_per_rad=1.6e4, k2_nm_per_rad=2.5e4, k3_nm_per_rad=2.9e4),
    25: HarmonicDriveStiffness(t1_nm=14.0, t2_nm=48.0, k1_nm_per_rad=3.1e4, k2_nm_per_rad=5.0e4, k3_nm_per_rad=5.7e4),
    32: HarmonicDriveStiffness(t1_nm=29.0, t2_nm=108.0, k1_nm_per_rad=6.7e4, k2_nm_per_rad=1.1e5, k3_nm_per_rad=1.2e5),
    40: HarmonicDriveStiffness(t1_nm=54.0, t2_nm=196.0, k1_nm_per_rad=1.3e5, k2_nm_per_rad=2.0e5, k3_nm_per_rad=2.3e5),
}


@dataclass(frozen=True, kw_only=True)
class JointTransmission:
    """The joints of one arm: a strain-wave gear per joint in series with the rest of the joint's elasticity.

    Attributes:
        gear_sizes: catalogue size per joint (a key of :data:`CATALOGUE_STIFFNESS`).
        gear_ratio: reduction ``N`` (wave generator turns per output turn).
        nominal_stiffness_nm_per_rad: the joint's stiffness under high load (gear on ``K3``), per joint.
        mesh_error_rad: nominal amplitude of the kinematic error at twice the wave-generator angle.
        mesh_error_range_rad: the range each gear's amplitude is drawn from per episode (log-uniform).
    """

    gear_sizes: tuple[int, ...]
    gear_ratio: float
    nominal_stiffness_nm_per_rad: tuple[float, ...]
    mesh_error_rad: float = 0.1 * _ARCMIN  # [R], within the catalogue's 1 arcmin transmission accuracy
    mesh_error_range_rad: tuple[float, float] = (0.05 * _ARCMIN, 0.25 * _ARCMIN)  # [R], the same bound

    def __post_init__(self) -> None:
        bad = [s for s in self.gear_sizes if s not in CATALOGUE_STIFFNESS]
        if bad:
            raise ValueError(f"unknown gear sizes {bad!r}; allowed: {sorted(CATALOGUE_STIFFNESS)}")
        if len(self.nominal_stiffness_nm_per_rad) != len(self.gear_sizes) or not self.gear_sizes:
            raise ValueError(
                f"one nominal stiffness per gear needed, got {len(self.nominal_stiffness_nm_per_rad)} "
                f"for {len(self.gear_sizes)} gears"
            )
        if not self.gear_ratio > 0.0:
            raise ValueError(f"gear_ratio must be positive, got {self.gear_ratio!r}")
        if not self.mesh_error_rad >= 0.0:
            raise ValueError(f"mesh_error_rad must be >= 0, got {self.mesh_error_rad!r}")
        lo, hi = self.mesh_error_range_rad
        if not 0.0 < lo <= self.mesh_error_rad <= hi:
            raise ValueError(
                f"mesh_error_range_rad must hold the nominal mesh_error_rad {self.mesh_error_rad!r} "
                f"with 0 < low <= high, got {self.mesh_error_range_rad!r}"
            )
        for size, k in zip(self.gear_sizes, self.nominal_stiffness_nm_per_rad, strict=True):
            k3 = CATALOGUE_STIFFNESS[size].k3_nm_per_rad
            if not 0.0 < k < k3:
                raise ValueError(
                    f"nominal stiffness {k!r} Nm/rad must be positive and below the size-{size} gear's K3 {k3!r} "
                    "(the gear is in series with the rest of the joint)"
                )

    @property
    def dof(self) -> int:
        """Number of joints."""
        return len(self.gear_sizes)

    @property
    def gears(self) -> tuple[HarmonicDriveStiffness, ...]:
        """The gear of each joint."""
        return tuple(CATALOGUE_STIFFNESS[s] for s in self.gear_sizes)

    @property
    def series_stiffness_nm_per_rad(self) -> NDArray[np.float64]:
        """Stiffness of the rest of each joint (sensor, bearings), from ``1/K = 1/K3 + 1/K_s``, Nm/rad."""
        k = np.asarray(self.nominal_stiffness_nm_per_rad, dtype=float)
        k3 = np.array([g.k3_nm_per_rad for g in self.gears])
        return 1.0 / (1.0 / k - 1.0 / k3)

    def _gear_table(self) -> NDArray[np.float64]:
        return np.stack([g.params for g in self.gears])  # (dof, 5)

    def stiffness_at(self, joint_torque_nm: NDArray[np.float64]) -> NDArray[np.float64]:
        """Joint stiffness (gear tangent in series with the rest) at a joint-torque load, Nm/rad, per joint.

        Vectorised over leading axes: ``joint_torque_nm`` of shape ``(..., dof)``.
        """
        tau = np.asarray(joint_torque_nm, dtype=float)
        if tau.shape[-1:] != (self.dof,):
            raise ValueError(f"joint_torque_nm must end in {self.dof} joints, got shape {tau.shape}")
        g = self._gear_table()
        a = np.abs(tau)
        k_gear = np.where(a < g[:, 0], g[:, 2], np.where(a < g[:, 1], g[:, 3], g[:, 4]))
        return 1.0 / (1.0 / k_gear + 1.0 / self.series_stiffness_nm_per_rad)

    def mesh_frequency_hz(self, joint_velocity_radps: NDArray[np.float64]) -> NDArray[np.float64]:
        """Frequency of the kinematic error, twice the wave-generator rotation rate ``2 N |dq| / 2 pi``, Hz."""
        return 2.0 * self.gear_ratio * np.abs(np.asarray(joint_velocity_radps, dtype=float)) / (2.0 * math.pi)

    def draw_mesh(self, rng: np.random.Generator) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """This episode's kinematic error per gear: ``(amplitude_rad, phase_rad)``, each (dof,).

        The phases are drawn first (uniform in ``[0, 2 pi)``), then the amplitudes (log-uniform in
        :attr:`mesh_error_range_rad`).
        """
        phase = rng.uniform(0.0, 2.0 * math.pi, self.dof)
        lo, hi = self.mesh_error_range_rad
        amplitude = np.exp(rng.uniform(math.log(lo), math.log(hi), self.dof))
        return amplitude, phase

    def mesh_error(
        self, joint_position_rad: NDArray[np.float64], phase_rad: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Kinematic error at the output, ``a sin(2 N q + phase)``, rad (vectorised)."""
        q = np.asarray(joint_position_rad, dtype=float)
        return self.mesh_error_rad * np.sin(2.0 * self.gear_ratio * q + phase_rad)

    def mesh_torque(
        self,
        joint_position_rad: NDArray[np.float64],
        joint_torque_nm: NDArray[np.float64],
        phase_rad: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """Torque the kinematic error drives through the joint with the motor held: ``K(tau) e(q)``, Nm."""
        return self.stiffness_at(joint_torque_nm) * self.mesh_error(joint_position_rad, phase_rad)


# Nominal joint elasticities: envs.model.robots ROBOTS[...].joint_elasticity_nm_per_rad (docs/physics.md section 3 [R]).
TRANSMISSIONS: dict[str, JointTransmission] = {
    "panda": JointTransmission(
        gear_sizes=(20, 20, 20, 20, 14, 14, 14),  # [R] from the 87 / 12 Nm torque limits
        gear_ratio=100.0,  # as envs.model.robots [R]
        nominal_stiffness_nm_per_rad=(1.5e4, 1.5e4, 1.0e4, 1.0e4, 3.0e3, 3.0e3, 2.0e3),
    ),
    "iiwa": JointTransmission(
        gear_sizes=(32, 32, 25, 25, 20, 17, 17),  # [R] from the 320 / 176 / 110 / 40 Nm torque limits
        gear_ratio=160.0,  # as envs.model.robots [R]
        nominal_stiffness_nm_per_rad=(2.0e4, 2.0e4, 1.5e4, 1.5e4, 5.0e3, 4.0e3, 3.0e3),
    ),
}


def check_transmission_robot(name: str) -> JointTransmission:
    """The transmissions of robot ``name``; a ValueError names the allowed robots."""
    if not isinstance(name, str) or name not in TRANSMISSIONS:
        raise ValueError(f"no transmission model for robot {name!r}; allowed: {', '.join(TRANSMISSIONS)}")
    return TRANSMISSIONS[name]


# ---------------------------------------------------------------------- compiled kernels
@njit(cache=True)
def hd_torque(theta, p):  # pragma: no cover - compiled
    """Gear torque (Nm) at torsion ``theta`` (rad); ``p`` is :attr:`HarmonicDriveStiffness.params`."""
    t1, t2, k1, k2, k3 = p[0], p[1], p[2], p[3], p[4]
    a = abs(theta)
    p1 = t1 / k1
    p2 = p1 + (t2 - t1) / k2
    if a <= p1:
        t = k1 * a
    elif a <= p2:
        t = t1 + k2 * (a - p1)
    else:
        t = t2 + k3 * (a - p2)
    return t if theta >= 0.0 else -t


@njit(cache=True)
def hd_tangent_stiffness(tau, p):  # pragma: no cover - compiled
    """Gear tangent stiffness (Nm/rad) at torque ``tau`` (Nm)."""
    a = abs(tau)
    if a < p[0]:
        return p[2]
    if a < p[1]:
        return p[3]
    return p[4]


@njit(cache=True)
def mesh_error_rad(q, gear_ratio, amplitude_rad, phase_rad):  # pragma: no cover - compiled
    """Kinematic error ``a sin(2 N q + phase)`` at the output, rad."""
    return amplitude_rad * math.sin(2.0 * gear_ratio * q + phase_rad)

"""Vibration that the drives put into the structure while the arm moves.

Each harmonic drive excites the structure at twice its wave-generator speed (the flexspline's
two-lobe meshing) and each motor at its commutation frequency; both scale with joint speed. What
the flange feels is modelled, per joint, as these two tones, with amplitudes proportional to the
joint speed along a fixed direction drawn per episode, plus broadband roughness proportional to
the summed joint speed. At rest the drives are silent. Amplitudes are [R] priors of the order seen
in flange IMU logs of moving cobots (a few 0.1 m/s^2 at 1 rad/s).

**The meshing tone is replaced where the physics has it.** Where the gears' kinematic error is on
(``StructureSpec.gear_error``, by default on for a robot with a transmission model in
``envs.physics.transmission.TRANSMISSIONS``: the Panda and the iiwa), the flexspline's meshing is
the gears' kinematic error driven through the elastic-joint modes (``envs.world.structure``,
docs/physics.md section 7.3): the same excitation at the same frequency, from sourced amplitudes,
felt by the torque sensors as well as the IMU, and following the load and the joint resonance. Kept
here as well it would count the same excitation twice, so ``envs.world.sensing`` sets
``mesh_mps2_per_radps`` to 0 there (the tones keep their slots and draws, so nothing else
moves). With ``StructureSpec(gear_error=False)`` this prior's meshing tone stands, as it does for the
xArm6 (no transmission model). The commutation tone and the broadband roughness stay: they come from the motors and the
bearings, which the transmission model does not have.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = ["DriveTones", "DriveVibration", "DriveVibrationSpec", "drive_tones"]


@dataclass(frozen=True, kw_only=True)
class DriveVibrationSpec:
    """Drive-vibration parameters.

    Attributes:
        gear_ratio: harmonic-drive reduction.
        motor_pole_pairs: pole pairs of the motors (commutation tone = pole pairs x motor speed).
        mesh_mps2_per_radps: meshing-tone amplitude at the flange per rad/s of joint speed (0 where the
            transmission model drives the meshing physically, see the module docstring).
        commutation_mps2_per_radps: commutation-tone amplitude per rad/s.
        broadband_mps2_per_radps: RMS of the broadband part per rad/s of summed joint speed.
    """

    gear_ratio: float = 100.0
    motor_pole_pairs: int = 4  # [R]
    mesh_mps2_per_radps: float = 0.3  # [R]
    commutation_mps2_per_radps: float = 0.1  # [R]
    broadband_mps2_per_radps: float = 0.05  # [R]

    def __post_init__(self) -> None:
        if not self.mesh_mps2_per_radps >= 0.0:
            raise ValueError(f"mesh_mps2_per_radps must be >= 0, got {self.mesh_mps2_per_radps!r}")
        if not self.gear_ratio > 0.0 or self.motor_pole_pairs < 1:
            raise ValueError(
                f"gear_ratio and motor_pole_pairs must be positive, got {self.gear_ratio}, {self.motor_pole_pairs}"
            )


class DriveTones(NamedTuple):
    """The tones' state, as :func:`drive_tones` takes it: 2 tones per joint (meshing, then commutation).

    Attributes:
        phase: (2 dof,) phase of each tone, rad (advanced in place).
        freq_per_radps: (2 dof,) tone frequency per rad/s of its joint's speed, Hz.
        amp_per_radps: (2 dof,) amplitude per rad/s of its joint's speed, m/s^2.
        directions: (2 dof, 3) unit direction of each tone, world frame.
    """

    phase: NDArray[np.float64]
    freq_per_radps: NDArray[np.float64]
    amp_per_radps: NDArray[np.float64]
    directions: NDArray[np.float64]


class DriveVibration:
    """Drive vibration felt at the flange: tones in the world frame and a white broadband part.

    :attr:`tones` holds the tones' arrays; :meth:`reset` writes into them, so the tuple stays valid.
    """

    def __init__(self, spec: DriveVibrationSpec, dof: int, *, bin_dt_s: float, block_bins: int) -> None:
        self.spec = spec
        self.dof = dof
        self.bin_dt_s = bin_dt_s
        self.block_dt_s = block_bins * bin_dt_s
        self.tones = DriveTones(np.zeros(2 * dof), np.zeros(2 * dof), np.zeros(2 * dof), np.zeros((2 * dof, 3)))
        self.args = tuple(self.tones)  # what drive_tones takes

    @property
    def directions(self) -> NDArray[np.float64]:
        """(2 dof, 3) unit direction of each tone, world frame."""
        return self.tones.directions

    @property
    def phase(self) -> NDArray[np.float64]:
        """(2 dof,) phase of each tone, rad."""
        return self.tones.phase

    def reset(self, rng: np.random.Generator) -> None:
        """Draw this episode's directions and phases."""
        d = rng.standard_normal((2 * self.dof, 3))
        t = self.tones
        t.directions[:] = d / np.linalg.norm(d, axis=-1, keepdims=True)  # meshing tones, then commutation
        t.phase[:] = rng.uniform(0.0, 2.0 * math.pi, 2 * self.dof)
        s = self.spec
        t.freq_per_radps[:] = np.repeat(
            [2.0 * s.gear_ratio / (2.0 * math.pi), s.motor_pole_pairs * s.gear_ratio / (2.0 * math.pi)], self.dof
        )
        t.amp_per_radps[:] = np.repeat([s.mesh_mps2_per_radps, s.commutation_mps2_per_radps], self.dof)

    def broadband_rms(self, joint_speed_radps: NDArray[np.float64]) -> float:
        """RMS (m/s^2, per axis, on the bin grid) of the white broadband part; isotropic, so frame-free."""
        return self.spec.broadband_mps2_per_radps * sum(abs(x) for x in joint_speed_radps.tolist())


@njit(cache=True)
def drive_tones(tones, speed, dt, out):  # pragma: no cover - compiled
    """Advance each tone's phase over ``dt`` (in place) and sum the tones along their directions.

    Args:
        tones: the :class:`DriveTones`.
        speed: (dof,) joint speeds, rad/s.
        dt: the time step, s.
        out: (3,) the tones' sum, world frame, m/s^2.
    """
    phase, freq_per_radps, amp_per_radps, directions = tones
    out[:] = 0.0
    dof = speed.size
    for i in range(phase.size):
        w = abs(speed[i % dof])
        phase[i] = (phase[i] + 2.0 * math.pi * dt * freq_per_radps[i] * w) % (2.0 * math.pi)
        amp = amp_per_radps[i] * w * math.sin(phase[i])
        for c in range(3):
            out[c] += amp * directions[i, c]

"""Gravity compensation of the flange IMU through the arm's forward kinematics (IMU paper eqs. 1-2).

An accelerometer at rest reads the specific force ``-g`` expressed in its own frame. With the
sensor's orientation ``R`` in the base frame from the forward kinematics (the robot-model layer's
compiled chain, ``envs.model.kinematics``, on the same instrumented URDF the simulator loads;
tested against Pinocchio), eq. 1 removes it::

    a_comp = a_meas - R^T (-g),   g = (0, 0, -9.80665) m/s^2 in the base frame

and eq. 2 takes the magnitude, which makes the features independent of the impact direction.
What remains is the sensor's true motion (the rigid-body acceleration and the vibration) plus its
noise and bias.

:class:`GravityCompensation` does this for recorded blocks and records; the compiled kernels
:func:`resting_reading` and :func:`compensated_magnitude` are the same steps for one sample inside a
streaming detector's cycle (``detection.spectrum``).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from detection.features import FASTMATH
from envs.model.kinematics import SerialChain, frame_rotation
from envs.model.robots import check_robot, urdf_path

__all__ = [
    "STANDARD_GRAVITY_MPS2",
    "GravityCompensation",
    "compensated_magnitude",
    "compensated_magnitudes",
    "magnitude",
    "resting_reading",
    "resting_readings",
]

STANDARD_GRAVITY_MPS2 = 9.80665  # CGPM 1901 standard gravity; the simulator's G0


class GravityCompensation:
    """Removes gravity from IMU readings given the measured joint positions.

    Args:
        robot: robot name (``envs.model.robots.ROBOTS``).
        frame: the sensor frame in the instrumented URDF.

    Example:
        >>> gc = GravityCompensation("panda")
        >>> q = np.array(gc.seed_q)
        >>> at_rest = gc.rotation(q).T @ np.array([0.0, 0.0, STANDARD_GRAVITY_MPS2])
        >>> float(np.abs(gc.compensate(at_rest[None, :], q)).max()) < 1e-12
        True
    """

    def __init__(self, robot: str = "panda", *, frame: str = "imu_link") -> None:
        spec = check_robot(robot)
        text, _ = urdf_path(spec)
        self.robot = spec.name
        self.seed_q = spec.seed_q
        self.dof = spec.dof
        try:
            self.chain = SerialChain(text, spec.joint_names, (frame,))
        except ValueError as exc:
            raise ValueError(f"frame {frame!r} not in the {robot} URDF: {exc}") from None
        self.frame = frame

    def _check_q(self, q: NDArray[np.floating]) -> NDArray[np.float64]:
        q = np.asarray(q, dtype=np.float64)
        if q.shape[-1:] != (self.dof,):
            raise ValueError(f"joint positions must have {self.dof} entries for {self.robot}, got shape {q.shape}")
        return q

    def rotation(self, q: NDArray[np.floating]) -> NDArray[np.float64]:
        """Orientation of the sensor frame in the base frame at joint positions ``q`` (rad)."""
        return self.chain.rotation(self._check_q(q), self.frame)

    def gravity_reading(self, q: NDArray[np.floating]) -> NDArray[np.float64]:
        """What the sensor reads at rest at ``q``: ``R^T (-g)``, m/s^2 in the sensor frame."""
        out = np.empty(3)
        resting_reading(np.ascontiguousarray(self._check_q(q)), self.chain.args, 0, out)
        return out

    def compensate(self, acc: NDArray[np.floating], q: NDArray[np.floating]) -> NDArray[np.float64]:
        """Eq. 1 for a block of samples taken at (about) one joint configuration.

        Args:
            acc: (K, 3) specific force in the sensor frame, m/s^2 (or a flat (3K,) block).
            q: (dof,) measured joint positions, rad.
        """
        a = np.asarray(acc, dtype=np.float64)
        if a.ndim == 1 and a.size % 3 == 0:
            a = a.reshape(-1, 3)
        if a.ndim != 2 or a.shape[1] != 3:
            raise ValueError(f"acc must be (K, 3) or (3K,), got shape {np.shape(acc)}")
        return a - self.gravity_reading(q)

    def compensate_record(
        self, acc: NDArray[np.floating], joint_pos: NDArray[np.floating], samples_per_step: int
    ) -> NDArray[np.float64]:
        """Eq. 1 over a recording: IMU rows ``k*K ... k*K+K-1`` use joint row ``k``.

        Args:
            acc: (N, 3) IMU specific force, m/s^2, with N = K T.
            joint_pos: (T, dof) measured joint positions, rad.
            samples_per_step: K, IMU samples per joint sample.
        """
        a = np.asarray(acc, dtype=np.float64)
        q = self._check_q(joint_pos)
        k = int(samples_per_step)
        if a.ndim != 2 or a.shape[1] != 3 or q.ndim != 2 or a.shape[0] != k * q.shape[0]:
            raise ValueError(
                f"acc {a.shape} must be (K T, 3) for joint_pos {q.shape} = (T, dof) and K = {samples_per_step}"
            )
        readings = np.empty((q.shape[0], 3))
        resting_readings(np.ascontiguousarray(q), self.chain.args, 0, readings)
        return a - np.repeat(readings, k, axis=0)


def magnitude(acc: NDArray[np.floating]) -> NDArray[np.float64]:
    """Eq. 2: the Euclidean norm of each (compensated) sample, m/s^2."""
    return np.sqrt(np.sum(np.square(np.asarray(acc, dtype=np.float64)), axis=-1))


@njit(cache=True, fastmath=FASTMATH)
def resting_reading(q, chain, frame, out):  # pragma: no cover - compiled
    """What frame ``frame`` of ``chain`` reads at rest at ``q``: ``R^T (0, 0, g)`` into ``out`` (3,).

    That is row 2 of the frame's rotation (:func:`envs.model.kinematics.frame_rotation`) times g.
    """
    rot = np.empty((3, 3))
    frame_rotation(q, chain, frame, rot)
    g = STANDARD_GRAVITY_MPS2
    for c in range(3):
        out[c] = g * rot[2, c]


@njit(cache=True)
def resting_readings(q, chain, frame, out):  # pragma: no cover - compiled
    """:func:`resting_reading` for each row of ``q`` (T, n) into ``out`` (T, 3)."""
    for t in range(q.shape[0]):
        resting_reading(q[t], chain, frame, out[t])


@njit(cache=True)
def compensated_magnitudes(acc, reading, out):  # pragma: no cover - compiled
    """Eqs. 1-2 for a block: ``|acc_i - reading|`` of each row of ``acc`` (K, 3) into ``out`` (K,).

    Exact IEEE arithmetic (no fused or reordered operations), so the result does not depend on
    how the compiler vectorises the loop.
    """
    gx, gy, gz = reading[0], reading[1], reading[2]
    for i in range(acc.shape[0]):
        out[i] = compensated_magnitude(acc[i, 0], acc[i, 1], acc[i, 2], gx, gy, gz)


@njit(cache=True, inline="always")
def compensated_magnitude(ax, ay, az, gx, gy, gz):  # pragma: no cover - compiled
    """Eqs. 1-2 for one sample: ``|(ax, ay, az) - (gx, gy, gz)|``; inlined with its caller's arithmetic flags."""
    x, y, z = ax - gx, ay - gy, az - gz
    return np.sqrt(x * x + y * y + z * z)

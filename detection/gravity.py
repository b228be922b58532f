"""Gravity compensation of the flange IMU through the arm's forward kinematics (IMU paper eqs. 1-2).

An accelerometer at rest reads the specific force ``-g`` expressed in its own frame. With the
sensor's orientation ``R`` in the base frame from the forward kinematics (Pinocchio, on the same
instrumented URDF the simulator loads), eq. 1 removes it::

    a_comp = a_meas - R^T (-g),   g = (0, 0, -9.80665) m/s^2 in the base frame

and eq. 2 takes the magnitude, which makes the features independent of the impact direction.
What remains is the sensor's true motion (the rigid-body acceleration and the vibration) plus its
noise and bias.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from envs.model.robots import check_robot, urdf_path

__all__ = ["STANDARD_GRAVITY_MPS2", "GravityCompensation", "magnitude"]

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
        self.model = pin.buildModelFromXML(text)
        self.data = self.model.createData()
        if not self.model.existFrame(frame):
            raise ValueError(f"frame {frame!r} not in the {robot} URDF")
        self._frame = self.model.getFrameId(frame)
        self._up = np.array([0.0, 0.0, STANDARD_GRAVITY_MPS2])  # -g: what a resting sensor reads

    def _check_q(self, q: NDArray[np.floating]) -> NDArray[np.float64]:
        q = np.asarray(q, dtype=np.float64)
        if q.shape[-1:] != (self.dof,):
            raise ValueError(f"joint positions must have {self.dof} entries for {self.robot}, got shape {q.shape}")
        return q

    def rotation(self, q: NDArray[np.floating]) -> NDArray[np.float64]:
        """Orientation of the sensor frame in the base frame at joint positions ``q`` (rad)."""
        q = self._check_q(q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self._frame].rotation.copy()

    def gravity_reading(self, q: NDArray[np.floating]) -> NDArray[np.float64]:
        """What the sensor reads at rest at ``q``: ``R^T (-g)``, m/s^2 in the sensor frame."""
        return self.rotation(q).T @ self._up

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
        for i in range(q.shape[0]):
            pin.framesForwardKinematics(self.model, self.data, q[i])
            readings[i] = self.data.oMf[self._frame].rotation.T @ self._up
        return a - np.repeat(readings, k, axis=0)


def magnitude(acc: NDArray[np.floating]) -> NDArray[np.float64]:
    """Eq. 2: the Euclidean norm of each (compensated) sample, m/s^2."""
    return np.sqrt(np.sum(np.square(np.asarray(acc, dtype=np.float64)), axis=-1))

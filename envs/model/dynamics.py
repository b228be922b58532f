"""Rigid-body dynamics of the arm from Pinocchio, on the same URDF text PyBullet loads.

Gravity and Coriolis compensation, the joint-space mass matrix, frame Jacobians and the robot's
free acceleration, which the controller, the impact subsystem and the structural modes need.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

__all__ = ["RobotDynamics"]


class RobotDynamics:
    """Pinocchio model of one arm.

    Args:
        urdf_text: the instrumented URDF (see :func:`envs.model.robots.build_urdf`).
        joint_names: the actuated joints in the order the env uses.
        frames: frame names to address (for example ``("tool_sphere", "imu_link")``).

    Raises:
        ValueError: a joint or frame is missing from the model.
    """

    def __init__(self, urdf_text: str, joint_names: tuple[str, ...], frames: tuple[str, ...]) -> None:
        self.model = pin.buildModelFromXML(urdf_text)
        self.data = self.model.createData()
        names = [self.model.names[i] for i in range(1, self.model.njoints)]
        if tuple(names) != tuple(joint_names):
            raise ValueError(f"URDF joints {names} differ from the expected {list(joint_names)}")
        self.nv = self.model.nv
        self._frame_ids: dict[str, int] = {}
        for name in frames:
            if not self.model.existFrame(name):
                raise ValueError(f"frame {name!r} not in the URDF")
            self._frame_ids[name] = self.model.getFrameId(name)
        self.lower = np.asarray(self.model.lowerPositionLimit, dtype=float)
        self.upper = np.asarray(self.model.upperPositionLimit, dtype=float)

    def nonlinear_effects(self, q: NDArray[np.float64], dq: NDArray[np.float64]) -> NDArray[np.float64]:
        """``C(q, dq) dq + g(q)``, Nm."""
        return pin.nonLinearEffects(self.model, self.data, q, dq).copy()

    def gravity(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """``g(q)``, Nm."""
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def mass_matrix(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Joint-space mass matrix ``M(q)``, kg m^2."""
        m = pin.crba(self.model, self.data, q)
        return np.triu(m) + np.triu(m, 1).T

    def drift_acceleration(self, q: NDArray[np.float64], dq: NDArray[np.float64], frame: str) -> NDArray[np.float64]:
        """``Jdot dq``: the linear acceleration (world) of ``frame``'s origin at zero joint acceleration."""
        pin.forwardKinematics(self.model, self.data, q, dq, np.zeros(self.nv))
        acc = pin.getFrameClassicalAcceleration(self.model, self.data, self._frame_ids[frame], pin.LOCAL_WORLD_ALIGNED)
        return acc.linear.copy()

    def solve_mass(self, q: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
        """``M(q)^-1 b`` by a Cholesky factorisation of the mass matrix (CRBA)."""
        pin.crba(self.model, self.data, q)
        pin.cholesky.decompose(self.model, self.data)
        return self.solve_mass_again(b)

    def solve_mass_again(self, b: NDArray[np.float64]) -> NDArray[np.float64]:
        """``M(q)^-1 b`` with the factorisation of the last :meth:`solve_mass` (same ``q``; no
        Pinocchio call that refactorises may come between)."""
        return pin.cholesky.solve(self.model, self.data, np.array(b, dtype=float))

    def free_acceleration(
        self, q: NDArray[np.float64], dq: NDArray[np.float64], tau: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Joint acceleration under ``tau`` with no external force (ABA), rad/s^2."""
        return pin.aba(self.model, self.data, q, dq, tau).copy()

    def jacobian(self, q: NDArray[np.float64], frame: str) -> NDArray[np.float64]:
        """6 x nv Jacobian of ``frame`` (linear over angular), world-aligned, at the frame origin."""
        return pin.computeFrameJacobian(self.model, self.data, q, self._frame_ids[frame], pin.LOCAL_WORLD_ALIGNED)

    def placement(self, q: NDArray[np.float64], frame: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(position (3,), rotation (3, 3))`` of ``frame`` in the base frame."""
        pin.framesForwardKinematics(self.model, self.data, q)
        oMf = self.data.oMf[self._frame_ids[frame]]
        return oMf.translation.copy(), oMf.rotation.copy()

    def inverse_kinematics(
        self,
        frame: str,
        position: NDArray[np.float64],
        rotation: NDArray[np.float64],
        q_seed: NDArray[np.float64],
        *,
        iterations: int = 300,
        tol: float = 1e-6,
    ) -> tuple[NDArray[np.float64], float]:
        """Damped least-squares inverse kinematics for a full pose.

        Returns:
            ``(q, error)``: the solution within joint limits, and its residual (m and rad, norm).
        """
        target = pin.SE3(rotation, position)
        fid = self._frame_ids[frame]
        q = np.clip(np.asarray(q_seed, dtype=float).copy(), self.lower, self.upper)
        err = np.inf
        for _ in range(iterations):
            pin.framesForwardKinematics(self.model, self.data, q)
            current = self.data.oMf[fid]
            e_world = pin.log6(target * current.inverse()).vector  # world-frame twist error
            err = float(np.linalg.norm(e_world))
            if err < tol:
                break
            jac = pin.computeFrameJacobian(self.model, self.data, q, fid, pin.WORLD)
            jac_pinv = jac.T @ np.linalg.inv(jac @ jac.T + 1e-6 * np.eye(6))
            # Secondary task: stay near the seed (resolves the redundancy of a 7-joint arm).
            dq = jac_pinv @ e_world + (np.eye(self.nv) - jac_pinv @ jac) @ (0.1 * (q_seed - q))
            q = np.clip(q + dq, self.lower, self.upper)
        return q, err

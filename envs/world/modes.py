"""Structural vibration of the arm: elastic-joint modes and the flange's local modes.

Elastic-joint modes follow the modal paper (vibration_modal_collision_detection, Sec. 2.1, eqs.
5-7): with joint elasticity ``K`` the vibration obeys ``M(q) x'' + D x' + K x = J^T F``, so its
natural frequencies are the generalised eigenvalues of ``(K, M(q))`` and move with the
configuration, while the robot's own motion stays far below them. The modes are recomputed from
Pinocchio's ``M(q)`` when a contact starts and are driven by the contact force through the
contact point's Jacobian; what a sensor feels is ``J_s Phi eta''`` (linear) and ``J_s Phi eta'``
(angular). The joints read them as a link-side instrumented joint (``envs.world.structure``,
docs/physics.md section 7.6): the encoders ``q + Phi eta``, the torque sensors the transmission's torque on
the link without the static part the rigid controller already carries, ``tau + M Phi eta''`` (the first
version's ``K Phi (eta - eta_static)`` has the opposite sign; ``StructureSpec(link_side_readings=False)``).
The gears' kinematic error drives the same modes (``StructureSpec.gear_error``, on by default where the
robot has a transmission model) as a displacement source,
``M x'' + D x' + K (x - e(q)) = J^T F``
(``envs.world.structure``, docs/physics.md section 7.3).

Flange/tool local modes (several hundred Hz to kHz, docs/physics.md section 3) are modal oscillators of fixed
frequency driven by the normal contact force, felt along fixed directions of the sensor frame.

Both are integrated exactly (zero-order hold on the 25 us force bins) by a compiled recursion.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy.linalg import eigh, expm

__all__ = ["ModalBank", "ModalKernel", "elastic_joint_modes", "modal_block", "modal_sensor_block"]


def elastic_joint_modes(
    mass_matrix: NDArray[np.float64], stiffness_nm_per_rad: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Natural frequencies (Hz, ascending) and mass-normalised shapes of ``K x = w^2 M x``.

    >>> import numpy as np
    >>> f, phi = elastic_joint_modes(np.diag([1.0, 4.0]), np.array([400.0, 400.0]))
    >>> np.round(f, 3).tolist()
    [1.592, 3.183]
    """
    w2, phi = eigh(np.diag(stiffness_nm_per_rad), mass_matrix)
    return np.sqrt(np.maximum(w2, 0.0)) / (2.0 * math.pi), phi


class ModalKernel(NamedTuple):
    """A bank's discretisation and state, as the compiled kernels take it.

    Attributes:
        ad: (m, 2, 2) exact one-bin transition of each mode's (displacement, velocity).
        bd: (m, 2) its response to a unit modal force held over the bin.
        state: (m, 2) displacement and velocity of each mode, updated in place.
        bin_dt_s: width of the force bins, s.
    """

    ad: NDArray[np.float64]
    bd: NDArray[np.float64]
    state: NDArray[np.float64]
    bin_dt_s: float


class ModalBank:
    """A bank of independent damped modes ``eta'' + 2 z w eta' + w^2 eta = g_i F(t)``.

    Each mode is discretised exactly for a force held over each bin (zero-order hold), and the
    block is integrated by a compiled recursion.

    Args:
        freqs_hz: natural frequencies, (m,).
        damping_ratios: damping ratios, (m,) or a scalar.
        bin_dt_s: width of the force bins, s.
    """

    def __init__(
        self, freqs_hz: NDArray[np.float64], damping_ratios: NDArray[np.float64] | float, *, bin_dt_s: float
    ) -> None:
        freqs = np.atleast_1d(np.asarray(freqs_hz, dtype=float))
        zeta = np.broadcast_to(np.asarray(damping_ratios, dtype=float), freqs.shape)
        if np.any(freqs <= 0.0) or np.any(zeta <= 0.0):
            raise ValueError(f"frequencies and damping ratios must be positive, got {freqs}, {zeta}")
        self.freqs_hz = freqs
        self.m = freqs.size
        self.bin_dt_s = bin_dt_s
        w = 2.0 * math.pi * freqs
        self.omega2 = w * w
        ad = np.empty((self.m, 2, 2))
        bd = np.empty((self.m, 2))
        for i in range(self.m):
            a = np.array([[0.0, 1.0], [-(w[i] ** 2), -2.0 * zeta[i] * w[i]]])
            big = np.zeros((3, 3))
            big[:2, :2] = a * bin_dt_s
            big[1, 2] = bin_dt_s
            e = expm(big)
            ad[i], bd[i] = e[:2, :2], e[:2, 2]
        self.state = np.zeros((self.m, 2))  # displacement and velocity of each mode, updated in place
        self.kernel = ModalKernel(ad, bd, self.state, float(bin_dt_s))
        self.args = tuple(self.kernel)  # what the kernels take

    def reset(self) -> None:
        """Every mode at rest."""
        self.state[:] = 0.0

    def step(
        self, force: NDArray[np.float64], gain: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Advance one block under the modal forces ``gain_i * force[k]``.

        Args:
            force: a force held over each bin, (n,).
            gain: the modal force per unit force of each mode, (m,).

        Returns:
            ``(acc, vel, disp)``: mean modal acceleration per bin (n, m), modal velocity at each bin
            end (n, m), and modal displacement at the block end (m,).
        """
        n = force.size
        acc, vel = np.empty((n, self.m)), np.empty((n, self.m))
        modal_block(self.args, force, gain, acc, vel)
        return acc, vel, self.state[:, 0].copy()

    def step_into_sensor(
        self,
        force: NDArray[np.float64],
        gain: NDArray[np.float64],
        lin: NDArray[np.float64],
        ang: NDArray[np.float64],
        rot: NDArray[np.float64],
        out: NDArray[np.float64],
    ) -> float:
        """Advance one block and add the sensor's motion to ``out`` (n, 6) in the sensor frame.

        Args:
            force, gain: as in :meth:`step`.
            lin: world linear acceleration of the sensor per unit modal acceleration, (3, m).
            ang: world angular velocity of the sensor per unit modal velocity, (3, m) (zeros: none).
            rot: world-from-sensor rotation, (3, 3).
            out: IMU input on the bins (specific force, rate), added to in place.

        Returns:
            The largest linear acceleration added, m/s^2 (to decide when the bank is at rest).
        """
        return modal_sensor_block(self.args, force, gain, lin, ang, rot, out)


@njit(cache=True)
def modal_block(bank, force, gain, acc, vel):  # pragma: no cover - compiled
    """Exact ZOH recursion of each mode of ``bank`` (a :class:`ModalKernel`) over the bins.

    Writes the mean modal acceleration per bin into ``acc`` (n, m) and the velocity at each bin end
    into ``vel`` (n, m); the bank's state is updated in place.
    """
    ad, bd, state, h = bank
    for i in range(ad.shape[0]):
        x, v = state[i, 0], state[i, 1]
        for k in range(force.size):
            u = gain[i] * force[k]
            x_new = ad[i, 0, 0] * x + ad[i, 0, 1] * v + bd[i, 0] * u
            v_new = ad[i, 1, 0] * x + ad[i, 1, 1] * v + bd[i, 1] * u
            acc[k, i] = (v_new - v) / h
            vel[k, i] = v_new
            x, v = x_new, v_new
        state[i, 0], state[i, 1] = x, v


@njit(cache=True)
def modal_sensor_block(bank, force, gain, lin, ang, rot, out):  # pragma: no cover - compiled
    """Modal recursion of ``bank`` with the sensor projection, ``out[k] += R^T (lin acc_k, ang vel_k)``.

    Arguments as :meth:`ModalBank.step_into_sensor`; returns the largest linear acceleration added.
    """
    ad, bd, state, h = bank
    m = ad.shape[0]
    lin_s = rot.T @ lin  # (3, m), sensor frame
    ang_s = rot.T @ ang
    largest = 0.0
    acc = np.empty(m)
    vel = np.empty(m)
    for k in range(force.size):
        for i in range(m):
            x, v = state[i, 0], state[i, 1]
            u = gain[i] * force[k]
            x_new = ad[i, 0, 0] * x + ad[i, 0, 1] * v + bd[i, 0] * u
            v_new = ad[i, 1, 0] * x + ad[i, 1, 1] * v + bd[i, 1] * u
            acc[i] = (v_new - v) / h
            vel[i] = v_new
            state[i, 0], state[i, 1] = x_new, v_new
        for c in range(3):
            a = 0.0
            w = 0.0
            for i in range(m):
                a += lin_s[c, i] * acc[i]
                w += ang_s[c, i] * vel[i]
            out[k, c] += a
            out[k, 3 + c] += w
            largest = max(largest, abs(a))
    return largest

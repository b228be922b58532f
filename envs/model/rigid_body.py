"""Compiled rigid-body terms of the serial arm for the 1 kHz loop: RNEA, the mass matrix, free acceleration.

Pinocchio (:class:`envs.model.dynamics.RobotDynamics`) is the dynamics of record; these kernels take
its model's constants (joint placements, axes, link inertias with the fixed-joint children merged in,
gravity) once, and compute the same quantities in one compiled call without the binding's per-call
cost. ``tests/envs/test_rigid_body.py`` checks them against Pinocchio to 1e-9 on random states of
every robot.

* :class:`RigidBodyModel`: the constants, as the kernels take them (``RigidBodyChain.args``).
* :func:`rnea`: inverse dynamics ``M(q) ddq + C(q, dq) dq + g(q)`` (Featherstone's recursive
  Newton-Euler, in the joints' own frames as Pinocchio's ``rnea``).
* :func:`mass_matrix`: ``M(q)``, column by column from RNEA at unit accelerations without velocity
  or gravity (``n`` passes; for 6-7 joints as cheap as the composite-rigid-body recursion).
* :func:`free_acceleration`: ``M(q)^-1 (tau - C dq - g)`` by a Cholesky factorisation (what
  Pinocchio's ABA computes).

Every joint is revolute about a unit axis of its own frame (Pinocchio's ``JointModelRZ`` or
``JointModelRevoluteUnaligned``), and the chain is serial (joint ``i``'s parent is ``i - 1``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = ["RigidBodyChain", "RigidBodyModel", "free_acceleration", "mass_matrix", "rnea"]

_AXES = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}


class RigidBodyModel(NamedTuple):
    """The constants of the kernels, from a Pinocchio model of a serial revolute chain.

    Attributes:
        rot: (n, 3, 3) rotation of each joint's placement in its parent's frame.
        trans: (n, 3) translation of each joint's placement in its parent's frame, m.
        axis: (n, 3) unit joint axis, in the joint's frame.
        mass: (n,) mass of each joint's body (fixed children merged), kg.
        com: (n, 3) its centre of mass in the joint frame, m.
        inertia: (n, 3, 3) its rotational inertia about the centre of mass, kg m^2.
        gravity: (3,) gravity, base frame, m/s^2.
    """

    rot: NDArray[np.float64]
    trans: NDArray[np.float64]
    axis: NDArray[np.float64]
    mass: NDArray[np.float64]
    com: NDArray[np.float64]
    inertia: NDArray[np.float64]
    gravity: NDArray[np.float64]


class RigidBodyChain:
    """The compiled rigid-body terms of a Pinocchio model (``pinocchio.Model``).

    Args:
        model: a serial chain of revolute joints, one degree of freedom each.

    Raises:
        ValueError: a joint that is not revolute, or a chain that is not serial.
    """

    def __init__(self, model) -> None:
        n = model.njoints - 1
        if model.nq != n or model.nv != n:
            raise ValueError(f"expected {n} one-DOF joints, got nq={model.nq}, nv={model.nv}")
        rot, trans, axis = np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        mass, com, inertia = np.zeros(n), np.zeros((n, 3)), np.zeros((n, 3, 3))
        for i in range(n):
            joint = model.joints[i + 1]
            kind = joint.shortname()
            if kind in _AXES:
                a = np.array(_AXES[kind])
            elif kind == "JointModelRevoluteUnaligned":
                a = np.asarray(joint.extract().axis, dtype=float)
            else:
                raise ValueError(f"joint {model.names[i + 1]!r} is {kind}; only revolute joints are supported")
            if model.parents[i + 1] != i:
                raise ValueError(f"joint {model.names[i + 1]!r} has parent {model.parents[i + 1]}, expected {i}")
            placement, body = model.jointPlacements[i + 1], model.inertias[i + 1]
            rot[i], trans[i], axis[i] = placement.rotation, placement.translation, a / np.linalg.norm(a)
            mass[i], com[i], inertia[i] = body.mass, body.lever, body.inertia
        self.dof = n
        self.model = RigidBodyModel(rot, trans, axis, mass, com, inertia, np.asarray(model.gravity.linear, float))
        self.args = tuple(self.model)  # what the kernels take

    def rnea(self, q: NDArray[np.float64], dq: NDArray[np.float64], ddq: NDArray[np.float64]) -> NDArray[np.float64]:
        """Joint torques ``M ddq + C dq + g``, Nm."""
        out = np.empty(self.dof)
        rnea(_f64(q), _f64(dq), _f64(ddq), self.args, True, out)
        return out

    def nonlinear_effects(self, q: NDArray[np.float64], dq: NDArray[np.float64]) -> NDArray[np.float64]:
        """``C(q, dq) dq + g(q)``, Nm."""
        return self.rnea(q, dq, np.zeros(self.dof))

    def mass_matrix(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """``M(q)``, kg m^2 (symmetric)."""
        out = np.empty((self.dof, self.dof))
        mass_matrix(_f64(q), self.args, out)
        return out

    def free_acceleration(
        self, q: NDArray[np.float64], dq: NDArray[np.float64], tau: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Joint acceleration under ``tau`` with no external force, rad/s^2."""
        out = np.empty(self.dof)
        free_acceleration(_f64(q), _f64(dq), _f64(tau), self.args, out)
        return out


def _f64(x: NDArray[np.floating]) -> NDArray[np.float64]:
    return np.ascontiguousarray(x, dtype=np.float64)


@njit(cache=True)
def rnea(q, dq, ddq, model, with_gravity, out):  # pragma: no cover - compiled
    """Inverse dynamics into ``out`` (n,): ``M ddq + C dq`` (+ ``g`` if ``with_gravity``), Nm.

    Spatial vectors in each joint's frame, linear part first (Pinocchio's convention). Forward pass:
    ``v_i = X_i^-1 v_p + S dq_i``, ``a_i = X_i^-1 a_p + S ddq_i + v_i x S dq_i`` from ``a_0 = -g``;
    ``f_i = I_i a_i + v_i x* I_i v_i``. Backward pass: ``tau_i = S . f_i``, ``f_p += X_i f_i``.
    """
    rot, trans, axis, mass, com, inertia, gravity = model
    n = q.size
    # Per joint: base-free local transforms (R_i, p_i) from joint frame to parent frame.
    r_all = np.empty((n, 3, 3))
    v = np.zeros(6)  # (linear, angular) of the parent
    a = np.zeros(6)
    if with_gravity:
        a[0], a[1], a[2] = -gravity[0], -gravity[1], -gravity[2]
    f_all = np.empty((n, 6))
    for i in range(n):
        # R = rot_i @ Rot(axis_i, q_i) (Rodrigues)
        x, y, z = axis[i, 0], axis[i, 1], axis[i, 2]
        c, s = np.cos(q[i]), np.sin(q[i])
        t = 1.0 - c
        m00, m01, m02 = c + x * x * t, x * y * t - z * s, x * z * t + y * s
        m10, m11, m12 = y * x * t + z * s, c + y * y * t, y * z * t - x * s
        m20, m21, m22 = z * x * t - y * s, z * y * t + x * s, c + z * z * t
        ri = r_all[i]
        for r in range(3):
            p0, p1, p2 = rot[i, r, 0], rot[i, r, 1], rot[i, r, 2]
            ri[r, 0] = p0 * m00 + p1 * m10 + p2 * m20
            ri[r, 1] = p0 * m01 + p1 * m11 + p2 * m21
            ri[r, 2] = p0 * m02 + p1 * m12 + p2 * m22
        pt = trans[i]
        # actInv: w' = R^T w; v' = R^T (v - p x w)
        wx, wy, wz = v[3], v[4], v[5]
        ux = v[0] - (pt[1] * wz - pt[2] * wy)
        uy = v[1] - (pt[2] * wx - pt[0] * wz)
        uz = v[2] - (pt[0] * wy - pt[1] * wx)
        awx, awy, awz = a[3], a[4], a[5]
        bx = a[0] - (pt[1] * awz - pt[2] * awy)
        by = a[1] - (pt[2] * awx - pt[0] * awz)
        bz = a[2] - (pt[0] * awy - pt[1] * awx)
        vn = np.empty(6)
        an = np.empty(6)
        for k in range(3):
            vn[k] = ri[0, k] * ux + ri[1, k] * uy + ri[2, k] * uz
            vn[3 + k] = ri[0, k] * wx + ri[1, k] * wy + ri[2, k] * wz
            an[k] = ri[0, k] * bx + ri[1, k] * by + ri[2, k] * bz
            an[3 + k] = ri[0, k] * awx + ri[1, k] * awy + ri[2, k] * awz
        # joint motion S dq (angular only) and S ddq
        sx, sy, sz = x * dq[i], y * dq[i], z * dq[i]
        vn[3] += sx
        vn[4] += sy
        vn[5] += sz
        an[3] += x * ddq[i]
        an[4] += y * ddq[i]
        an[5] += z * ddq[i]
        # a += v x (S dq): (v, w) x (0, s) = (v x s, w x s)
        lx, ly, lz, ox, oy, oz = vn[0], vn[1], vn[2], vn[3], vn[4], vn[5]
        an[0] += ly * sz - lz * sy
        an[1] += lz * sx - lx * sz
        an[2] += lx * sy - ly * sx
        an[3] += oy * sz - oz * sy
        an[4] += oz * sx - ox * sz
        an[5] += ox * sy - oy * sx
        # f = I a + v x* (I v)
        m, cx, cy, cz, ic = mass[i], com[i, 0], com[i, 1], com[i, 2], inertia[i]
        hl0, hl1, hl2, ha0, ha1, ha2 = _inertia_times(m, cx, cy, cz, ic, vn)
        fl0, fl1, fl2, fa0, fa1, fa2 = _inertia_times(m, cx, cy, cz, ic, an)
        # (v, w) x* (f, n) = (w x f, w x n + v x f)
        f = f_all[i]
        f[0] = fl0 + (oy * hl2 - oz * hl1)
        f[1] = fl1 + (oz * hl0 - ox * hl2)
        f[2] = fl2 + (ox * hl1 - oy * hl0)
        f[3] = fa0 + (oy * ha2 - oz * ha1) + (ly * hl2 - lz * hl1)
        f[4] = fa1 + (oz * ha0 - ox * ha2) + (lz * hl0 - lx * hl2)
        f[5] = fa2 + (ox * ha1 - oy * ha0) + (lx * hl1 - ly * hl0)
        v, a = vn, an
    for i in range(n - 1, -1, -1):
        f = f_all[i]
        out[i] = axis[i, 0] * f[3] + axis[i, 1] * f[4] + axis[i, 2] * f[5]
        if i > 0:
            # act: f' = R f; n' = R n + p x f'
            ri, pt, fp = r_all[i], trans[i], f_all[i - 1]
            g0 = ri[0, 0] * f[0] + ri[0, 1] * f[1] + ri[0, 2] * f[2]
            g1 = ri[1, 0] * f[0] + ri[1, 1] * f[1] + ri[1, 2] * f[2]
            g2 = ri[2, 0] * f[0] + ri[2, 1] * f[1] + ri[2, 2] * f[2]
            fp[0] += g0
            fp[1] += g1
            fp[2] += g2
            fp[3] += ri[0, 0] * f[3] + ri[0, 1] * f[4] + ri[0, 2] * f[5] + (pt[1] * g2 - pt[2] * g1)
            fp[4] += ri[1, 0] * f[3] + ri[1, 1] * f[4] + ri[1, 2] * f[5] + (pt[2] * g0 - pt[0] * g2)
            fp[5] += ri[2, 0] * f[3] + ri[2, 1] * f[4] + ri[2, 2] * f[5] + (pt[0] * g1 - pt[1] * g0)


@njit(cache=True, inline="always")
def _inertia_times(m, cx, cy, cz, ic, mv):  # pragma: no cover - compiled
    """Spatial inertia (mass ``m``, centre ``c``, rotational inertia ``ic`` about it) times motion ``mv``.

    ``f = m (v - c x w)``, ``n = Ic w + c x f`` (Pinocchio's ``Inertia * Motion``).
    """
    vx, vy, vz, wx, wy, wz = mv[0], mv[1], mv[2], mv[3], mv[4], mv[5]
    f0 = m * (vx - (cy * wz - cz * wy))
    f1 = m * (vy - (cz * wx - cx * wz))
    f2 = m * (vz - (cx * wy - cy * wx))
    n0 = ic[0, 0] * wx + ic[0, 1] * wy + ic[0, 2] * wz + (cy * f2 - cz * f1)
    n1 = ic[1, 0] * wx + ic[1, 1] * wy + ic[1, 2] * wz + (cz * f0 - cx * f2)
    n2 = ic[2, 0] * wx + ic[2, 1] * wy + ic[2, 2] * wz + (cx * f1 - cy * f0)
    return f0, f1, f2, n0, n1, n2


@njit(cache=True)
def mass_matrix(q, model, out):  # pragma: no cover - compiled
    """``M(q)`` into ``out`` (n, n): column ``j`` is RNEA at ``ddq = e_j``, no velocity, no gravity."""
    n = q.size
    zero = np.zeros(n)
    unit = np.zeros(n)
    col = np.empty(n)
    for j in range(n):
        unit[j] = 1.0
        rnea(q, zero, unit, model, False, col)
        unit[j] = 0.0
        for i in range(n):
            out[i, j] = col[i]
    for i in range(n):  # symmetric to the last bit: the mean of the two triangles
        for j in range(i):
            s = 0.5 * (out[i, j] + out[j, i])
            out[i, j] = s
            out[j, i] = s


@njit(cache=True)
def free_acceleration(q, dq, tau, model, out):  # pragma: no cover - compiled
    """``M(q)^-1 (tau - C dq - g)`` into ``out`` (n,), by an in-place Cholesky factorisation of ``M``."""
    n = q.size
    m = np.empty((n, n))
    mass_matrix(q, model, m)
    nle = np.empty(n)
    rnea(q, dq, np.zeros(n), model, True, nle)
    for r in range(n):  # Cholesky, lower triangle in place
        for c in range(r + 1):
            v = m[r, c]
            for k in range(c):
                v -= m[r, k] * m[c, k]
            m[r, c] = np.sqrt(v) if r == c else v / m[c, c]
    for r in range(n):
        v = tau[r] - nle[r]
        for k in range(r):
            v -= m[r, k] * out[k]
        out[r] = v / m[r, r]
    for r in range(n - 1, -1, -1):
        v = out[r]
        for k in range(r + 1, n):
            v -= m[k, r] * out[k]
        out[r] = v / m[r, r]

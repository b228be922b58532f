"""Compiled kernels of the momentum observer: the model terms and the residual's update over a block of samples.

The observer (:class:`detection.observer.MomentumObserver`) needs, per sample, the generalised momentum
``p = M(q) dq``, the Coriolis transpose term ``C(q, dq)^T dq`` and the gravity torque ``g(q)``. They
come from the constants of the Pinocchio model (:class:`envs.model.rigid_body.RigidBodyChain`: joint
placements, axes, link inertias, gravity) in one recursion over the serial chain, without forming
``M`` or ``C``:

* forward pass, in each joint's frame (linear part first, Pinocchio's convention): the body
  velocity ``v_i = X_i^-1 v_{i-1} + S_i dq_i`` and the gravity acceleration ``a_i = X_i^-1 a_{i-1}``
  from ``a_0 = (-g, 0)``; the body momentum ``h_i = I_i v_i`` and gravity force ``f_i = I_i a_i``;
* backward pass: the subtree sums ``H_k = sum_{i>=k} h_i`` and ``F_k`` (carried to the parent by
  ``X^*``), and

  ``p_k = S_k . H_k``,  ``g_k = S_k . F_k``,  ``(C^T dq)_k = -S_k . (v_k x* H_k)``.

The last is ``dT/dq_k`` of the kinetic energy ``T = dq^T M(q) dq / 2`` at fixed ``dq``: with
``dM/dt = C + C^T`` (the property of Pinocchio's Coriolis matrix the observer relies on), the
Lagrange equations give ``C dq = dM/dt dq - dT/dq``, hence ``C^T dq = dT/dq``, the same for every
factorisation ``C`` with that property. In the world frame, ``q_k`` moves the bodies ``i >= k``:
``dv_i/dq_k = S_k x (v_i - v_k)`` and ``dI_i/dq_k = S_k x* I_i - I_i S_k x``, and the two terms of
``dT/dq_k = sum_{i>=k} (h_i . dv_i/dq_k + v_i . dI_i/dq_k v_i / 2)`` add up to ``-S_k . (v_k x* H_k)``.

``tests/detection/test_observer_compiled.py`` checks the terms against Pinocchio's ``crba``,
``computeCoriolisMatrix`` and ``computeGeneralizedGravity`` to 1e-9, and the observer's residual
against its Pinocchio path on recorded env streams of every robot.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from envs.physics.friction import gaz_friction_torque

__all__ = [
    "FRICTION_COULOMB_VISCOUS",
    "FRICTION_GAZ",
    "FRICTION_GIVEN",
    "FRICTION_NONE",
    "STATE_SIZE",
    "momentum_terms",
    "observe_block",
    "pack_constants",
    "vectors",
    "work_buffer",
]


@njit(cache=True)
def momentum_terms(q, dq, model, vel, acc, out_p, out_ctdq, out_g):  # pragma: no cover - compiled
    """``p = M(q) dq`` into ``out_p``, ``C(q, dq)^T dq`` into ``out_ctdq`` and ``g(q)`` into ``out_g`` (n,).

    ``model`` is ``RigidBodyChain.args`` (its scratch ``work_rot`` holds the joint rotations and
    ``work_force`` the momentum sums afterwards); ``vel`` (n, 6) and ``acc`` (n, 6) are scratch:
    the body velocities, and the subtree sums of gravity forces.
    """
    rot, trans, axis, mass, com, inertia, gravity, r_all, h_all = model
    n = q.size
    l0, l1, l2, o0, o1, o2 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    a0, a1, a2 = -gravity[0], -gravity[1], -gravity[2]
    for i in range(n):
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
        px, py, pz = trans[i, 0], trans[i, 1], trans[i, 2]
        ux = l0 - (py * o2 - pz * o1)
        uy = l1 - (pz * o0 - px * o2)
        uz = l2 - (px * o1 - py * o0)
        r00, r01, r02 = ri[0, 0], ri[0, 1], ri[0, 2]
        r10, r11, r12 = ri[1, 0], ri[1, 1], ri[1, 2]
        r20, r21, r22 = ri[2, 0], ri[2, 1], ri[2, 2]
        vl0 = r00 * ux + r10 * uy + r20 * uz
        vl1 = r01 * ux + r11 * uy + r21 * uz
        vl2 = r02 * ux + r12 * uy + r22 * uz
        vo0 = r00 * o0 + r10 * o1 + r20 * o2 + x * dq[i]
        vo1 = r01 * o0 + r11 * o1 + r21 * o2 + y * dq[i]
        vo2 = r02 * o0 + r12 * o1 + r22 * o2 + z * dq[i]
        g0 = r00 * a0 + r10 * a1 + r20 * a2  # the gravity acceleration stays purely linear
        g1 = r01 * a0 + r11 * a1 + r21 * a2
        g2 = r02 * a0 + r12 * a1 + r22 * a2
        m, cx, cy, cz, ic = mass[i], com[i, 0], com[i, 1], com[i, 2], inertia[i]
        # h = I v: f = m (v - c x w), n = Ic w + c x f
        hl0 = m * (vl0 - (cy * vo2 - cz * vo1))
        hl1 = m * (vl1 - (cz * vo0 - cx * vo2))
        hl2 = m * (vl2 - (cx * vo1 - cy * vo0))
        ha0 = ic[0, 0] * vo0 + ic[0, 1] * vo1 + ic[0, 2] * vo2 + (cy * hl2 - cz * hl1)
        ha1 = ic[1, 0] * vo0 + ic[1, 1] * vo1 + ic[1, 2] * vo2 + (cz * hl0 - cx * hl2)
        ha2 = ic[2, 0] * vo0 + ic[2, 1] * vo1 + ic[2, 2] * vo2 + (cx * hl1 - cy * hl0)
        h = h_all[i]
        h[0], h[1], h[2], h[3], h[4], h[5] = hl0, hl1, hl2, ha0, ha1, ha2
        b = acc[i]
        # f = I (a, 0) = (m a, c x m a)
        f0, f1, f2 = m * g0, m * g1, m * g2
        b[0], b[1], b[2] = f0, f1, f2
        b[3], b[4], b[5] = cy * f2 - cz * f1, cz * f0 - cx * f2, cx * f1 - cy * f0
        v = vel[i]
        v[0], v[1], v[2], v[3], v[4], v[5] = vl0, vl1, vl2, vo0, vo1, vo2
        l0, l1, l2, o0, o1, o2 = vl0, vl1, vl2, vo0, vo1, vo2
        a0, a1, a2 = g0, g1, g2
    for i in range(n - 1, -1, -1):
        h, b, v = h_all[i], acc[i], vel[i]
        x, y, z = axis[i, 0], axis[i, 1], axis[i, 2]
        out_p[i] = x * h[3] + y * h[4] + z * h[5]
        out_g[i] = x * b[3] + y * b[4] + z * b[5]
        # angular part of v x* H: w x N + v x F
        n0 = (v[4] * h[5] - v[5] * h[4]) + (v[1] * h[2] - v[2] * h[1])
        n1 = (v[5] * h[3] - v[3] * h[5]) + (v[2] * h[0] - v[0] * h[2])
        n2 = (v[3] * h[4] - v[4] * h[3]) + (v[0] * h[1] - v[1] * h[0])
        out_ctdq[i] = -(x * n0 + y * n1 + z * n2)
        if i > 0:
            ri, pt = r_all[i], trans[i]
            _force_to_parent(ri, pt, h, h_all[i - 1], 0)
            _force_to_parent(ri, pt, b, acc[i - 1], 0)


@njit(cache=True, inline="always")
def _force_to_parent(ri, pt, f, fp, o):  # pragma: no cover - compiled
    """``fp[o:o+6] += X^* f[o:o+6]``: ``f' = R f``, ``n' = R n + p x f'``."""
    g0 = ri[0, 0] * f[o] + ri[0, 1] * f[o + 1] + ri[0, 2] * f[o + 2]
    g1 = ri[1, 0] * f[o] + ri[1, 1] * f[o + 1] + ri[1, 2] * f[o + 2]
    g2 = ri[2, 0] * f[o] + ri[2, 1] * f[o + 1] + ri[2, 2] * f[o + 2]
    fp[o] += g0
    fp[o + 1] += g1
    fp[o + 2] += g2
    fp[o + 3] += ri[0, 0] * f[o + 3] + ri[0, 1] * f[o + 4] + ri[0, 2] * f[o + 5] + (pt[1] * g2 - pt[2] * g1)
    fp[o + 4] += ri[1, 0] * f[o + 3] + ri[1, 1] * f[o + 4] + ri[1, 2] * f[o + 5] + (pt[2] * g0 - pt[0] * g2)
    fp[o + 5] += ri[2, 0] * f[o + 3] + ri[2, 1] * f[o + 4] + ri[2, 2] * f[o + 5] + (pt[0] * g1 - pt[1] * g0)


FRICTION_NONE, FRICTION_GAZ, FRICTION_COULOMB_VISCOUS, FRICTION_GIVEN = 0, 1, 2, 3
"""``observe_block``'s friction kinds: none; Gaz et al.'s sigmoid (``envs.physics.friction.GazFriction``,
``params`` rows phi1, phi2, phi3); Coulomb and viscous (``detection.observer.JointFriction``, rows
coulomb, viscous, smoothing); given per sample (``values``)."""

# One call's arguments are few flat arrays (numba's dispatch costs about a microsecond per array):
# the constants (chain, thresholds, friction parameters), the work buffer (the model's scratch and the
# observer's vectors), the state and the samples.
STATE_SIZE = 8
"""``state``: ``[has_p0, last_t, first_exceed_s, t_end, sample_rate_hz, gain, friction_scale, friction_kind]``."""


def pack_constants(
    chain_args: tuple[NDArray[np.float64], ...],
    threshold: NDArray[np.float64],
    watched: NDArray[np.int64],
    params: NDArray[np.float64],
) -> NDArray[np.float64]:
    """The kernel's constants as one flat array: the chain (``RigidBodyChain.args`` less its scratch), the
    per-joint thresholds (Nm), the watched-joint mask and the (3, n) friction parameters."""
    rot, trans, axis, mass, com, inertia, gravity = chain_args[:7]
    n = mass.size
    mask = np.zeros(n)
    mask[np.asarray(watched, dtype=np.int64)] = 1.0
    parts = (rot, trans, axis, mass, com, inertia, gravity, threshold, mask, params)
    return np.concatenate([np.ascontiguousarray(x, dtype=np.float64).ravel() for x in parts])


def work_buffer(n: int) -> NDArray[np.float64]:
    """A zeroed work buffer for an ``n``-joint chain; :func:`vectors` views the observer's part."""
    return np.zeros(42 * n)


def vectors(work: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """The (8, n) view ``[p0, integral, last_rate, residual, p, C^T dq, g, tau_f]`` of a work buffer."""
    return work[27 * n : 35 * n].reshape(8, n)


@njit(cache=True, inline="always")
def _unpack(consts, work, n):  # pragma: no cover - compiled
    o = 0
    rot = consts[o : o + 9 * n].reshape((n, 3, 3))
    o += 9 * n
    trans = consts[o : o + 3 * n].reshape((n, 3))
    o += 3 * n
    axis = consts[o : o + 3 * n].reshape((n, 3))
    o += 3 * n
    mass = consts[o : o + n]
    o += n
    com = consts[o : o + 3 * n].reshape((n, 3))
    o += 3 * n
    inertia = consts[o : o + 9 * n].reshape((n, 3, 3))
    o += 9 * n
    gravity = consts[o : o + 3]
    o += 3
    threshold = consts[o : o + n]
    mask = consts[o + n : o + 2 * n]
    params = consts[o + 2 * n : o + 5 * n].reshape((3, n))
    r_all = work[0 : 9 * n].reshape((n, 3, 3))
    h_all = work[9 * n : 15 * n].reshape((n, 6))
    vel = work[15 * n : 21 * n].reshape((n, 6))
    acc = work[21 * n : 27 * n].reshape((n, 6))
    vec = work[27 * n : 35 * n].reshape((8, n))
    qk = work[35 * n : 36 * n]
    dqk = work[36 * n : 37 * n]
    model = (rot, trans, axis, mass, com, inertia, gravity, r_all, h_all)
    return model, threshold, mask, params, vel, acc, vec, qk, dqk


@njit(cache=True)
def observe_block(q, dq, tau, consts, work, state, values):  # pragma: no cover - compiled
    """Advance the observer over a block of K samples, the oldest first; returns ``(level, code)``.

    Args:
        q, dq, tau: (K, n) joint positions (rad), velocities (rad/s) and link-side torques (Nm), any
            float type.
        consts: :func:`pack_constants`.
        work: :func:`work_buffer`; its :func:`vectors` ``[p0, integral, last_rate, residual]`` are
            updated in place, then hold the latest sample's ``[p, C^T dq, g, tau_f]``.
        state: (STATE_SIZE,) ``[has_p0, last_t, first_exceed_s]`` (``last_t`` and ``first_exceed_s``
            NaN for none), updated in place; then the call's ``t_end`` (the newest sample's time, s;
            sample ``k`` is at ``t_end - (K - 1 - k) / sample_rate_hz``), ``sample_rate_hz`` (Hz,
            unused for K = 1), the gain ``K_O`` (1/s), the factor on the friction model (a model
            error's ``1 + friction_pct / 100``) and the ``FRICTION_*`` kind.
        values: (K, n) the friction torque per sample for ``FRICTION_GIVEN``, Nm (unscaled).

    Returns:
        The block's largest ``max_j |r_j| / threshold_j`` over the watched joints, and a code: -1 for
        success; -2 for a joint stream that is not finite (nothing applied); ``k >= 0`` for a sample
        whose time does not increase on the previous one (the block stops there, the samples before
        it applied).
    """
    k_n, n = q.shape
    for k in range(k_n):
        for j in range(n):
            if not (np.isfinite(q[k, j]) and np.isfinite(dq[k, j]) and np.isfinite(tau[k, j])):
                return 0.0, -2
    model, threshold, mask, params, vel, acc, vec, qk, dqk = _unpack(consts, work, n)
    p0, integral, last_rate, residual = vec[0], vec[1], vec[2], vec[3]
    p, ctdq, g, fr = vec[4], vec[5], vec[6], vec[7]
    t_end, sample_rate_hz, gain, friction_scale = state[3], state[4], state[5], state[6]
    friction_kind = int(state[7])
    level = 0.0
    for k in range(k_n):
        for j in range(n):
            qk[j], dqk[j] = q[k, j], dq[k, j]
        momentum_terms(qk, dqk, model, vel, acc, p, ctdq, g)
        _friction(dqk, friction_kind, params, values, k, fr)
        t = t_end - (k_n - 1 - k) / sample_rate_hz if k_n > 1 else t_end
        last_t = state[1]
        first = state[0] == 0.0
        if not first and not t - last_t > 0.0:
            return level, k
        for j in range(n):
            rate = float(tau[k, j]) + ctdq[j] - g[j]
            if friction_kind != FRICTION_NONE:
                rate = rate - friction_scale * fr[j]
            if first:
                p0[j] = p[j]
            else:
                # Trapezoidal integral of the model part; r enters at its last value.
                dt = t - last_t
                integral[j] += 0.5 * (rate + last_rate[j]) * dt + residual[j] * dt
                residual[j] = gain * (p[j] - p0[j] - integral[j])
            last_rate[j] = rate
        state[0], state[1] = 1.0, t
        sample_level = 0.0
        for j in range(n):
            if mask[j] != 0.0:
                sample_level = max(sample_level, abs(residual[j]) / threshold[j])
        if sample_level > 1.0:
            if np.isnan(state[2]):
                state[2] = t
        else:
            state[2] = np.nan
        level = max(level, sample_level)
    return level, -1


@njit(cache=True, inline="always")
def _friction(dq, kind, params, values, k, out):  # pragma: no cover - compiled
    """The friction model's torque at ``dq`` into ``out`` (n,), Nm."""
    if kind == FRICTION_GAZ:
        gaz_friction_torque(dq, params[0], params[1], params[2], out)
    elif kind == FRICTION_COULOMB_VISCOUS:
        for j in range(dq.size):
            out[j] = params[0, j] * np.tanh(dq[j] / params[2, j]) + params[1, j] * dq[j]
    elif kind == FRICTION_GIVEN:
        for j in range(dq.size):
            out[j] = values[k, j]

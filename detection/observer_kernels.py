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

__all__ = ["momentum_terms", "observe_block"]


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


@njit(cache=True)
def observe_block(
    q, dq, tau, friction, times, gain, threshold, watched, model, state, vectors, scratch
):  # pragma: no cover - compiled
    """Advance the observer over a block of K samples, the oldest first; returns ``(level, bad)``.

    Args:
        q, dq, tau: (K, n) joint positions (rad), velocities (rad/s) and link-side torques (Nm).
        friction: (K, n) the model's friction torque at each sample (scaled), Nm (zeros without one).
        times: (K,) the samples' times, s.
        gain: the observer gain ``K_O``, 1/s.
        threshold: (n,) per-joint thresholds, Nm.
        watched: (J,) the watched joints.
        model: ``RigidBodyChain.args``.
        state: (3,) ``[has_p0, last_t, first_exceed_s]`` (``last_t`` and ``first_exceed_s`` NaN for none),
            updated in place.
        vectors: (7, n) ``[p0, integral, last_rate, residual]``, updated in place, then the latest
            sample's ``[p, C^T dq, g]``.
        scratch: (2, n, 6) the kernel's scratch.

    Returns:
        The block's largest ``max_j |r_j| / threshold_j`` over the watched joints, and the index of
        a sample whose time does not increase on the previous one (-1 for none; the block stops
        there, with the samples before it applied).
    """
    k_n, n = q.shape
    p0, integral, last_rate, residual = vectors[0], vectors[1], vectors[2], vectors[3]
    p, ctdq, g = vectors[4], vectors[5], vectors[6]
    vel, acc = scratch[0], scratch[1]
    level = 0.0
    for k in range(k_n):
        momentum_terms(q[k], dq[k], model, vel, acc, p, ctdq, g)
        t = times[k]
        last_t = state[1]
        if state[0] == 0.0 or np.isnan(last_t):
            for j in range(n):
                p0[j] = p[j]
            state[0] = 1.0
            for j in range(n):
                last_rate[j] = tau[k, j] + ctdq[j] - g[j] - friction[k, j]
        else:
            dt = t - last_t
            if not dt > 0.0:
                return level, k
            for j in range(n):
                rate = tau[k, j] + ctdq[j] - g[j] - friction[k, j]
                # Trapezoidal integral of the model part; r enters at its last value.
                integral[j] += 0.5 * (rate + last_rate[j]) * dt + residual[j] * dt
                residual[j] = gain * (p[j] - p0[j] - integral[j])
                last_rate[j] = rate
        state[1] = t
        sample_level = 0.0
        for w in watched:
            sample_level = max(sample_level, abs(residual[w]) / threshold[w])
        if sample_level > 1.0:
            if np.isnan(state[2]):
                state[2] = t
        else:
            state[2] = np.nan
        level = max(level, sample_level)
    return level, -1

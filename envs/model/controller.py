"""Cartesian velocity control on top of joint impedance, with model-based compensation.

The commanded tool twist is resolved to joint velocities by damped least squares (with a posture
task in the null space), integrated into a joint reference, and tracked by a joint impedance
``tau = K (q_ref - q) + D (dq_ref - dq) + C(q, dq) dq + g(q)``; Coriolis and gravity come from the
same URDF's model, like a torque-controlled cobot's own compensation: in the 1 kHz loop from the
compiled RNEA (``envs.model.rigid_body``, tested against Pinocchio to 1e-9), fused with the
impedance law in one compiled call; with ``compiled_dynamics=False`` from Pinocchio. The reference may
lead the measured configuration only by a bounded error, so a blocked arm pushes with a bounded
force instead of winding up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from envs.model.dynamics import RobotDynamics
from envs.model.rigid_body import RigidBodyChain, rnea
from envs.validate import check_non_negative, check_number, check_positive

__all__ = ["CartesianVelocityController", "ControllerSpec"]


@dataclass(frozen=True, kw_only=True)
class ControllerSpec:
    """Gains and limits.

    Attributes:
        stiffness_nm_per_rad: joint impedance stiffness, per joint.
        damping_ratio: damping ratio of each joint's impedance against its own inertia.
        effort_limits_nm: torque saturation, per joint.
        max_error_nm: the reference leads ``q`` by at most ``max_error_nm / K`` per joint.
        dls_damping: damping of the least-squares inverse, in m (or rad).
        posture_gain_per_s: null-space pull towards the posture, 1/s.
    """

    stiffness_nm_per_rad: tuple[float, ...]
    effort_limits_nm: tuple[float, ...]
    damping_ratio: float = 0.8
    max_error_nm: float = 15.0
    dls_damping: float = 0.01
    posture_gain_per_s: float = 1.0

    def __post_init__(self) -> None:
        n, m = len(self.stiffness_nm_per_rad), len(self.effort_limits_nm)
        if n != m:
            raise ValueError(f"stiffness_nm_per_rad and effort_limits_nm must have the same length, got {n} and {m}")
        for name in ("stiffness_nm_per_rad", "effort_limits_nm"):
            for i, value in enumerate(getattr(self, name)):
                check_positive(f"{name}[{i}]", value)
        check_number("damping_ratio", self.damping_ratio, lo=0, hi=2, lo_open=True)
        check_positive("max_error_nm", self.max_error_nm, unit="Nm")
        check_positive("dls_damping", self.dls_damping)
        check_non_negative("posture_gain_per_s", self.posture_gain_per_s, unit="1/s")


class CartesianVelocityController:
    """Joint torques that make the tool follow a commanded twist.

    Args:
        dynamics: the arm's Pinocchio model.
        spec: gains and limits.
        frame: the controlled frame (the sphere centre).
        dt_s: control period, s.
        compiled_dynamics: Coriolis and gravity from the compiled RNEA in the same call as the law
            (default); False: from Pinocchio (the reference; the two agree to about 1e-12 Nm).
    """

    def __init__(
        self,
        dynamics: RobotDynamics,
        spec: ControllerSpec,
        *,
        frame: str,
        dt_s: float,
        compiled_dynamics: bool = True,
    ) -> None:
        self.dyn = dynamics
        self.compiled_dynamics = bool(compiled_dynamics)
        self.rigid_args = RigidBodyChain(dynamics.model).args  # the compiled RNEA's model (its scratch shared)
        self._nle = np.zeros(dynamics.nv)
        self._no_acc = np.zeros(dynamics.nv)
        self.spec = spec
        self.frame = frame
        self.dt_s = dt_s
        self.k = np.asarray(spec.stiffness_nm_per_rad, dtype=float)
        self.effort = np.asarray(spec.effort_limits_nm, dtype=float)
        self.max_error = spec.max_error_nm / self.k
        self.d = np.zeros_like(self.k)
        self.q_ref = np.zeros_like(self.k)
        self.posture = np.zeros_like(self.k)

    def reset(self, q: NDArray[np.float64]) -> None:
        """Start from rest at ``q``; the posture is ``q``; the damping is designed on ``M(q)``.

        The damping matrix is the "factorisation design" ``D = 2 z M^1/2 (M^-1/2 K M^-1/2)^1/2 M^1/2``,
        which gives every coupled mode of the impedance the damping ratio ``z``; a diagonal design
        on the diagonal of ``M`` would leave the light wrist under-damped and unstable at 1 kHz.

        Raises:
            ValueError: the impedance would be unstable at this control period.
        """
        self.q_ref = np.array(q, dtype=float)
        self.posture = self.q_ref.copy()
        w_m, v_m = np.linalg.eigh(self.dyn.mass_matrix(self.q_ref))
        m_half = (v_m * np.sqrt(w_m)) @ v_m.T
        m_half_inv = (v_m / np.sqrt(w_m)) @ v_m.T
        w_a, v_a = np.linalg.eigh(m_half_inv @ np.diag(self.k) @ m_half_inv)
        omega = np.sqrt(np.maximum(w_a, 0.0))
        self.d = 2.0 * self.spec.damping_ratio * m_half @ ((v_a * omega) @ v_a.T) @ m_half
        # Explicit impedance at period T: stable for w T < 2 and 2 z w T < 2; keep a margin.
        worst = float(omega.max() * self.dt_s)
        if worst > 0.5 or 2.0 * self.spec.damping_ratio * worst > 1.0:
            raise ValueError(f"joint impedance too stiff for dt {self.dt_s} s: fastest mode has w*dt = {worst:.2f}")

    def compiled_state(self) -> tuple:
        """What the compiled law reads, in :func:`_impedance_rnea`'s order: ``(rigid, no_acc, nle, posture,
        q_ref, k, d, max_error, effort, dls_damping**2, posture_gain_per_s, dt_s)``; the arrays are the
        controller's own (``q_ref`` moves in place each call; :meth:`reset` replaces ``posture``, ``q_ref``
        and ``d``)."""
        return (
            self.rigid_args,
            self._no_acc,
            self._nle,
            self.posture,
            self.q_ref,
            self.k,
            self.d,
            self.max_error,
            self.effort,
            self.spec.dls_damping**2,
            self.spec.posture_gain_per_s,
            self.dt_s,
        )

    def torque(
        self,
        q: NDArray[np.float64],
        dq: NDArray[np.float64],
        twist: NDArray[np.float64],
        jacobian: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """Joint torques (Nm) for a commanded tool twist ``[v (m/s), w (rad/s)]`` in the base frame.

        ``jacobian`` is the controlled frame's 6 x n Jacobian at ``q`` if the caller has it already.
        """
        jac = self.dyn.jacobian(q, self.frame) if jacobian is None else jacobian
        tau = np.empty_like(q)
        if self.compiled_dynamics:
            _impedance_rnea(jac, twist, q, dq, *self.compiled_state(), tau)
            return tau
        _impedance(
            jac,
            twist,
            q,
            dq,
            self.dyn.nonlinear_effects(q, dq),
            self.posture,
            self.q_ref,
            self.k,
            self.d,
            self.max_error,
            self.effort,
            self.spec.dls_damping**2,
            self.spec.posture_gain_per_s,
            self.dt_s,
            tau,
        )
        return tau


@njit(cache=True)
def _impedance_rnea(
    jac, twist, q, dq, rigid, no_acc, nle, posture, q_ref, k, d, max_error, effort, lam2, gain, dt, tau
):  # pragma: no cover - compiled
    """:func:`_impedance` with ``C(q, dq) dq + g(q)`` from the compiled RNEA into ``nle``, in one call."""
    rnea(q, dq, no_acc, rigid, True, nle)
    _impedance(jac, twist, q, dq, nle, posture, q_ref, k, d, max_error, effort, lam2, gain, dt, tau)


@njit(cache=True)
def _impedance(
    jac, twist, q, dq, nle, posture, q_ref, k, d, max_error, effort, lam2, gain, dt, tau
):  # pragma: no cover - compiled
    """Damped least squares with a posture task, reference update (in place), impedance torques.

    The 6 x 6 system ``(J J^T + l^2 I) y = twist - J dq_null`` is solved by an in-place Cholesky
    factorisation (it is symmetric positive definite), without temporaries: this runs every ms.
    """
    n = q.size
    dq_null = np.empty(n)
    for i in range(n):
        dq_null[i] = gain * (posture[i] - q_ref[i])
    a = np.empty((6, 6))
    y = np.empty(6)
    for r in range(6):
        acc = twist[r]
        for j in range(n):
            acc -= jac[r, j] * dq_null[j]
        y[r] = acc
        for c in range(r + 1):
            v = 0.0
            for j in range(n):
                v += jac[r, j] * jac[c, j]
            a[r, c] = v
        a[r, r] += lam2
    for r in range(6):  # Cholesky, lower triangle in place
        for c in range(r + 1):
            v = a[r, c]
            for m in range(c):
                v -= a[r, m] * a[c, m]
            a[r, c] = np.sqrt(v) if r == c else v / a[c, c]
    for r in range(6):  # forward substitution
        v = y[r]
        for m in range(r):
            v -= a[r, m] * y[m]
        y[r] = v / a[r, r]
    for r in range(5, -1, -1):  # back substitution
        v = y[r]
        for m in range(r + 1, 6):
            v -= a[m, r] * y[m]
        y[r] = v / a[r, r]
    dq_ref = np.empty(n)
    for j in range(n):
        v = dq_null[j]
        for r in range(6):
            v += jac[r, j] * y[r]
        dq_ref[j] = v
        ref = q_ref[j] + v * dt
        q_ref[j] = min(max(ref, q[j] - max_error[j]), q[j] + max_error[j])
    for i in range(n):
        t = k[i] * (q_ref[i] - q[i]) + nle[i]
        for j in range(n):
            t += d[i, j] * (dq_ref[j] - dq[j])
        tau[i] = min(max(t, -effort[i]), effort[i])

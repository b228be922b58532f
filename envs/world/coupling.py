"""Contact coupling: the instrumented tool-target pair between PyBullet and the impact subsystem.

The pair is excluded from PyBullet's collision and resolved by the impact subsystem
(``envs.physics.impact``) on 25 us bins, sub-stepped to microseconds in hard contacts. Each world
step the coupling

* finds the tool's indentation of the instrumented surface (a plane through the plan's surface
  point, optionally limited to a :class:`SurfaceFootprint`, and switchable at run time),
* hands the subsystem the arm's reflected mass and free acceleration along the normal (Pinocchio's
  ABA and a Cholesky solve of ``M(q)``), with this step's Coulomb friction's pull on it,
* applies the subsystem's impulse over the step to PyBullet as a force at the sphere centre, with
  the friction along the surface, and
* after PyBullet's step moves the arm onto the subsystem's resolved normal motion when they differ.

:class:`ContactCoupling` owns that state; :class:`ContactState` is the layout of what the compiled
sensing reads (``ContactCoupling.args``, a plain tuple).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from envs.model.dynamics import RobotDynamics
from envs.physics.impact import ImpactSubsystem, TargetDynamics, ToolMount
from envs.physics.materials import Specimen
from envs.world.timing import BIN_DT_S, BINS_PER_STEP, WORLD_DT_S

if TYPE_CHECKING:
    from envs.tasks.scenario import ProtocolPlan
    from envs.world.sensing import Sensing

__all__ = [
    "AWAY_M",
    "ContactCoupling",
    "ContactState",
    "SurfaceFootprint",
    "normal_free_acceleration",
    "tangential_prediction",
]

AWAY_M = -1.0  # the indentation reported where the surface is not there (the subsystem's "far away")
_NEAR_M = -0.01  # the subsystem runs from 10 mm before the surface on


@dataclass(frozen=True, kw_only=True)
class SurfaceFootprint:
    """Where the instrumented surface exists: a rectangle of the base x-y plane, optionally with a hole.

    The surfaces are horizontal (normal +z), so the footprint is given in base x-y. The tool meets
    the surface where the square that bounds the sphere (centre +- radius, per axis) overlaps the
    rectangle and does not lie wholly inside the hole: a sphere passes a slot of half-width ``h``
    iff its centre is within ``h - radius`` of the slot centre on both axes. A sphere that grazes an
    edge is resolved as if the plane went on (the subsystem is 1-D along the normal).

    Attributes:
        center_m: centre of the rectangle (x, y), m.
        half_extents_m: half sizes of the rectangle (x, y), m.
        hole_center_m: centre of the hole (x, y), m.
        hole_half_extents_m: half sizes of the hole (x, y), m; None: no hole.
    """

    center_m: tuple[float, float]
    half_extents_m: tuple[float, float]
    hole_center_m: tuple[float, float] = (0.0, 0.0)
    hole_half_extents_m: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        for name in ("center_m", "half_extents_m", "hole_center_m"):
            value = tuple(float(v) for v in getattr(self, name))
            if len(value) != 2 or not all(math.isfinite(v) for v in value):
                raise ValueError(f"{name} must be 2 finite numbers (x, y), got {getattr(self, name)!r}")
            object.__setattr__(self, name, value)
        if not min(self.half_extents_m) > 0.0:
            raise ValueError(f"half_extents_m must be positive, got {self.half_extents_m!r}")
        if self.hole_half_extents_m is not None:
            hole = tuple(float(v) for v in self.hole_half_extents_m)
            if len(hole) != 2 or not min(hole) > 0.0:
                raise ValueError(f"hole_half_extents_m must be 2 positive numbers or None, got {hole!r}")
            object.__setattr__(self, "hole_half_extents_m", hole)

    def meets(self, x_m: float, y_m: float, radius_m: float) -> bool:
        """Whether a sphere of ``radius_m`` centred above (x, y) meets the surface.

        >>> slot = SurfaceFootprint(center_m=(0, 0), half_extents_m=(0.1, 0.1), hole_half_extents_m=(0.045, 0.045))
        >>> slot.meets(0.015, 0.0, 0.025), slot.meets(0.025, 0.0, 0.025), slot.meets(0.2, 0.0, 0.025)
        (False, True, False)
        """
        (cx, cy), (hx, hy) = self.center_m, self.half_extents_m
        if abs(x_m - cx) >= hx + radius_m or abs(y_m - cy) >= hy + radius_m:
            return False
        if self.hole_half_extents_m is None:
            return True
        (ox, oy), (gx, gy) = self.hole_center_m, self.hole_half_extents_m
        return not (abs(x_m - ox) < gx - radius_m and abs(y_m - oy) < gy - radius_m)


class ContactState(NamedTuple):
    """The coupling's output of the latest world step, as the compiled sensing reads it.

    Attributes:
        force: (bins,) mean normal contact force on each bin, N (zeros when the subsystem did not run).
        tool_acc: (bins,) the tool's mean acceleration into the surface on each bin, m/s^2.
        normal: (3,) the instrumented surface's normal, world frame.
        flags: (2,) bool: the subsystem ran in this step; a force acted in it.
    """

    force: NDArray[np.float64]
    tool_acc: NDArray[np.float64]
    normal: NDArray[np.float64]
    flags: NDArray[np.bool_]


class ContactCoupling:
    """The instrumented pair of one arm: the surface, the impact subsystem and the force exchange.

    Args:
        dyn: the arm's Pinocchio model (frame "tool_sphere").
        sphere_radius_m: the tool sphere's radius, m.
        tool_mass_kg: the tool's mass on its mount (sphere and IMU housing), kg.
        mount_damping_ratio: damping ratio of the tool's mount mode.
        apply_force: ``(force_n, point_m)``: a world-frame force on the sphere for the next step.
        set_joint_states: ``(q, dq)``: overwrite PyBullet's joint state.
    """

    def __init__(
        self,
        dyn: RobotDynamics,
        *,
        sphere_radius_m: float,
        tool_mass_kg: float,
        mount_damping_ratio: float,
        apply_force: Callable[[NDArray[np.float64], NDArray[np.float64]], None],
        set_joint_states: Callable[[NDArray[np.float64], NDArray[np.float64]], None],
    ) -> None:
        self.dyn = dyn
        self.radius_m = sphere_radius_m
        self.tool_mass_kg = tool_mass_kg
        self.mount_damping_ratio = mount_damping_ratio
        self._apply_force = apply_force
        self._set_joint_states = set_joint_states
        self.impact: ImpactSubsystem | None = None
        self.plan: ProtocolPlan | None = None
        self.footprint: SurfaceFootprint | None = None
        self.friction_coefficient = 0.0
        self.last_normal_n = 0.0  # the mean normal force of the latest step, N
        self.last_step = None  # the subsystem's output of the latest step (None: it did not run)
        self._target_enabled = True
        self._gated = False  # a footprint or a disabled target: indentation() checks where the surface is
        self._beneath = False  # the tool went past the surface's plane where the surface is not
        self._surface = ((0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
        self.state = ContactState(
            np.zeros(BINS_PER_STEP), np.zeros(BINS_PER_STEP), np.array([0.0, 0.0, 1.0]), np.zeros(2, np.bool_)
        )
        self.args = tuple(self.state)  # what the kernels take
        self._no_friction = np.zeros(3)
        self._friction_dir, self._friction_jt = np.zeros(3), np.zeros(dyn.nv)  # tangential_prediction's outputs

    # ------------------------------------------------------------------ set-up
    def set_surface(self, plan: ProtocolPlan, footprint: SurfaceFootprint | None) -> None:
        """The instrumented plane of ``plan`` (its normal and surface point), limited to ``footprint``."""
        if footprint is not None and not np.allclose(plan.normal, (0.0, 0.0, 1.0)):
            raise ValueError(f"a footprint needs a horizontal surface (normal +z), got normal {plan.normal.tolist()}")
        self.plan = plan
        self.footprint = footprint
        self._target_enabled = True
        self._gated = footprint is not None
        self._beneath = False
        self._surface = (tuple(plan.normal.tolist()), tuple(plan.surface_point_m.tolist()))
        self.state.normal[:] = plan.normal
        self.state.force[:] = 0.0
        self.state.flags[:] = False
        self.impact = None
        self.last_step = None
        self.friction_coefficient = 0.0

    def set_specimen(self, specimen: Specimen, mount_freq_hz: float) -> None:
        """The impact subsystem for ``specimen``'s contact law and target, with the tool's mount mode."""
        self.friction_coefficient = specimen.material.friction
        self.impact = ImpactSubsystem(
            contact=specimen.contact,
            target=TargetDynamics.for_specimen(specimen),
            mount=self._mount(mount_freq_hz),
            bin_dt_s=BIN_DT_S,
            foam=specimen.foam,
        )

    def _mount(self, mount_freq_hz: float) -> ToolMount:
        return ToolMount(
            tool_mass_kg=self.tool_mass_kg, mount_freq_hz=mount_freq_hz, mount_damping_ratio=self.mount_damping_ratio
        )

    @property
    def target_enabled(self) -> bool:
        """Whether the instrumented surface is there."""
        return self._target_enabled

    def set_enabled(self, enabled: bool) -> None:
        """Make the surface appear or vanish (see :meth:`envs.world.impact_world.ImpactWorld.set_target_enabled`)."""
        enabled = bool(enabled)
        if enabled == self._target_enabled:
            return
        self._target_enabled = enabled
        self._gated = self.footprint is not None or not enabled
        if not enabled and self.impact is not None and self.impact.state.in_contact:
            self.impact.reset(s_arm_m=AWAY_M)
            self.last_normal_n = 0.0

    def reset(self, mount_freq_hz: float, tool_pos: NDArray[np.float64], tool_vel: NDArray[np.float64]) -> None:
        """At rest with this episode's mount frequency, the tool at ``tool_pos``."""
        self._beneath = False
        if self.impact is not None:
            self.impact.mount = self._mount(mount_freq_hz)
            self.impact.reset(s_arm_m=self.indentation(tool_pos, tool_vel)[0])
        self.last_normal_n = 0.0
        self.last_step = None
        self.state.force[:] = 0.0
        self.state.flags[:] = False

    # ------------------------------------------------------------------ the surface
    def indentation(self, tool_pos: NDArray[np.float64], tool_vel: NDArray[np.float64]) -> tuple[float, float]:
        """Indentation of the undeformed surface (m, > 0 in contact) and its rate, on the normal.

        Where the surface is not there (outside its footprint, disabled, or the tool beneath its
        plane) and no contact is in progress, the tool is reported far away (-1 m, at rest).
        """
        (nx, ny, nz), (cx, cy, cz) = self._surface
        px, py, pz = tool_pos.tolist()
        vx, vy, vz = tool_vel.tolist()
        s = self.radius_m - (nx * (px - cx) + ny * (py - cy) + nz * (pz - cz))
        if self._gated and not self._surface_there(px, py, s):
            return AWAY_M, 0.0
        return s, -(nx * vx + ny * vy + nz * vz)

    def _surface_there(self, px: float, py: float, s: float) -> bool:
        """Whether the tool at (px, py) with indentation ``s`` can meet the surface; tracks "beneath"."""
        if self.impact is not None and self.impact.state.in_contact:
            return True
        over = self._target_enabled and (self.footprint is None or self.footprint.meets(px, py, self.radius_m))
        if s <= 0.0:
            self._beneath = False  # above the plane
        elif not over:
            self._beneath = True  # past the plane where the surface is not: it stays unfelt until back above
        return over and not self._beneath

    # ------------------------------------------------------------------ the exchange
    def exchange(
        self,
        q: NDArray[np.float64],
        dq: NDArray[np.float64],
        tau: NDArray[np.float64],
        tool_pos: NDArray[np.float64],
        tool_vel: NDArray[np.float64],
        jac_tool: NDArray[np.float64],
    ) -> bool:
        """Run the subsystem over the coming world step if the tool is near; apply its force. Whether it ran.

        Args:
            q, dq: the joint state at the step's start.
            tau: the drive torques of the step, Nm.
            tool_pos, tool_vel: the sphere centre's position and velocity, world frame.
            jac_tool: (3, n) the sphere centre's linear Jacobian.

        Writes :attr:`state` (force and tool acceleration on the bins, the flags) and
        :attr:`last_step`.
        """
        st = self.state
        impact = self.impact
        self.last_step = None
        if st.flags[0]:  # the last step's output is spent
            st.force[:] = 0.0
            st.flags[:] = False
        if impact is None:
            return False
        s, v = self.indentation(tool_pos, tool_vel)
        if not (s > _NEAR_M or impact.state.in_contact or not impact.tool_quiescent()):  # the tool is away
            if not impact.target_quiescent():
                impact.relax_target(BINS_PER_STEP)  # only the surrogate settles
            return False
        n = self.plan.normal
        # Reflected mass along the normal and the free acceleration along it (ABA, no contact).
        dyn = self.dyn
        ddq_free = dyn.free_acceleration(q, dq, tau)
        drift = dyn.drift_acceleration(q, dq, "tool_sphere")
        jn = n @ jac_tool
        m_inv_jn = dyn.solve_mass(q, jn)  # factorises M(q); friction() reuses it
        reflected = 1.0 / float(jn @ m_inv_jn)
        friction = self.friction(n, jac_tool, ddq_free + m_inv_jn * self.last_normal_n, drift, tool_vel)
        # The friction is applied in this step, so its pull on the normal motion through the
        # arm's coupled dynamics belongs in the subsystem's free acceleration too.
        free_acc = normal_free_acceleration(jn, ddq_free, m_inv_jn, jac_tool, friction, n, drift)
        out = impact.step(
            n_bins=BINS_PER_STEP, s_arm_m=s, v_arm_mps=v, reflected_mass_kg=reflected, free_acc_mps2=free_acc
        )
        self.last_step = out
        st.force[:] = out.force_n
        st.tool_acc[:] = out.tool_acc_mps2
        st.flags[0] = True
        st.flags[1] = bool(out.force_n.any())
        self.last_normal_n = out.impulse_ns / WORLD_DT_S
        if out.impulse_ns > 0.0 or friction.any():
            self._apply_force(self.last_normal_n * n + friction, tool_pos)
        return True

    def friction(
        self,
        n: NDArray[np.float64],
        jac_tool: NDArray[np.float64],
        ddq: NDArray[np.float64],
        drift: NDArray[np.float64],
        tool_vel: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """Coulomb friction on the tool for this step, from the last step's mean normal force.

        ``ddq`` is the joint acceleration under the drive torques and that normal force; the mass
        matrix's factorisation is the one the caller's ``solve_mass`` left.

        Velocity-level Coulomb friction with stiction, as a time-stepping contact solver has it: the
        force that would bring the tool's tangential velocity at the end of the step to zero, capped
        at ``mu N``. It acts against the tangential velocity the tool would have without it (now plus
        one step of acceleration), through the arm's reflected mass along that direction. (An
        explicit, velocity-regularised law is unstable at 1 ms: with ``mu N / v_reg`` far above
        ``2 m / dt`` a slowly sliding pressed tool chatters.)
        """
        limit = self.friction_coefficient * self.last_normal_n
        if limit <= 0.0:
            return self._no_friction
        direction, jt = self._friction_dir, self._friction_jt
        speed = tangential_prediction(tool_vel, jac_tool @ ddq + drift, n, jac_tool, WORLD_DT_S, direction, jt)
        if speed < 1e-12:
            return self._no_friction
        tangential_mass = 1.0 / float(jt @ self.dyn.solve_mass_again(jt))
        return -min(limit, tangential_mass * speed / WORLD_DT_S) * direction

    def follow(
        self, q: NDArray[np.float64], dq: NDArray[np.float64], sensing: Sensing
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """After a step in which the subsystem ran: the arm moved onto its resolved normal motion.

        PyBullet feels a contact only as the step's mean force, so in a stiff contact its arm ends a
        step tens of micrometres off the trajectory the sub-stepped subsystem resolved (a metal
        indentation is a few micrometres). The subsystem is the authority on the normal: the world's
        joint state is corrected by the mass-weighted least change that puts the tool at the
        subsystem's position and normal velocity (an impulse, for the velocity). Returns ``(q, dq)``
        unchanged when it is not in contact, has pushed nothing, or agrees closely enough.
        """
        out = self.last_step
        if out is None or not (out.in_contact or out.impulse_ns > 0.0):
            return q, dq
        sensing.update_kinematics(q, dq)
        s_world, v_world = self.indentation(sensing.tool_pos, sensing.tool_vel)
        st = self.impact.state
        s_cm, v_cm = self.impact.centre_of_mass()
        ds, dv = s_cm - s_world, v_cm - v_world
        # Correct only what matters to the contact: 2 % of the indentation, or 1 mm/s (5 %) of speed; a
        # smaller velocity difference shows up as a position difference on a later step.
        if abs(ds) < 1e-7 + 0.02 * abs(st.s_arm + st.u - st.w_face) and abs(dv) < 1e-3 + 0.05 * abs(st.v_arm):
            return q, dq
        # s grows along -n: the tool must move by -ds along n, its normal velocity by -dv.
        jn = self.state.normal @ sensing.jac_tool[:3]
        w = self.dyn.solve_mass(q, jn)
        scale = 1.0 / float(jn @ w)
        q_new, dq_new = q - w * (ds * scale), dq - w * (dv * scale)
        self._set_joint_states(q_new, dq_new)
        return q_new, dq_new


@njit(cache=True)
def tangential_prediction(tool_vel, a_tool, n, jac, dt, direction, jt):  # pragma: no cover - compiled
    """The tool's predicted tangential speed; its direction and ``direction @ jac`` into the outputs.

    The prediction is ``v + a dt`` less its part along ``n``; every dot product sums in index order
    from zero, as numpy's do for these short vectors (so the friction is bit for bit the same).
    """
    v = np.empty(3)
    for i in range(3):
        v[i] = tool_vel[i] + a_tool[i] * dt
    along = 0.0
    for i in range(3):
        along += n[i] * v[i]
    for i in range(3):
        v[i] = v[i] - along * n[i]
    sq = 0.0
    for i in range(3):
        sq += v[i] * v[i]
    speed = math.sqrt(sq)
    if speed < 1e-12:
        return speed
    for i in range(3):
        direction[i] = v[i] / speed
    for j in range(jac.shape[1]):
        s = 0.0
        for i in range(3):
            s += direction[i] * jac[i, j]
        jt[j] = s
    return speed


@njit(cache=True)
def normal_free_acceleration(jn, ddq_free, m_inv_jn, jac, friction, n, drift):  # pragma: no cover - compiled
    """``-(jn . ddq_free + m_inv_jn . (jac^T friction) + n . drift)``, each sum in index order from zero."""
    a = 0.0
    for j in range(jn.size):
        a += jn[j] * ddq_free[j]
    b = 0.0
    for j in range(jac.shape[1]):
        jtf = 0.0
        for i in range(3):
            jtf += jac[i, j] * friction[i]
        b += m_inv_jn[j] * jtf
    c = 0.0
    for i in range(3):
        c += n[i] * drift[i]
    return -(a + b + c)

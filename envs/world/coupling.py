"""Contact coupling: the instrumented tool-target pair between PyBullet and the impact subsystem.

The pair is excluded from PyBullet's collision and resolved by the impact subsystem
(``envs.physics.impact``) on 25 us bins, sub-stepped to microseconds in hard contacts. Each world
step the coupling

* finds the tool's indentation of the instrumented surface (a plane through the plan's surface
  point, optionally limited to a :class:`SurfaceFootprint`, and switchable at run time),
* hands the subsystem the arm's reflected mass and free acceleration along the normal (the
  compiled CRBA, RNEA and a Cholesky solve of ``M(q)``, ``envs.model.rigid_body``; Pinocchio's ABA
  on the reference path), with this step's Coulomb friction's pull on it,
* applies the subsystem's impulse over the step to PyBullet as a force at the sphere centre, with
  the friction along the surface, and
* after PyBullet's step moves the arm onto the subsystem's resolved normal motion when they differ.

:class:`ContactCoupling` owns that state; :class:`ContactState` is the layout of what the compiled
sensing reads (``ContactCoupling.args``, a plain tuple).

On the compiled path (the default) the exchange is one compiled call, :func:`exchange_step`, on an
:class:`ExchangeKernel`, called past numba's dispatcher (``envs.world.fastcall``); ``compiled=False``
keeps the reference: Pinocchio's terms and the subsystem's Python step.

numba's cache keys a compiled function on its own file's contents only, and the kernels here compile
in what they call (``envs.model.rigid_body``, ``envs.physics.impact``, ``envs.physics.foam``): a change
there that leaves this file as it is leaves its cached kernels running the old code. Such a change
must change this file too: count it up in the callee revision comment below the imports. The exchange
and the follow are compiled into ``envs.world.step.world_step`` as well (the default path's one call per
world step): a change here, or to a callee of these kernels, must count up step.py's callee revision too.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numba import njit, types
from numba.experimental import structref
from numpy.typing import NDArray

from envs.model.dynamics import RobotDynamics
from envs.model.rigid_body import (
    RigidBodyChain,
    cholesky_factor,
    cholesky_solve,
    free_acceleration_work,
    mass_matrix_work,
    point_drift,
)
from envs.physics.impact import ImpactStep, ImpactSubsystem, TargetDynamics, ToolMount, impact_step
from envs.physics.materials import Specimen
from envs.world.fastcall import BoundKernel
from envs.world.timing import BIN_DT_S, BINS_PER_STEP, WORLD_DT_S

# Callee revision 3 (see the module docstring): 1, the compiled exchange; 2, the compact CRBA (rigid_body);
# 3, foam_static_force through foam._laws_at (impact_step's foam).

if TYPE_CHECKING:
    from envs.tasks.scenario import ProtocolPlan
    from envs.world.sensing import Sensing

__all__ = [
    "AWAY_M",
    "IO_IMPULSE",
    "IO_IN_CONTACT",
    "IO_NORMAL_N",
    "ContactCoupling",
    "ContactState",
    "ExchangeKernel",
    "SurfaceFootprint",
    "exchange_given",
    "exchange_step",
    "follow_correction",
    "follow_step",
    "new_exchange_kernel",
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
        compiled: the exchange (the arm's rigid-body terms, the friction, the subsystem's step) in one
            compiled call (:func:`exchange_step`), and the correction's solve in another
            (:func:`follow_correction`); False: Pinocchio's terms and the subsystem's Python step
            (:meth:`~envs.physics.impact.ImpactSubsystem.step_reference`), the reference the compiled
            path is tested against. Settable between steps.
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
        compiled: bool = True,
    ) -> None:
        self.dyn = dyn
        self.radius_m = sphere_radius_m
        self.tool_mass_kg = tool_mass_kg
        self.mount_damping_ratio = mount_damping_ratio
        self.compiled = bool(compiled)
        self._apply_force = apply_force
        self._set_joint_states = set_joint_states
        self.impact: ImpactSubsystem | None = None
        self.plan: ProtocolPlan | None = None
        self.footprint: SurfaceFootprint | None = None
        self._mu = 0.0  # the friction coefficient (property: the compiled call reads it from _io)
        self._io = np.zeros(_IO_SIZE)  # the compiled exchange's inputs and outputs (last_normal_n lives here)
        self.last_impulse_ns = 0.0  # the subsystem's impulse over the latest step, N s
        self.last_friction_n = np.zeros(3)  # the friction applied in the latest step, world frame, N
        self.in_contact = False  # the tool touches the target at the end of the latest step
        self._ran = False  # the subsystem ran in the latest step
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
        # The compiled exchange: its own rigid-body model (its scratch), the tool's point, the work arrays.
        rigid = RigidBodyChain(dyn.model)
        joint, point = rigid.frame_point("tool_sphere")
        n = dyn.nv
        self._rigid_args = rigid.args
        self._tool_point = (np.array([joint], np.int64), point)
        self._work = (np.zeros((4, 6, 6)), np.zeros((n, n)), np.zeros((8, n)), np.zeros((4, 3)))
        self._io[_IO_DT], self._io[_IO_RADIUS] = WORLD_DT_S, sphere_radius_m
        self._kernel = None  # an ExchangeKernel, made with the impact subsystem (set_specimen)
        self._exchange_call = BoundKernel(exchange_step)
        self._exchange_given_call = BoundKernel(exchange_given)
        self._follow_call = BoundKernel(follow_step)
        self._correction_call = BoundKernel(follow_correction)
        self._q_new, self._dq_new = np.zeros(n), np.zeros(n)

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
        self._io[_IO_POINT : _IO_POINT + 3] = plan.surface_point_m
        self.state.force[:] = 0.0
        self.state.flags[:] = False
        self.impact = None
        self._kernel = None
        self._forget_step()
        self.friction_coefficient = 0.0

    @property
    def last_normal_n(self) -> float:
        """The mean normal force of the latest step in which the subsystem ran, N (0 after a reset).

        Held in the compiled exchange's io vector, so that the world's fused call
        (:func:`envs.world.step.world_step`) reads the same value as the separate calls.
        """
        return float(self._io[_IO_NORMAL_N])

    @last_normal_n.setter
    def last_normal_n(self, value: float) -> None:
        self._io[_IO_NORMAL_N] = value

    @property
    def friction_coefficient(self) -> float:
        """Coulomb coefficient of the tool against the current specimen (0: none); both paths read it."""
        return self._mu

    @friction_coefficient.setter
    def friction_coefficient(self, value: float) -> None:
        self._mu = float(value)
        self._io[_IO_MU] = self._mu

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
        force, tool_acc, normal, flags = self.state
        joint, point = self._tool_point
        six, chol, vec, small = self._work
        self._kernel = new_exchange_kernel(
            self._rigid_args,
            joint,
            point,
            self.impact.args,
            force,
            tool_acc,
            normal,
            flags,
            six,
            chol,
            vec,
            small,
            self._io,
        )

    def _mount(self, mount_freq_hz: float) -> ToolMount:
        return ToolMount(
            tool_mass_kg=self.tool_mass_kg, mount_freq_hz=mount_freq_hz, mount_damping_ratio=self.mount_damping_ratio
        )

    def _forget_step(self) -> None:
        self.last_normal_n = 0.0
        self.last_impulse_ns = 0.0
        self.last_friction_n[:] = 0.0
        self.in_contact = False
        self._ran = False

    @property
    def last_step(self) -> ImpactStep | None:
        """The subsystem's output of the latest step (copies), or None where it did not run."""
        if not self._ran:
            return None
        st = self.state
        return ImpactStep(
            force_n=st.force.copy(),
            tool_acc_mps2=st.tool_acc.copy(),
            impulse_ns=self.last_impulse_ns,
            in_contact=self.in_contact,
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
        # A surface that appears while the tool is past its plane stays gated until the tool is back above.
        self._gated = self.footprint is not None or not enabled or self._beneath
        if not enabled and self.impact is not None and self.impact.state.in_contact:
            self.impact.reset(s_arm_m=AWAY_M)
            self.last_normal_n = 0.0

    def reset(self, mount_freq_hz: float, tool_pos: NDArray[np.float64], tool_vel: NDArray[np.float64]) -> None:
        """At rest with this episode's mount frequency, the tool at ``tool_pos``."""
        self._beneath = False
        if self.impact is not None:
            self.impact.mount = self._mount(mount_freq_hz)
            self.impact.reset(s_arm_m=self.indentation(tool_pos, tool_vel)[0])
        self._forget_step()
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
            if self.footprint is None and self._target_enabled:
                self._gated = False  # an enabled surface everywhere: ungated from here on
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
            q, dq: the joint state at the step's start (contiguous float64 on the compiled path).
            tau: the drive torques of the step, Nm.
            tool_pos, tool_vel: the sphere centre's position and velocity, world frame.
            jac_tool: (3, n) the sphere centre's linear Jacobian.

        Writes :attr:`state` (force and tool acceleration on the bins, the flags),
        :attr:`last_normal_n`, :attr:`last_impulse_ns`, :attr:`last_friction_n` and :attr:`in_contact`.
        """
        impact = self.impact
        self._ran = False
        if self.compiled and impact is not None and not self._gated:
            # Everything in one call, the indentation and the "is the tool near" test included.
            ran = self._exchange_call.call(self._kernel, q, dq, tau, tool_pos, tool_vel, jac_tool, self.last_normal_n)
            return self._took(ran, tool_pos)
        st = self.state
        if st.flags[0]:  # the last step's output is spent
            st.force[:] = 0.0
            st.flags[:] = False
        if impact is None:
            return False
        s, v = self.indentation(tool_pos, tool_vel)
        if not (s > _NEAR_M or impact.state.in_contact or not impact.tool_quiescent()):  # the tool is away
            if not impact.target_quiescent():
                impact.relax_target(BINS_PER_STEP)  # only the surrogate settles
            self.in_contact = False
            return False
        if self.compiled:
            ran = self._exchange_given_call.call(self._kernel, q, dq, tau, tool_vel, jac_tool, s, v, self.last_normal_n)
            return self._took(ran, tool_pos)
        return self._exchange_reference(q, dq, tau, tool_pos, tool_vel, jac_tool, s, v)

    @property
    def fusable(self) -> bool:
        """Whether the exchange is :func:`exchange_step` on :attr:`kernel` (compiled, a subsystem, no gate):
        the world may then run it inside its own compiled call and hand the result to :meth:`took`."""
        return self.compiled and self.impact is not None and not self._gated

    @property
    def kernel(self) -> ExchangeKernel | None:
        """The compiled exchange's :class:`ExchangeKernel` (None: no subsystem)."""
        return self._kernel

    def took(self, code: int, tool_pos: NDArray[np.float64]) -> bool:
        """What :meth:`exchange` does after its compiled call, for a call made elsewhere (``code``:
        :func:`exchange_step`'s): the attributes set, the target relaxed or the force applied. Whether it ran."""
        self._ran = False
        return self._took(code, tool_pos)

    def _took(self, ran: int, tool_pos: NDArray[np.float64]) -> bool:
        """What the compiled exchange left (``ran``: :func:`exchange_step`'s code): apply its force."""
        if ran != _RAN:
            if ran == _AWAY_TARGET_MOVING:
                self.impact.relax_target(BINS_PER_STEP)  # only the surrogate settles
            self.in_contact = False
            return False
        io = self._io  # its _IO_NORMAL_N is last_normal_n
        self.last_impulse_ns = float(io[_IO_IMPULSE])
        self.in_contact = io[_IO_IN_CONTACT] > 0.5
        self._ran = True
        small = self._work[3]
        self.last_friction_n[:] = small[_SMALL_FRICTION]
        if io[_IO_APPLY] > 0.5:
            self._apply_force(small[_SMALL_PUSH].copy(), tool_pos)
        return True

    def _exchange_reference(self, q, dq, tau, tool_pos, tool_vel, jac_tool, s, v) -> bool:
        """The exchange on Pinocchio's terms and the subsystem's Python step (``compiled=False``)."""
        st, impact = self.state, self.impact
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
        out = impact.step_reference(
            n_bins=BINS_PER_STEP, s_arm_m=s, v_arm_mps=v, reflected_mass_kg=reflected, free_acc_mps2=free_acc
        )
        self._ran = True
        self.in_contact = out.in_contact
        self.last_impulse_ns = out.impulse_ns
        self.last_friction_n[:] = friction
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
        matrix's factorisation is the one the caller's ``solve_mass`` left. (The reference path's; the
        compiled :func:`exchange_step` computes the same.)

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
        if not self._ran or not (self.in_contact or self.last_impulse_ns > 0.0):
            return q, dq
        sensing.update_kinematics(q, dq)
        if self.compiled and (not self._gated or self.impact.state.in_contact):  # the surface is there
            q_new, dq_new = self._q_new, self._dq_new
            if not self._follow_call.call(
                self._kernel, q, dq, sensing.tool_pos, sensing.tool_vel, sensing.jac_tool, q_new, dq_new
            ):
                return q, dq
            q_new, dq_new = q_new.copy(), dq_new.copy()  # handed on as the world's state
            self._set_joint_states(q_new, dq_new)
            return q_new, dq_new
        s_world, v_world = self.indentation(sensing.tool_pos, sensing.tool_vel)
        st = self.impact.state
        s_cm, v_cm = self.impact.centre_of_mass()
        ds, dv = s_cm - s_world, v_cm - v_world
        # Correct only what matters to the contact: 2 % of the indentation, or 1 mm/s (5 %) of speed; a
        # smaller velocity difference shows up as a position difference on a later step.
        if abs(ds) < 1e-7 + 0.02 * abs(st.s_arm + st.u - st.w_face) and abs(dv) < 1e-3 + 0.05 * abs(st.v_arm):
            return q, dq
        # s grows along -n: the tool must move by -ds along n, its normal velocity by -dv.
        if self.compiled:
            q_new, dq_new = np.empty_like(self._q_new), np.empty_like(self._dq_new)  # handed on as the state
            self._correction_call.call(self._kernel, q, dq, sensing.jac_tool, ds, dv, q_new, dq_new)
        else:
            jn = self.state.normal @ sensing.jac_tool[:3]
            w = self.dyn.solve_mass(q, jn)
            scale = 1.0 / float(jn @ w)
            q_new, dq_new = q - w * (ds * scale), dq - w * (dv * scale)
        self._set_joint_states(q_new, dq_new)
        return q_new, dq_new


# The exchange kernel's io vector: inputs (mu, dt, the sphere's radius, the surface point), then its
# outputs of the latest step.
_IO_MU, _IO_DT, _IO_RADIUS, _IO_POINT, _IO_NORMAL_N, _IO_IMPULSE, _IO_IN_CONTACT, _IO_APPLY = 0, 1, 2, 3, 6, 7, 8, 9
_IO_SIZE = 10
# The slots that envs.world.step's world_step reads.
IO_NORMAL_N, IO_IMPULSE, IO_IN_CONTACT = _IO_NORMAL_N, _IO_IMPULSE, _IO_IN_CONTACT
# exchange_step's codes: the tool is away (the target at rest, or moving: it relaxes), or it ran.
_AWAY, _AWAY_TARGET_MOVING, _RAN = 0, 1, 2
# Rows of its (4, 3) small work array.
_SMALL_DRIFT, _SMALL_A_TOOL, _SMALL_FRICTION, _SMALL_PUSH = range(4)


@structref.register
class ExchangeKernelType(types.StructRef):
    """numba's type of :class:`ExchangeKernel`."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class ExchangeKernel(structref.StructRefProxy):
    """What :func:`exchange_step` reads and writes, in one compiled object (one pointer to pass).

    The arrays are their owners' (shared, not copied): the subsystem's state and constants (its mount
    changes them in place at a reset), the foam layer's state, the coupling's :class:`ContactState`.
    A new subsystem (:meth:`ContactCoupling.set_specimen`) gets a new kernel.

    Fields: ``rigid`` (the coupling's :class:`~envs.model.rigid_body.RigidBodyModel`, its scratch
    used), ``joint`` ((1,) int64) and ``point`` ((3,), m): the tool sphere's centre on its body
    (:meth:`~envs.model.rigid_body.RigidBodyChain.frame_point`); ``impact`` (the subsystem's
    ``args``, as :func:`~envs.physics.impact.impact_step` takes them); ``force``, ``tool_acc``,
    ``normal``, ``flags`` (the :class:`ContactState`); ``six``, ``chol``, ``vec``, ``small`` (work:
    (4, 6, 6), (n, n), (8, n), (4, 3)); ``io`` (the friction coefficient and the world step in, the
    step's mean normal force, impulse, contact and whether to apply a force out).
    """

    def __new__(cls, rigid, joint, point, impact, force, tool_acc, normal, flags, six, chol, vec, small, io):
        return structref.StructRefProxy.__new__(
            cls, rigid, joint, point, impact, force, tool_acc, normal, flags, six, chol, vec, small, io
        )


structref.define_proxy(
    ExchangeKernel,
    ExchangeKernelType,
    ["rigid", "joint", "point", "impact", "force", "tool_acc", "normal", "flags", "six", "chol", "vec", "small", "io"],
)


@njit(cache=True)
def new_exchange_kernel(
    rigid, joint, point, impact, force, tool_acc, normal, flags, six, chol, vec, small, io
):  # pragma: no cover - compiled
    """An :class:`ExchangeKernel` (compiled and cached, unlike the proxy's constructor)."""
    return ExchangeKernel(rigid, joint, point, impact, force, tool_acc, normal, flags, six, chol, vec, small, io)


@njit(cache=True)
def exchange_step(kernel, q, dq, tau, tool_pos, tool_vel, jac, last_normal):  # pragma: no cover - compiled
    """One world step's exchange with the impact subsystem, in one call; no allocation. Returns a code:
    ``_AWAY`` (the tool is away), ``_AWAY_TARGET_MOVING`` (away, and the target must relax) or ``_RAN``.

    :meth:`ContactCoupling.exchange` on an ungated surface (no footprint, enabled): the latest
    step's spent output cleared, the indentation of the plane (as :meth:`ContactCoupling.indentation`)
    and whether the tool is near, then :func:`exchange_given`'s work.

    Args:
        kernel: the :class:`ExchangeKernel`.
        q, dq, tau: the joint state at the step's start and the link-side torques of the step.
        tool_pos, tool_vel: (3,) the sphere centre's position and velocity, world frame.
        jac: (3, n) its linear Jacobian (rows 0-2 read).
        last_normal: the latest step's mean normal force, N.
    """
    force, flags, normal, io = kernel.force, kernel.flags, kernel.normal, kernel.io
    if flags[0]:  # the last step's output is spent
        for i in range(force.size):
            force[i] = 0.0
        flags[0], flags[1] = False, False
    nx, ny, nz = normal[0], normal[1], normal[2]
    p0, p1, p2 = io[_IO_POINT], io[_IO_POINT + 1], io[_IO_POINT + 2]
    s = io[_IO_RADIUS] - (nx * (tool_pos[0] - p0) + ny * (tool_pos[1] - p1) + nz * (tool_pos[2] - p2))
    v = -(nx * tool_vel[0] + ny * tool_vel[1] + nz * tool_vel[2])
    x = kernel.impact[0]
    in_contact = x[8] > 0.5
    tool_quiet = abs(x[2]) < 1e-10 and abs(x[3]) < 1e-7
    if not (s > _NEAR_M or in_contact or not tool_quiet):
        target_quiet = abs(x[4]) < 1e-9 and abs(x[5]) < 1e-7 and abs(x[6]) < 1e-9 and abs(x[7]) < 1e-7
        return _AWAY if target_quiet else _AWAY_TARGET_MOVING
    _exchange(kernel, q, dq, tau, tool_vel, jac, s, v, last_normal)
    return _RAN


@njit(cache=True)
def exchange_given(kernel, q, dq, tau, tool_vel, jac, s, v, last_normal):  # pragma: no cover - compiled
    """The exchange with the tool near, its indentation ``s`` (m) and rate ``v`` (m/s) given (a gated
    surface: :meth:`ContactCoupling.indentation` decides where it is). Returns ``_RAN``.

    What :meth:`ContactCoupling._exchange_reference` does on Pinocchio's terms, on the compiled ones
    (``envs.model.rigid_body``): the arm's free acceleration (CRBA, RNEA, a Cholesky factorisation),
    the tool's drift ``Jdot dq``, the reflected mass ``1 / (j_n M^-1 j_n)`` along the normal, the
    step's Coulomb friction (as :meth:`ContactCoupling.friction`), the free acceleration along the
    normal with the friction's pull (:func:`normal_free_acceleration`), then the subsystem's step
    (:func:`~envs.physics.impact.impact_step`). Writes the :class:`ContactState` (force, tool
    acceleration, flags), the friction and the force to apply (``small``'s rows) and ``io``'s outputs.
    """
    _exchange(kernel, q, dq, tau, tool_vel, jac, s, v, last_normal)
    return _RAN


@njit(cache=True, inline="always")
def _exchange(kernel, q, dq, tau, tool_vel, jac, s, v, last_normal):  # pragma: no cover - compiled
    """:func:`exchange_given`'s work."""
    rigid, vec, small, io, normal = kernel.rigid, kernel.vec, kernel.small, kernel.io, kernel.normal
    chol = kernel.chol
    n = q.size
    dt = io[_IO_DT]
    ddq_free, jn, m_inv_jn, ddq, jt, w = vec[2], vec[3], vec[4], vec[5], vec[6], vec[7]
    free_acceleration_work(q, dq, tau, rigid, kernel.six, chol, vec[0:2], ddq_free)
    drift = small[_SMALL_DRIFT]
    point_drift(q, dq, rigid, kernel.joint[0], kernel.point, drift)
    n0, n1, n2 = normal[0], normal[1], normal[2]
    for j in range(n):
        jn[j] = n0 * jac[0, j] + n1 * jac[1, j] + n2 * jac[2, j]
        m_inv_jn[j] = jn[j]
    cholesky_solve(chol, m_inv_jn)
    dot = 0.0
    for j in range(n):
        dot += jn[j] * m_inv_jn[j]
    reflected = 1.0 / dot
    friction = small[_SMALL_FRICTION]
    friction[0], friction[1], friction[2] = 0.0, 0.0, 0.0
    limit = io[_IO_MU] * last_normal
    if limit > 0.0:
        for j in range(n):
            ddq[j] = ddq_free[j] + m_inv_jn[j] * last_normal
        a_tool = small[_SMALL_A_TOOL]
        for i in range(3):
            acc = 0.0
            for j in range(n):
                acc += jac[i, j] * ddq[j]
            a_tool[i] = acc + drift[i]
        direction = small[_SMALL_PUSH]  # scratch until the push is written
        speed = tangential_prediction(tool_vel, a_tool, normal, jac, dt, direction, jt)
        if speed >= 1e-12:
            for j in range(n):
                w[j] = jt[j]
            cholesky_solve(chol, w)
            dot = 0.0
            for j in range(n):
                dot += jt[j] * w[j]
            magnitude = min(limit, (1.0 / dot) * speed / dt)
            for i in range(3):
                friction[i] = -magnitude * direction[i]
    free_acc = normal_free_acceleration(jn, ddq_free, m_inv_jn, jac, friction, normal, drift)
    x, p, ip, fstate, fparams, ftables, fk = kernel.impact
    force, flags = kernel.force, kernel.flags
    impulse = impact_step(x, p, ip, fstate, fparams, ftables, fk, s, v, reflected, free_acc, force, kernel.tool_acc)
    hit = False
    for i in range(force.size):
        if force[i] != 0.0:
            hit = True
            break
    flags[0], flags[1] = True, hit
    normal_n = impulse / dt
    push = small[_SMALL_PUSH]
    rubs = friction[0] != 0.0 or friction[1] != 0.0 or friction[2] != 0.0
    for i in range(3):
        push[i] = normal_n * normal[i] + friction[i]
    io[_IO_NORMAL_N], io[_IO_IMPULSE] = normal_n, impulse
    io[_IO_IN_CONTACT] = x[8]
    io[_IO_APPLY] = 1.0 if (impulse > 0.0 or rubs) else 0.0


@njit(cache=True)
def follow_step(kernel, q, dq, tool_pos, tool_vel, jac, q_out, dq_out):  # pragma: no cover - compiled
    """:meth:`ContactCoupling.follow` on a surface that is there: whether the arm must move, and if so
    its corrected state into ``q_out``, ``dq_out`` (:func:`follow_correction`).

    ``tool_pos``, ``tool_vel``, ``jac``: the sphere centre's position, velocity and Jacobian at the
    step's end (rows 0-2 read). The world's indentation against the subsystem's centre of mass, with
    the reference's thresholds: 2 % of the indentation (plus 0.1 um), 1 mm/s plus 5 % of the speed.
    """
    normal, io, x = kernel.normal, kernel.io, kernel.impact[0]
    nx, ny, nz = normal[0], normal[1], normal[2]
    p0, p1, p2 = io[_IO_POINT], io[_IO_POINT + 1], io[_IO_POINT + 2]
    s_world = io[_IO_RADIUS] - (nx * (tool_pos[0] - p0) + ny * (tool_pos[1] - p1) + nz * (tool_pos[2] - p2))
    v_world = -(nx * tool_vel[0] + ny * tool_vel[1] + nz * tool_vel[2])
    share = x[12]
    ds = (x[0] + share * x[2]) - s_world
    dv = (x[1] + share * x[3]) - v_world
    if abs(ds) < 1e-7 + 0.02 * abs(x[0] + x[2] - x[4]) and abs(dv) < 1e-3 + 0.05 * abs(x[1]):
        return False
    follow_correction(kernel, q, dq, jac, ds, dv, q_out, dq_out)
    return True


@njit(cache=True)
def follow_correction(kernel, q, dq, jac, ds, dv, q_out, dq_out):  # pragma: no cover - compiled
    """:meth:`ContactCoupling.follow`'s correction: ``q - w ds / (j_n w)``, ``dq - w dv / (j_n w)`` with
    ``w = M(q)^-1 j_n`` (the compiled CRBA and a Cholesky solve), into ``q_out`` and ``dq_out``.

    ``jac``: the sphere centre's Jacobian at ``q`` (rows 0-2 read); the normal is the kernel's.
    """
    rigid, vec, chol, normal = kernel.rigid, kernel.vec, kernel.chol, kernel.normal
    n = q.size
    mass_matrix_work(q, rigid, kernel.six, chol)
    cholesky_factor(chol)
    jn, w = vec[3], vec[4]
    n0, n1, n2 = normal[0], normal[1], normal[2]
    for j in range(n):
        jn[j] = n0 * jac[0, j] + n1 * jac[1, j] + n2 * jac[2, j]
        w[j] = jn[j]
    cholesky_solve(chol, w)
    dot = 0.0
    for j in range(n):
        dot += jn[j] * w[j]
    scale = 1.0 / dot
    for j in range(n):
        q_out[j] = q[j] - w[j] * (ds * scale)
        dq_out[j] = dq[j] - w[j] * (dv * scale)


@njit(cache=True)
def tangential_prediction(tool_vel, a_tool, n, jac, dt, direction, jt):  # pragma: no cover - compiled
    """The tool's predicted tangential speed; its direction and ``direction @ jac`` into the outputs.

    The prediction is ``v + a dt`` less its part along ``n``; every dot product sums in index order
    from zero, as numpy's do for these short vectors (so the friction is bit for bit the same).
    """
    v = direction  # the output row as scratch: no allocation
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

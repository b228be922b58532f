"""The instrumented world: a torque-controlled arm in PyBullet, one target, and what the sensors feel.

Multi-rate co-simulation (docs/design.md section 4), composed of one module per idea:

* PyBullet (``envs.world.sim``) integrates the arm at 1 kHz under the controller's torques
  (``envs.model.controller``) and handles every contact but the instrumented pair.
* Contact coupling (``envs.world.coupling``): the instrumented tool-target pair is excluded from
  PyBullet's collision and resolved by the impact subsystem (``envs.physics.impact``) on 25 us bins,
  sub-stepped to microseconds in hard contacts; its impulse over each step is handed back to
  PyBullet as a force at the sphere centre, with Coulomb friction along the surface.
* Structure (``envs.world.structure``): the arm's elastic-joint modes and the flange's local modes,
  excited by the contact force (``envs.world.modes``).
* Sensing (``envs.world.sensing``): the IMU feels the rigid-body specific force of its frame
  (interpolated onto the bins), the tool's high-rate motion in the contact, the modes and the
  drives' vibration (``envs.physics.drive_vibration``); the sensor chains (``envs.world.sensors``)
  turn that into samples, the joint sensors read the link side.

A world step is: the controller's torques and the link-side friction, the coupling's exchange,
PyBullet's step, the coupling's correction, then the sensing and the structure on their state objects.
On the default path (the Cartesian controller with its compiled dynamics, an enabled instrumented
surface without a footprint on the compiled coupling; ``ImpactWorld.fused = False`` turns it off) the
compiled parts are one call per world step (``envs.world.step.world_step``): after PyBullet's step and
state read, the correction, the sensing and, where the control step goes on, the next world step's
torques and exchange; the first world step of a control step gets its torques and exchange from a call
of its own. Elsewhere (a joint-space
drive, a footprint, no target, the reference paths) they are separate calls
(``envs.world.step.drive_torques``, ``ContactCoupling.exchange`` and ``follow``,
``envs.world.step.step_kernel_call``). The compiled calls go past numba's dispatcher
(``envs.world.fastcall``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from envs.model.controller import CartesianVelocityController, ControllerSpec
from envs.model.dynamics import RobotDynamics
from envs.model.kinematics import SerialChain
from envs.model.robots import RobotSpec, tool_down_rotation, urdf_path
from envs.physics.friction import FRICTION
from envs.physics.impact import ImpactSubsystem
from envs.physics.materials import Material, Specimen
from envs.tasks.scenario import ProtocolPlan
from envs.world.coupling import ContactCoupling, SurfaceFootprint
from envs.world.drive import JointDrive
from envs.world.fastcall import BoundKernel
from envs.world.sensing import EE_SPEED_RANGE_MPS, SENSED_FRAMES, Sensing, WorldStep
from envs.world.sensors import ImuSpec, JointSensorSpec
from envs.world.sim import Simulation
from envs.world.step import (
    WORLD_DIRTY,
    WORLD_FOLLOW,
    WORLD_IO_CODE,
    WORLD_IO_CORRECTED,
    WORLD_IO_FIRST_BIN,
    WORLD_PRE,
    WORLD_READ,
    WORLD_SENSE,
    WORLD_STATES,
    drive_torques,
    link_side_torque,
    new_drive_kernel,
    new_drive_work,
    new_step_kernel,
    new_world_kernel,
    set_step_structure,
    step_kernel_call,
    world_pre,
    world_step,
)
from envs.world.structure import Structure, StructureSpec
from envs.world.timing import BIN_DT_S, BINS_PER_STEP, WORLD_DT_S

__all__ = [
    "BIN_DT_S",
    "EE_SPEED_RANGE_MPS",
    "WORLD_DT_S",
    "ImpactWorld",
    "StructureSpec",
    "SurfaceFootprint",
    "WorldStep",
]


def _as_twist(twist: NDArray[np.floating]) -> NDArray[np.float64]:
    """The twist as the compiled controller takes it: a contiguous float64 ``(6,)`` array (itself if it is one).

    Raises:
        ValueError: another shape.
    """
    out = np.ascontiguousarray(twist, dtype=np.float64)
    if out.shape != (6,):
        raise ValueError(f"the twist must have shape (6,) ([v, w], m/s and rad/s), got shape {out.shape}")
    return out


class ImpactWorld:
    """One arm with its tool and sensors, and at most one instrumented target.

    Args:
        robot: the robot spec.
        control_dt_s: control period (a whole number of 1 ms world steps).
        render_mode: None, "human" or "rgb_array".
        imu: the flange IMU spec.
        joint_sensors: the joint sensor spec.
        structure: structural dynamics (drive vibration takes the robot's gear ratio).

    Its parts: :attr:`sim` (the PyBullet facade), :attr:`controller`, :attr:`coupling`
    (:class:`~envs.world.coupling.ContactCoupling`), :attr:`structure`
    (:class:`~envs.world.structure.Structure`) and :attr:`sensing`
    (:class:`~envs.world.sensing.Sensing`).
    """

    def __init__(
        self,
        robot: RobotSpec,
        *,
        control_dt_s: float,
        render_mode: str | None = None,
        imu: ImuSpec | None = None,
        joint_sensors: JointSensorSpec | None = None,
        structure: StructureSpec | None = None,
    ) -> None:
        self.robot = robot
        self.n_world = round(control_dt_s / WORLD_DT_S)
        self.control_dt_s = self.n_world * WORLD_DT_S
        self.imu_spec = imu or ImuSpec()
        self.joint_sensor_spec = joint_sensors or JointSensorSpec()
        self.structure_spec = structure or StructureSpec()
        urdf_text, urdf_file = urdf_path(robot)
        self.dyn = RobotDynamics(urdf_text, robot.joint_names, ("tool_sphere", "imu_link"))
        self.chain = SerialChain(urdf_text, robot.joint_names, SENSED_FRAMES)
        self.sim = Simulation(dt_s=WORLD_DT_S, render_mode=render_mode)
        self.sim.load_plane()
        self.sim.load_robot("robot", urdf_file)
        self._joints = self.sim.joint_indices("robot", robot.joint_names)
        self._set_torques, self._pyb_step, self._joint_states = self.sim.joint_io("robot", self._joints)
        sphere_link = self.sim.link_index("robot", "tool_sphere")
        self.controller = CartesianVelocityController(
            self.dyn,
            ControllerSpec(stiffness_nm_per_rad=robot.stiffness_nm_per_rad, effort_limits_nm=robot.effort_limits_nm),
            frame="tool_sphere",
            dt_s=WORLD_DT_S,
        )
        self.tool_mass_kg = robot.tool.sphere_mass_kg + robot.tool.imu_mass_kg
        self.friction = FRICTION.get(robot.name)  # link-side joint friction (docs/physics.md section 7.2); None: none
        self._friction_args = None if self.friction is None else self.friction.arrays
        self.structure = Structure(self.structure_spec, robot)
        self.sensing = Sensing(
            robot,
            self.chain,
            world_steps=self.n_world,
            imu=self.imu_spec,
            joint_sensors=self.joint_sensor_spec,
            gear_error=self.structure.gear_error,  # resolved for the robot (None: on where it has a transmission)
        )
        sim, joints = self.sim, self._joints
        self.coupling = ContactCoupling(
            self.dyn,
            sphere_radius_m=robot.tool.sphere_radius_m,
            tool_mass_kg=self.tool_mass_kg,
            mount_damping_ratio=self.structure_spec.mount_damping_ratio,
            apply_force=lambda force, point: sim.apply_force("robot", sphere_link, force, point),
            set_joint_states=lambda q, dq: sim.set_joint_states("robot", joints, q, dq),
        )
        self.material: Material | None = None
        self._target_bodies: list[str] = []
        self._no_imu_noise = np.zeros((BINS_PER_STEP, 6))  # the kernel's noise arguments when it does not read
        self._no_joint_noise = np.zeros((2, robot.dof))
        # The compiled step's state tuples in one object (one pointer to pass, not fifty arrays).
        self._kernel = new_step_kernel(self.chain.args, self.sensing.args, self.structure.args, self.coupling.args)
        self._kernel_structure = self.structure.args
        self._step_call = BoundKernel(step_kernel_call)  # past numba's dispatch (envs.world.fastcall)
        # The controller and the friction in one compiled call (made at each reset: see _drive_kernel).
        self._drive_call = BoundKernel(drive_torques)
        self._drive = None
        self._drive_of: tuple[NDArray[np.float64], ...] = ()
        # The fused path's one call per world step (world_step) on the world's state buffer: q, dq, the drive
        # torques and the link side's (rows); the kernel is remade when the drive's or the exchange's is.
        self._joint_states_raw = self.sim.joint_states_raw("robot", self._joints)
        self._state = np.zeros((4, robot.dof))
        self._joint_new = np.zeros((2, robot.dof))
        self._world_io = np.zeros(3)
        self._world = None
        self._world_of: tuple = (None, None)
        self._world_call = BoundKernel(world_step)
        self._world_pre_call = BoundKernel(world_pre)
        # Who holds the world's joint state and torques of the latest step: the separate path's arrays (_qa, _dqa,
        # _taua), or the fused path's buffer (_state), of which the _q, _dq and _tau properties hand out copies.
        self._fused_current = False
        self._fresh: NDArray[np.float64] | None = None
        self.fused = True  # the one-call path where it applies (False: the separate calls everywhere)
        self.time_s = 0.0

    # ------------------------------------------------------------------ set-up
    @property
    def plan(self) -> ProtocolPlan | None:
        """The plan whose surface is instrumented (None before :meth:`set_target`)."""
        return self.coupling.plan

    @property
    def impact(self) -> ImpactSubsystem | None:
        """The impact subsystem of the current target (None: no target)."""
        return self.coupling.impact

    @property
    def footprint(self) -> SurfaceFootprint | None:
        """Where the instrumented plane exists (None: everywhere)."""
        return self.coupling.footprint

    def set_target(
        self,
        specimen: Specimen | None,
        plan: ProtocolPlan,
        *,
        footprint: SurfaceFootprint | None = None,
        target_parts: tuple[tuple[str, str | None], ...] | None = None,
    ) -> None:
        """Place the target of ``specimen`` (None: no target) for ``plan`` and enable it.

        The world uses only ``plan.normal`` and ``plan.surface_point_m``: the instrumented surface is
        the plane through that point with that normal.

        Args:
            specimen: the target's specimen, or None.
            plan: the plan whose surface the tool meets.
            footprint: where that plane exists (None: everywhere); needs a horizontal surface.
            target_parts: ``(body, link)`` pairs (link None: the base) that the caller built through
                ``self.sim`` to show the target; the world excludes them from PyBullet's contact with
                the sphere and leaves them to the caller. None: the world shows its own target
                (a plate, or a body surrogate's pad on a stand) and removes it on the next call.
        """
        for name in self._target_bodies:
            self.sim.remove_body(name)
        self._target_bodies = []
        self.coupling.set_surface(plan, footprint)
        self.material = specimen.material if specimen else None
        if specimen is None:
            return
        if target_parts is None:
            self._show_target(specimen.material, plan.surface_point_m)
            target_parts = tuple((name, None) for name in self._target_bodies)
        for body, link in target_parts:
            self.sim.disable_collision("robot", "tool_sphere", body, link)
        self.coupling.set_specimen(specimen, self.structure.mount_freq_hz)

    def _show_target(self, mat: Material, top: NDArray[np.float64]) -> None:
        """The world's own target bodies: a plate, or a body surrogate's pad on a stand."""
        if mat.body is None:
            thick = 0.05 if mat.name == "foam" else 0.02
            self.sim.create_box(
                "target",
                half_extents_m=(0.15, 0.15, thick / 2),
                position_m=top - np.array([0.0, 0.0, thick / 2]),
                rgba=mat.rgba,
            )
            self._target_bodies.append("target")
        else:
            self.sim.create_box(
                "target", half_extents_m=(0.04, 0.04, 0.01), position_m=top - np.array([0, 0, 0.01]), rgba=mat.rgba
            )
            stand_h = max(top[2] - 0.02, 0.01)
            self.sim.create_box(
                "target_stand",
                half_extents_m=(0.03, 0.03, stand_h / 2),
                position_m=np.array([top[0], top[1], stand_h / 2]),
                rgba=(0.3, 0.3, 0.3, 1.0),
            )
            self._target_bodies += ["target", "target_stand"]

    @property
    def target_enabled(self) -> bool:
        """Whether the instrumented surface is there (see :meth:`set_target_enabled`)."""
        return self.coupling.target_enabled

    def set_target_enabled(self, enabled: bool) -> None:
        """Make the instrumented surface appear or vanish at run time (a lid swung open).

        A vanished surface is felt nowhere; a contact in progress ends at once (the surface is gone).
        A surface that appears while the tool is past its plane is felt once the tool has come back
        above it, never by a tool already beneath.
        """
        self.coupling.set_enabled(enabled)

    def start_configuration(self, position_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """Joint configuration with the sphere centre at ``position_m`` and the tool pointing down.

        Raises:
            ValueError: the pose is out of reach.
        """
        q, err = self.dyn.inverse_kinematics(
            "tool_sphere", position_m, tool_down_rotation(self.robot.tool_yaw_rad), np.array(self.robot.seed_q)
        )
        if err > 1e-4:
            raise ValueError(
                f"start pose {np.round(position_m, 4).tolist()} is out of reach of {self.robot.name} "
                f"(residual {err:.2e})"
            )
        return q

    def reset(self, q0: NDArray[np.float64], rng: np.random.Generator) -> WorldStep:
        """Put the arm at rest at ``q0`` and every dynamic state at rest; return the first readings.

        ``rng`` draws, in this order: the structural frequency spread, the torque-sensor biases, the
        drive tones, the local-mode directions, the gears' kinematic errors, then the readings' noise.
        """
        self.structure.draw_spread(rng)
        self.sim.reset_joints("robot", self._joints, q0)
        self.controller.reset(q0)
        self._drive_kernel()
        self.sensing.reset(rng)
        self.time_s = 0.0
        self._qa, self._dqa = self.sim.joint_states("robot", self._joints)
        self._fused_current = False
        self._taua = self.dyn.gravity(self._qa)
        q0 = self._qa
        self.structure.reset(rng, q0, self.dyn.mass_matrix(q0), self.sensing.imu_jacobian(q0), self._taua)
        sensing = self.sensing
        sensing.settle(self._qa, self._dqa)
        self.coupling.reset(self.structure.mount_freq_hz, sensing.tool_pos, sensing.tool_vel)
        q, dq = self.structure.joint_readings(self._qa, self._dqa)  # the link side's: the start's static deflection
        return sensing.read(q, dq, self._taua, rng, in_contact=False, first_contact_s=math.nan)

    # ------------------------------------------------------------------ stepping
    def step(self, twist: NDArray[np.float64] | JointDrive, rng: np.random.Generator) -> WorldStep:
        """One control step under the commanded tool twist ``[v, w]`` (base frame, m/s and rad/s).

        ``twist`` may instead be a :class:`~envs.world.drive.JointDrive` (a joint-space test bed):
        its torques replace the Cartesian controller's, the sensors read them, and PyBullet gets its
        ``link_torque`` (less the link-side friction) after its ``external`` forces are applied.

        Each of its world steps: the controller's torques at the current state, the coupling's
        exchange with the impact subsystem (near the surface), PyBullet's step, the coupling's
        correction of the arm onto the subsystem's normal motion, a contact's start of the joint
        modes, then the compiled sensing (and, where it applies, the readings) in one call.
        """
        sensing, structure, coupling = self.sensing, self.structure, self.coupling
        if self.fused and type(twist) is np.ndarray and self.controller.compiled_dynamics and coupling.fusable:
            return self._step_fused(_as_twist(twist), rng)
        if self._fused_current:  # the latest step was the fused path's: its state, as arrays of their own
            self._qa, self._dqa, self._taua = self._q, self._dq, self._tau
            self._fused_current = False
        contact = coupling.state
        compiled_read = sensing.compiled_read
        first = math.nan
        in_contact = False
        wrote = False
        packed = None
        # An array is a twist (checked first: isinstance against the ABC costs about half a microsecond).
        drive = None if type(twist) is np.ndarray or not isinstance(twist, JointDrive) else twist
        fused = False  # the controller and the friction in one compiled call (drive_torques)
        if drive is None:
            twist = _as_twist(twist)
            controller = self.controller
            if controller.compiled_dynamics:
                fused = True
                held = self._drive_of
                if self._drive is None or not (
                    held[0] is controller.q_ref and held[1] is controller.posture and held[2] is controller.d
                ):
                    self._drive_kernel()  # the controller was reset: its arrays are new
        drive_call, step_call, dof = self._drive_call.call, self._step_call.call, self.robot.dof
        jac_tool, jac_lin = sensing.jac_tool, sensing.jac_tool_lin  # views of the frames' buffer (updated in place)
        for k in range(self.n_world):
            q, dq = self._qa, self._dqa
            if fused:
                tau, tau_link = np.empty(dof), np.empty(dof)  # fresh: handed on as this step's torques
                drive_call(self._drive, jac_tool, twist, q, dq, coupling.last_normal_n, tau, tau_link)
            elif drive is None:
                tau = self.controller.torque(q, dq, twist, jac_tool)
                # Link-side friction (docs/physics.md 7.2): the link gets tau_J - tau_f(dq), the sensors read tau_J.
                tau_link = tau if self.friction is None else self._link_torque(q, dq, tau, jac_lin)
            else:
                tau = drive.torque(self.time_s, q, dq)
                drive.external(self.time_s, q, dq)
                # The compiled exchange takes float64 arrays of the hot loop's own layout.
                tau_link = np.ascontiguousarray(drive.link_torque(tau, dq), dtype=np.float64)
            ran = coupling.exchange(q, dq, tau_link, sensing.tool_pos, sensing.tool_vel, jac_lin)
            self._set_torques(tau_link)
            self._pyb_step()
            self.time_s += WORLD_DT_S
            self._taua = tau
            q, dq = self._joint_states()
            in_contact = False
            if ran:
                q, dq = coupling.follow(q, dq, sensing)
                in_contact = coupling.in_contact
            self._qa, self._dqa = q, dq
            if contact.flags[1] and not structure.joint_ringing:
                # A contact starts: the joint modes of the configuration it meets (frames at the new state).
                sensing.update_kinematics(q, dq)
                structure.start_contact(
                    self.dyn.mass_matrix(q), sensing.jac_tool[:3], contact.normal, sensing.jac_imu, joint_torque_nm=tau
                )
            if compiled_read:  # one world step per control step: the readings come from the same call
                imu_noise, joint_noise = sensing.imu.draw_noise(rng), sensing.joint_sensors.draw_noise(rng)
            else:
                imu_noise, joint_noise = self._no_imu_noise, self._no_joint_noise
            if structure.args is not self._kernel_structure:  # rebuilt at a reset or a contact's start
                self._kernel_structure = structure.args
                set_step_structure(self._kernel, structure.args)
            packed = step_call(self._kernel, q, dq, tau, k, compiled_read, imu_noise, joint_noise)
            if ran:
                sensing.forces[k * BINS_PER_STEP : (k + 1) * BINS_PER_STEP] = contact.force
                wrote = True
                if math.isnan(first):
                    above = contact.force > 0.0
                    i = int(above.argmax())  # the first bin with a force, if any
                    if above[i]:
                        first = self.time_s - WORLD_DT_S + i * BIN_DT_S
            elif sensing.forces_dirty:
                sensing.forces[k * BINS_PER_STEP : (k + 1) * BINS_PER_STEP] = 0.0
        sensing.forces_dirty = wrote  # the force buffer holds this step's subsystem output
        if compiled_read:
            return sensing.unpack(packed, in_contact, first)
        tau_link = self._taua + structure.ring_torque
        q, dq = structure.joint_readings(self._qa, self._dqa)  # as the compiled read (docs/physics.md section 7.6)
        return sensing.read(q, dq, tau_link, rng, in_contact=in_contact, first_contact_s=first)

    def _step_fused(self, twist: NDArray[np.float64], rng: np.random.Generator) -> WorldStep:
        """:meth:`step` on the default path: one compiled call per world step (``world_step``), bit for bit.

        The first world step's drive torques and exchange come from a call of their own (the twist is
        this control step's); each world step after PyBullet's is one call, which takes the next world
        step's drive and exchange too while the control step goes on. Python keeps PyBullet's calls, what
        the exchange's result asks of PyBullet and of the subsystem (:meth:`ContactCoupling.took`), the
        follow's state handed to PyBullet, and a contact's start (the joint modes from Pinocchio's
        ``M(q)``), on whose step the call is split around it.
        """
        sensing, structure, coupling = self.sensing, self.structure, self.coupling
        controller = self.controller
        held = self._drive_of
        if self._drive is None or not (
            held[0] is controller.q_ref and held[1] is controller.posture and held[2] is controller.d
        ):
            self._drive_kernel()  # the controller was reset: its arrays are new
        if self._world is None or self._world_of[0] is not self._drive or self._world_of[1] is not coupling.kernel:
            self._world = new_world_kernel(
                self._kernel, self._drive, coupling.kernel, self._state, self._joint_new, sensing.forces, self._world_io
            )
            self._world_of = (self._drive, coupling.kernel)
        state = self._state
        if not self._fused_current:  # the latest step was a reset or the separate path's
            state[0], state[1], state[2] = self._qa, self._dqa, self._taua
        world, call, io = self._world, self._world_call.call, self._world_io
        contact, tool_pos, tau_link = coupling.state, sensing.tool_pos, state[3]
        compiled_read = sensing.compiled_read
        dirty = WORLD_DIRTY if sensing.forces_dirty else 0
        first = math.nan
        in_contact = wrote = False
        packed = None
        imu_noise, joint_noise = self._no_imu_noise, self._no_joint_noise
        n_world = self.n_world
        code = self._world_pre_call.call(world, twist)
        for k in range(n_world):
            ran = coupling.took(code, tool_pos)
            starts = contact.flags[1] and not structure.joint_ringing
            self._set_torques(tau_link)
            self._pyb_step()
            self.time_s += WORLD_DT_S
            states = self._joint_states_raw()
            if compiled_read:  # one world step per control step: the readings come from the same call
                imu_noise, joint_noise = sensing.imu.draw_noise(rng), sensing.joint_sensors.draw_noise(rng)
            flags = WORLD_STATES | WORLD_FOLLOW | WORLD_SENSE | dirty
            if compiled_read:
                flags |= WORLD_READ
            if k + 1 < n_world:
                flags |= WORLD_PRE
            if starts:  # a contact starts: the joint modes of the configuration it meets (Pinocchio's M(q))
                call(world, states, twist, k, WORLD_STATES | WORLD_FOLLOW, imu_noise, joint_noise)
                self._hand_follow()
                q = state[0]
                sensing.update_kinematics(q, state[1])
                structure.start_contact(
                    self.dyn.mass_matrix(q), sensing.jac_tool[:3], contact.normal, sensing.jac_imu, state[2]
                )
                flags &= ~(WORLD_STATES | WORLD_FOLLOW)
            if structure.args is not self._kernel_structure:  # rebuilt at a reset or a contact's start
                self._kernel_structure = structure.args
                set_step_structure(self._kernel, structure.args)
            packed = call(world, states, twist, k, flags, imu_noise, joint_noise)
            if not starts and io[WORLD_IO_CORRECTED]:
                self._hand_follow()
            if k + 1 < n_world:
                code = int(io[WORLD_IO_CODE])
            in_contact = False
            if ran:
                in_contact = coupling.in_contact
                wrote = True
                if math.isnan(first) and io[WORLD_IO_FIRST_BIN] >= 0.0:
                    first = self.time_s - WORLD_DT_S + int(io[WORLD_IO_FIRST_BIN]) * BIN_DT_S
        sensing.forces_dirty = wrote  # the force buffer holds this step's subsystem output
        self._fused_current, self._fresh = True, None  # _q, _dq, _tau: copies of this step's, when asked
        if compiled_read:
            return sensing.unpack(packed, in_contact, first)
        q, dq = structure.joint_readings(self._q, self._dq)  # as the compiled read (docs/physics.md section 7.6)
        return sensing.read(q, dq, self._tau + structure.ring_torque, rng, in_contact=in_contact, first_contact_s=first)

    def _fresh_state(self) -> NDArray[np.float64]:
        """(3, n) a copy of the fused path's q, dq and torques of the latest step (one per step, made when asked)."""
        if self._fresh is None:
            self._fresh = self._state[:3].copy()
        return self._fresh

    @property
    def _q(self) -> NDArray[np.float64]:
        """The arm's joint positions at the latest step's end, rad (an array that later steps leave alone)."""
        return self._fresh_state()[0] if self._fused_current else self._qa

    @property
    def _dq(self) -> NDArray[np.float64]:
        """The arm's joint velocities at the latest step's end, rad/s (an array that later steps leave alone)."""
        return self._fresh_state()[1] if self._fused_current else self._dqa

    @property
    def _tau(self) -> NDArray[np.float64]:
        """The drive torques of the latest world step, Nm (an array that later steps leave alone)."""
        return self._fresh_state()[2] if self._fused_current else self._taua

    def _hand_follow(self) -> None:
        """PyBullet's joint state set to the follow's correction, where the latest call made one."""
        if self._world_io[WORLD_IO_CORRECTED]:
            state = self._state
            self.sim.set_joint_states("robot", self._joints, state[0], state[1])

    def _drive_kernel(self) -> None:
        """The :class:`~envs.world.step.DriveKernel` of the controller's current arrays and the friction."""
        rigid, no_acc, nle, posture, q_ref, k, d, max_error, effort, lam2, gain, dt = self.controller.compiled_state()
        if self._friction_args is None:
            phi1 = phi2 = phi3 = np.empty(0)
        else:
            phi1, phi2, phi3 = self._friction_args
        gains = np.array([lam2, gain, dt, WORLD_DT_S])
        normal = self.coupling.state.normal
        six, work = new_drive_work(self.robot.dof)
        self._drive = new_drive_kernel(
            rigid, no_acc, nle, posture, q_ref, k, d, max_error, effort, phi1, phi2, phi3, normal, gains, six, work
        )
        self._drive_of = (q_ref, posture, d)

    def _link_torque(
        self, q: NDArray[np.float64], dq: NDArray[np.float64], tau: NDArray[np.float64], jac_tool: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """``tau_J`` less the link-side friction, linearly implicit over the world step (GazFriction docs).

        The joints' acceleration without friction includes the latest step's normal contact force, so a
        pressing arm's friction is not fed the push that the surface holds.
        """
        coupling = self.coupling
        drive = tau
        if self.controller.compiled_dynamics:  # the same, in one compiled call (envs.world.step.link_side_torque)
            out = np.empty_like(tau)  # a fresh array: the caller hands it on as this step's torque
            phi1, phi2, phi3 = self._friction_args
            normal_force = coupling.last_normal_n
            rigid = self.controller.rigid_args
            link_side_torque(
                q, dq, tau, jac_tool, coupling.state.normal, normal_force, rigid, phi1, phi2, phi3, WORLD_DT_S, out
            )
            return out
        if coupling.last_normal_n > 0.0:
            drive = tau + jac_tool.T @ (coupling.state.normal * coupling.last_normal_n)
        free = self.dyn.free_acceleration(q, dq, drive)
        return self.friction.implicit_link_torque(tau, dq, free, self.dyn.mass_matrix(q), WORLD_DT_S)

    # ------------------------------------------------------------------ output and lifetime
    def render(self) -> NDArray[np.uint8]:
        """An RGB frame looking at the impact location."""
        target = self.plan.surface_point_m if self.plan is not None else np.array([0.5, 0.0, 0.3])
        return self.sim.render(target_m=target)

    def close(self) -> None:
        """Release PyBullet (idempotent)."""
        self.sim.close()

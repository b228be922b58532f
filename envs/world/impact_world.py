"""The instrumented world: a torque-controlled arm in PyBullet, one target, and what the sensors feel.

Multi-rate co-simulation (docs/design.md section 4):

* PyBullet integrates the arm at 1 kHz under the controller's torques.
* The instrumented tool-target pair is excluded from PyBullet's collision and resolved by the
  impact subsystem (``envs.physics.impact``) on 25 us bins, sub-stepped to microseconds in hard contacts;
  its impulse over each step is handed back to PyBullet as a force at the sphere centre, with
  Coulomb friction along the surface.
* The IMU feels the rigid-body specific force of its frame (PyBullet, interpolated onto the bins),
  the tool's high-rate motion in the contact, the arm's elastic-joint modes and the flange's local
  modes excited by the contact force (``envs.world.modes``), and the drives' vibration
  (``envs.physics.drive_vibration``); the sensor chain (``envs.world.sensors``) turns that into samples.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from envs.model.controller import CartesianVelocityController, ControllerSpec
from envs.model.dynamics import RobotDynamics
from envs.model.kinematics import SerialChain, _chain_fk
from envs.model.robots import RobotSpec, tool_down_rotation, urdf_path
from envs.physics.drive_vibration import DriveVibration, DriveVibrationSpec, _tones
from envs.physics.impact import ImpactSubsystem, TargetDynamics, ToolMount
from envs.physics.materials import Material, Specimen
from envs.tasks.scenario import ProtocolPlan
from envs.world.modes import ModalBank, _modal_sensor_block, elastic_joint_modes
from envs.world.sensors import G0, ImuSpec, JointSensors, JointSensorSpec, MemsChannels, _fused_block, _joint_readings
from envs.world.sim import Simulation

__all__ = [
    "BIN_DT_S",
    "EE_SPEED_RANGE_MPS",
    "WORLD_DT_S",
    "ImpactWorld",
    "StructureSpec",
    "SurfaceFootprint",
    "WorldStep",
]

WORLD_DT_S = 1e-3  # PyBullet step (docs/design.md section 4: 1 kHz)
BIN_DT_S = 25e-6  # fine grid of the impact subsystem and the sensor input, 40 kHz
_BINS = round(WORLD_DT_S / BIN_DT_S)
_GRAVITY = np.array([0.0, 0.0, -9.81])
_EYE3 = np.eye(3)
EE_SPEED_RANGE_MPS = 5.0  # the reported tool speed saturates here (far above any protocol speed)
_AWAY_M = -1.0  # the indentation reported where the surface is not there (the subsystem's "far away")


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


@dataclass(frozen=True, kw_only=True)
class StructureSpec:
    """Structural dynamics seen by the sensors.

    Attributes:
        joint_damping_ratio: damping ratio of the elastic-joint modes [R].
        joint_modes_max_hz: elastic-joint modes above this are dropped (beyond the joint model) [R].
        mount_freq_hz: the tool's mount mode against the arm (the tool's mass comes from the URDF) [R].
        mount_damping_ratio: damping ratio of that mode [R].
        local_freqs_hz: flange/tool local modes felt by the IMU (docs/physics.md section 3: several 100 Hz-kHz) [R].
        local_modal_mass_kg: modal mass of each local mode (larger: weaker) [R].
        local_damping_ratio: damping ratio of the local modes [R].
        frequency_spread: per-episode relative spread of every structural frequency.
    """

    joint_damping_ratio: float = 0.05
    joint_modes_max_hz: float = 400.0
    mount_freq_hz: float = 500.0
    mount_damping_ratio: float = 0.04
    local_freqs_hz: tuple[float, ...] = (1150.0, 2350.0)
    local_modal_mass_kg: tuple[float, ...] = (2.0, 4.0)
    local_damping_ratio: float = 0.02
    frequency_spread: float = 0.05


@dataclass(slots=True)
class WorldStep:
    """What one control step produced (true values are ground truth; the rest is measured)."""

    imu_acc: NDArray[np.float64]
    imu_gyro: NDArray[np.float64]
    joint_pos: NDArray[np.float64]
    joint_vel: NDArray[np.float64]
    joint_torque: NDArray[np.float64]
    ee_pos: NDArray[np.float64]
    ee_vel: NDArray[np.float64]
    contact_force_n: NDArray[np.float64]
    in_contact: bool
    first_contact_s: float  # time of the first force in this step, NaN if none
    peak_force_n: float = 0.0  # largest contact force of the step on the 25 us grid (the samples are 100 us means)


class ImpactWorld:
    """One arm with its tool and sensors, and at most one instrumented target.

    Args:
        robot: the robot spec.
        control_dt_s: control period (a whole number of 1 ms world steps).
        render_mode: None, "human" or "rgb_array".
        imu: the flange IMU spec.
        joint_sensors: the joint sensor spec.
        structure: structural dynamics (drive vibration takes the robot's gear ratio).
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
        self.structure = structure or StructureSpec()
        urdf_text, urdf_file = urdf_path(robot)
        self.dyn = RobotDynamics(urdf_text, robot.joint_names, ("tool_sphere", "imu_link"))
        self.chain = SerialChain(urdf_text, robot.joint_names, ("imu_link", "tool_sphere"))
        self._frame_pos = np.zeros((2, 3))
        self._frame_rot = np.zeros((2, 3, 3))
        self._frame_jac = np.zeros((2, 6, robot.dof))
        # Views: the IMU frame (index 0) and the sphere centre (index 1).
        self._imu_pos, self._imu_rot, self._jac_imu = self._frame_pos[0], self._frame_rot[0], self._frame_jac[0]
        self._tool_pos, self._jac_tool = self._frame_pos[1], self._frame_jac[1]
        self._tool_vel = np.zeros(3)
        self.sim = Simulation(dt_s=WORLD_DT_S, render_mode=render_mode)
        self.sim.load_plane()
        self.sim.load_robot("robot", urdf_file)
        self._joints = self.sim.joint_indices("robot", robot.joint_names)
        self._set_torques, self._pyb_step, self._joint_states = self.sim.joint_io("robot", self._joints)
        self._sphere_link = self.sim.link_index("robot", "tool_sphere")
        self.controller = CartesianVelocityController(
            self.dyn,
            ControllerSpec(stiffness_nm_per_rad=robot.stiffness_nm_per_rad, effort_limits_nm=robot.effort_limits_nm),
            frame="tool_sphere",
            dt_s=WORLD_DT_S,
        )
        self.tool_mass_kg = robot.tool.sphere_mass_kg + robot.tool.imu_mass_kg
        spec = self.imu_spec
        acc_fs, gyro_fs = spec.accel_range_g * G0, math.radians(spec.gyro_range_dps)
        self.imu = MemsChannels(
            bin_dt_s=BIN_DT_S,
            sample_rate_hz=spec.sample_rate_hz,
            aaf_cutoff_hz=spec.aaf_cutoff_hz,
            full_scale=np.array([acc_fs] * 3 + [gyro_fs] * 3),
            lsb=np.array([spec.accel_lsb_mps2] * 3 + [spec.gyro_lsb_radps] * 3),
            noise_density=spec.noise_scale
            * np.array(
                [spec.accel_noise_density_ug_per_sqrt_hz * 1e-6 * G0] * 3
                + [math.radians(spec.gyro_noise_density_mdps_per_sqrt_hz * 1e-3)] * 3
            ),
            block_bins=_BINS,
        )
        self.joint_sensor_spec = joint_sensors or JointSensorSpec()
        self.joint_sensors = JointSensors(self.joint_sensor_spec, robot.dof)
        self.drive = DriveVibration(
            DriveVibrationSpec(gear_ratio=robot.gear_ratio), robot.dof, bin_dt_s=BIN_DT_S, block_bins=_BINS
        )
        self._extra_noise = np.zeros(6)
        self._imu_true = np.zeros((_BINS * self.n_world, 6))
        self._samples_per_block = round(self.imu_spec.sample_rate_hz * WORLD_DT_S) if self.imu.fixed_picks else 0
        self._fused = self.n_world == 1 and self.imu.fixed_picks  # the compiled 1 kHz path applies
        k, dof = 3 * self._samples_per_block, robot.dof
        bounds = np.cumsum([0, k, k, dof, dof, dof, 3, 3])  # acc | gyro | q | dq | tau | ee_pos | ee_vel
        self._packed_slices = tuple(slice(int(a), int(b)) for a, b in itertools.pairwise(bounds))
        self._forces = np.zeros(_BINS * self.n_world)
        self.material: Material | None = None
        self.plan: ProtocolPlan | None = None
        self.impact: ImpactSubsystem | None = None
        self._target_bodies: list[str] = []
        self.footprint: SurfaceFootprint | None = None
        self._target_enabled = True
        self._gated = False  # a footprint or a disabled target: _indentation checks where the surface is
        self._beneath = False  # the tool went past the surface's plane where the surface is not
        self._freq_scale = 1.0
        self._mount_freq = self.structure.mount_freq_hz
        self.time_s = 0.0

    # ------------------------------------------------------------------ set-up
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
        if footprint is not None and not np.allclose(plan.normal, (0.0, 0.0, 1.0)):
            raise ValueError(f"a footprint needs a horizontal surface (normal +z), got normal {plan.normal.tolist()}")
        self.footprint = footprint
        self._target_enabled = True
        self._gated = footprint is not None
        self._beneath = False
        self.plan = plan
        self._surface = (
            tuple(plan.normal.tolist()),
            tuple(plan.surface_point_m.tolist()),
            self.robot.tool.sphere_radius_m,
        )
        self._surface_normal = np.array(plan.normal, dtype=float)
        self.material = specimen.material if specimen else None
        self.impact = None
        if specimen is None:
            return
        if target_parts is None:
            self._show_target(specimen.material, plan.surface_point_m)
            target_parts = tuple((name, None) for name in self._target_bodies)
        for body, link in target_parts:
            self.sim.disable_collision("robot", "tool_sphere", body, link)
        target = TargetDynamics.for_specimen(specimen)
        self.impact = ImpactSubsystem(
            contact=specimen.contact,
            target=target,
            mount=ToolMount(
                tool_mass_kg=self.tool_mass_kg,
                mount_freq_hz=self._mount_freq,
                mount_damping_ratio=self.structure.mount_damping_ratio,
            ),
            bin_dt_s=BIN_DT_S,
        )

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
        return self._target_enabled

    def set_target_enabled(self, enabled: bool) -> None:
        """Make the instrumented surface appear or vanish at run time (a lid swung open).

        A vanished surface is felt nowhere; a contact in progress ends at once (the surface is gone).
        A surface that appears while the tool is past its plane is felt once the tool has come back
        above it, never by a tool already beneath.
        """
        enabled = bool(enabled)
        if enabled == self._target_enabled:
            return
        self._target_enabled = enabled
        self._gated = self.footprint is not None or not enabled
        if not enabled and self.impact is not None and self.impact.state.in_contact:
            self.impact.reset(s_arm_m=_AWAY_M)
            self._last_normal_n = 0.0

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
        """Put the arm at rest at ``q0`` and every dynamic state at rest; return the first readings."""
        spread = self.structure.frequency_spread
        self._freq_scale = float(np.exp(rng.uniform(-spread, spread)))
        self._mount_freq = self.structure.mount_freq_hz * self._freq_scale
        if self.impact is not None:
            self.impact.mount = ToolMount(
                tool_mass_kg=self.tool_mass_kg,
                mount_freq_hz=self._mount_freq,
                mount_damping_ratio=self.structure.mount_damping_ratio,
            )
        self.sim.reset_joints("robot", self._joints, q0)
        self.controller.reset(q0)
        self.joint_sensors.reset(rng)
        self.drive.reset(rng)
        self.time_s = 0.0
        self._q, self._dq = self.sim.joint_states("robot", self._joints)
        self._tau = self.dyn.gravity(self._q)
        self._joint_modes: ModalBank | None = None
        d = rng.standard_normal((len(self.structure.local_freqs_hz), 3))
        self._local_dirs = d / np.linalg.norm(d, axis=1, keepdims=True)
        self._local_dirs_t = np.ascontiguousarray(self._local_dirs.T)
        self._local_modes = ModalBank(
            np.array(self.structure.local_freqs_hz) * self._freq_scale,
            self.structure.local_damping_ratio,
            bin_dt_s=BIN_DT_S,
        )
        self._no_force = np.zeros(_BINS)
        self._no_friction = np.zeros(3)
        self._friction_dir, self._friction_jt = np.zeros(3), np.zeros(self.robot.dof)  # _tangential's outputs
        self._no_rate = np.zeros((3, len(self.structure.local_freqs_hz)))
        dof = self.robot.dof
        self._idle_ring_args = (
            np.zeros((1, 2, 2)),
            np.zeros((1, 2)),
            np.zeros((1, 2)),
            np.zeros(1),
            np.zeros((3, 1)),
            np.zeros((3, 1)),
            np.zeros((dof, 1)),
        )
        self._local_gain = 1.0 / np.array(self.structure.local_modal_mass_kg)
        self._local_active = False
        self._ring_torque = np.zeros(self.robot.dof)
        self._ring_out = np.zeros(dof)  # _ring_and_read's outputs besides the readings
        self._added_out = np.zeros(2)
        # Kinematic state: IMU velocity before the step (in place), the last bin's IMU input.
        self._update_kinematics()
        self._imu_vel_before = self._jac_imu[:3] @ self._dq
        self._imu_prev = np.concatenate(((-_GRAVITY) @ self._imu_rot, np.zeros(3)))
        ch, dv = self.chain, self.drive
        self._rigid_args = (
            ch.pre,
            ch.axes,
            ch.tails,
            ch.parents,
            self._frame_pos,
            self._frame_rot,
            self._frame_jac,
            dv.phase,
            dv.freq_per_radps,
            dv.amp_per_radps,
            dv.directions,
            WORLD_DT_S,
            self._imu_vel_before,
            self._imu_prev,
        )
        self.imu.reset(initial=self._imu_prev)
        self._beneath = False
        if self.impact is not None:
            self.impact.reset(s_arm_m=self._indentation()[0])
        self._imu_true[:] = self._imu_prev
        self._forces[:] = 0.0
        self._forces_dirty = False
        self._last_normal_n = 0.0
        return self._readings(False, math.nan, rng)

    # ------------------------------------------------------------------ stepping
    def _update_kinematics(self) -> None:
        """Frames and Jacobians at the current joint state (compiled chain on the same URDF)."""
        ch = self.chain
        _chain_fk(self._q, ch.pre, ch.axes, ch.tails, ch.parents, self._frame_pos, self._frame_rot, self._frame_jac)
        self._tool_vel = self._jac_tool[:3] @ self._dq

    def _indentation(self) -> tuple[float, float]:
        """Indentation of the undeformed surface (m, > 0 in contact) and its rate, on the normal.

        Where the surface is not there (outside its footprint, disabled, or the tool beneath its
        plane) and no contact is in progress, the tool is reported far away (-1 m, at rest).
        """
        (nx, ny, nz), (cx, cy, cz), radius = self._surface
        px, py, pz = self._tool_pos.tolist()
        vx, vy, vz = self._tool_vel.tolist()
        s = radius - (nx * (px - cx) + ny * (py - cy) + nz * (pz - cz))
        if self._gated and not self._surface_there(px, py, s):
            return _AWAY_M, 0.0
        return s, -(nx * vx + ny * vy + nz * vz)

    def _surface_there(self, px: float, py: float, s: float) -> bool:
        """Whether the tool at (px, py) with indentation ``s`` can meet the surface; tracks "beneath"."""
        if self.impact is not None and self.impact.state.in_contact:
            return True
        over = self._target_enabled and (self.footprint is None or self.footprint.meets(px, py, self._surface[2]))
        if s <= 0.0:
            self._beneath = False  # above the plane
        elif not over:
            self._beneath = True  # past the plane where the surface is not: it stays unfelt until back above
        return over and not self._beneath

    def step(self, twist: NDArray[np.float64], rng: np.random.Generator) -> WorldStep:
        """One control step under the commanded tool twist ``[v, w]`` (base frame, m/s and rad/s)."""
        if self._fused:  # one world step per control step (the 1 kHz fast path)
            f_bins, in_contact, packed = self._world_step(twist, self._imu_true, rng)
            first = math.nan
            if f_bins is not None:
                self._forces[:] = f_bins
                self._forces_dirty = True
                above = f_bins > 0.0
                k = int(above.argmax())  # the first bin with a force, if any
                if above[k]:
                    first = self.time_s - WORLD_DT_S + k * BIN_DT_S
                return self._readings(in_contact, first, rng)
            if self._forces_dirty:
                self._forces[:] = 0.0
                self._forces_dirty = False
            return self._unpack(packed, in_contact, first)
        in_contact = False
        first = math.nan
        wrote = False
        packed = None
        for k in range(self.n_world):
            sl = slice(k * _BINS, (k + 1) * _BINS)
            f_bins, in_contact, packed = self._world_step(twist, self._imu_true[sl], rng if self._fused else None)
            if f_bins is not None:
                self._forces[sl] = f_bins
                wrote = True
                hit = np.flatnonzero(f_bins > 0.0)
                if hit.size and math.isnan(first):
                    first = self.time_s - WORLD_DT_S + hit[0] * BIN_DT_S
            elif self._forces_dirty:
                self._forces[sl] = 0.0
        self._forces_dirty = wrote  # the force buffer holds this step's subsystem output
        if packed is not None:
            return self._unpack(packed, in_contact, first)
        return self._readings(in_contact, first, rng)

    def _world_step(
        self, twist: NDArray[np.float64], imu_out: NDArray[np.float64], rng: np.random.Generator | None
    ) -> tuple[NDArray[np.float64] | None, bool, NDArray[np.float32] | None]:
        """One 1 ms world step; writes the IMU's true input on this step's bins into ``imu_out``.

        With ``rng`` given and nothing but rigid-body motion to sense (no contact, no ringing), the
        readings are taken in the same compiled call and returned packed (the 1 kHz fast path).
        """
        q, dq = self._q, self._dq
        tau = self.controller.torque(q, dq, twist, self._jac_tool)
        f_bins = acc_bins = None
        in_contact = False
        jac_tool = self._jac_tool[:3]
        if self.impact is not None:
            s, v = self._indentation()
            impact = self.impact
            if not (s > -0.01 or impact.state.in_contact or not impact.tool_quiescent()):  # the tool is away
                if not impact.target_quiescent():
                    impact.relax_target(_BINS)  # only the surrogate settles
            else:
                n = self.plan.normal
                # Reflected mass along the normal and the free acceleration along it (ABA, no contact).
                ddq_free = self.dyn.free_acceleration(q, dq, tau)
                drift = self.dyn.drift_acceleration(q, dq, "tool_sphere")
                jn = n @ jac_tool
                m_inv_jn = self.dyn.solve_mass(q, jn)  # factorises M(q); _friction reuses it
                reflected = 1.0 / float(jn @ m_inv_jn)
                friction = self._friction(n, jac_tool, ddq_free + m_inv_jn * self._last_normal_n, drift)
                # The friction is applied in this step, so its pull on the normal motion through the
                # arm's coupled dynamics belongs in the subsystem's free acceleration too.
                free_acc = _normal_free_acc(jn, ddq_free, m_inv_jn, jac_tool, friction, n, drift)
                out = self.impact.step(
                    n_bins=_BINS, s_arm_m=s, v_arm_mps=v, reflected_mass_kg=reflected, free_acc_mps2=free_acc
                )
                f_bins, acc_bins, in_contact = out.force_n, out.tool_acc_mps2, out.in_contact
                self._last_normal_n = out.impulse_ns / WORLD_DT_S
                if out.impulse_ns > 0.0 or friction.any():
                    self.sim.apply_force("robot", self._sphere_link, self._last_normal_n * n + friction, self._tool_pos)
        self._set_torques(tau)
        self._pyb_step()
        self.time_s += WORLD_DT_S
        self._tau = tau
        self._q, self._dq = q, dq = self._joint_states()
        if f_bins is not None and (in_contact or out.impulse_ns > 0.0):
            self._q, self._dq = q, dq = self._follow_subsystem(q, dq)
        if rng is not None and f_bins is None:  # no contact: sense (modes still ringing or not) and read
            return None, False, self._ring_and_read(q, dq, tau, imu_out, rng)
        # Kinematics at the new state and the rigid-body IMU input on the bins, in one compiled call.
        _sense_rigid(q, dq, *self._rigid_args, imu_out, self._tool_vel)
        if f_bins is not None:
            # The tool's own high-rate motion in the contact; PyBullet already has its step mean.
            _add_axis_motion(acc_bins, self._surface_normal, self._imu_rot, imu_out)
        if f_bins is not None or self._joint_modes is not None or self._local_active:
            self._structural(f_bins, jac_tool, self._imu_rot, imu_out)
        return f_bins, in_contact, None

    def _friction(
        self,
        n: NDArray[np.float64],
        jac_tool: NDArray[np.float64],
        ddq: NDArray[np.float64],
        drift: NDArray[np.float64],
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
        limit = self.material.friction * self._last_normal_n
        if limit <= 0.0:
            return self._no_friction
        direction, jt = self._friction_dir, self._friction_jt
        speed = _tangential(self._tool_vel, jac_tool @ ddq + drift, n, jac_tool, WORLD_DT_S, direction, jt)
        if speed < 1e-12:
            return self._no_friction
        tangential_mass = 1.0 / float(jt @ self.dyn.solve_mass_again(jt))
        return -min(limit, tangential_mass * speed / WORLD_DT_S) * direction

    def _follow_subsystem(
        self, q: NDArray[np.float64], dq: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Move the world's arm onto the impact subsystem's centre of mass along the contact normal.

        PyBullet feels a contact only as the step's mean force, so in a stiff contact its arm ends a
        step tens of micrometres off the trajectory the sub-stepped subsystem resolved (a metal
        indentation is a few micrometres). The subsystem is the authority on the normal: the world's
        joint state is corrected by the mass-weighted least change that puts the tool at the
        subsystem's position and normal velocity (an impulse, for the velocity).
        """
        ch = self.chain
        _chain_fk(q, ch.pre, ch.axes, ch.tails, ch.parents, self._frame_pos, self._frame_rot, self._frame_jac)
        self._tool_vel = self._jac_tool[:3] @ dq
        s_world, v_world = self._indentation()
        st = self.impact.state
        s_cm, v_cm = self.impact.centre_of_mass()
        ds, dv = s_cm - s_world, v_cm - v_world
        # Correct only what matters to the contact: 2 % of the indentation, or 1 mm/s (5 %) of speed; a
        # smaller velocity difference shows up as a position difference on a later step.
        if abs(ds) < 1e-7 + 0.02 * abs(st.s_arm + st.u - st.w_face) and abs(dv) < 1e-3 + 0.05 * abs(st.v_arm):
            return q, dq
        # s grows along -n: the tool must move by -ds along n, its normal velocity by -dv.
        jn = self._surface_normal @ self._jac_tool[:3]
        w = self.dyn.solve_mass(q, jn)
        scale = 1.0 / float(jn @ w)
        q_new, dq_new = q - w * (ds * scale), dq - w * (dv * scale)
        self.sim.set_joint_states("robot", self._joints, q_new, dq_new)
        return q_new, dq_new

    def _structural(
        self,
        f_bins: NDArray[np.float64] | None,
        jac_tool: NDArray[np.float64] | None,
        rot: NDArray[np.float64],
        imu_out: NDArray[np.float64],
    ) -> None:
        """Add the elastic-joint and local modes' motion to the IMU input ``imu_out`` (sensor frame).

        A bank starts with a contact and stops once no force drives it and what it adds to the
        sensor is below 1e-4 m/s^2 (about 1/300 of the accelerometer's noise).
        """
        hit = f_bins is not None and bool(f_bins.any())
        force = self._no_force if f_bins is None else f_bins
        bank = self._joint_modes
        if hit and bank is None:
            # A contact starts: the modes of this configuration (modal paper, eqs. 5-7).
            freqs, phi = elastic_joint_modes(
                self.dyn.mass_matrix(self._q), np.asarray(self.robot.joint_elasticity_nm_per_rad)
            )
            keep = freqs < self.structure.joint_modes_max_hz
            self._phi = np.ascontiguousarray(phi[:, keep])  # C order: one compiled signature for the kernels
            bank = self._joint_modes = ModalBank(
                freqs[keep] * self._freq_scale, self.structure.joint_damping_ratio, bin_dt_s=BIN_DT_S
            )
            self._modal_in = self._phi.T @ (jac_tool.T @ self.plan.normal)  # modal force per newton of contact
            self._modal_lin = self._jac_imu[:3] @ self._phi  # (3, m), world
            self._modal_ang = self._jac_imu[3:] @ self._phi
            self._modal_tau = np.ascontiguousarray(
                np.asarray(self.robot.joint_elasticity_nm_per_rad)[:, None] * self._phi
            )
        if bank is not None:
            added = bank.step_into_sensor(force, self._modal_in, self._modal_lin, self._modal_ang, rot, imu_out)
            # Link-side torque sensors feel the transmission's ringing, not its static share.
            self._ring_torque = self._modal_tau @ (bank.state[:, 0] - self._modal_in * force[-1] / bank.omega2)
            if not hit and added < 1e-4:
                self._joint_modes = None
                self._ring_torque = np.zeros(self.robot.dof)
        if hit or self._local_active:
            # Local modes act along fixed directions of the sensor frame: identity rotation.
            added = self._local_modes.step_into_sensor(
                force, self._local_gain, self._local_dirs_t, self._no_rate, _EYE3, imu_out
            )
            self._local_active = hit or added >= 1e-4

    def _ring_and_read(
        self,
        q: NDArray[np.float64],
        dq: NDArray[np.float64],
        tau: NDArray[np.float64],
        imu_out: NDArray[np.float64],
        rng: np.random.Generator,
    ) -> NDArray[np.float32]:
        """The fast path without contact: rigid motion, any modes still ringing, and the readings."""
        joint, local = self._joint_modes, self._local_modes
        active = joint is not None
        if active:
            ring_args = (
                joint._ad,
                joint._bd,
                joint.state,
                self._modal_in,
                self._modal_lin,
                self._modal_ang,
                self._modal_tau,
            )
        else:
            ring_args = self._idle_ring_args
        ring, added = self._ring_out, self._added_out
        packed = _ring_and_read(
            q,
            dq,
            tau,
            *self._rigid_args,
            imu_out,
            self._tool_vel,
            *ring_args,
            active,
            local._ad,
            local._bd,
            local.state,
            self._local_gain,
            self._local_dirs_t,
            self._local_active,
            *self.imu.compiled_args(rng),
            self.drive.spec.broadband_mps2_per_radps,
            *self.joint_sensors.compiled_args(rng),
            self._tool_pos,
            ring,
            added,
        )
        if active:
            self._ring_torque = ring
            if added[0] < 1e-4:
                self._joint_modes = None
                self._ring_torque = np.zeros(self.robot.dof)
        self._local_active = self._local_active and added[1] >= 1e-4
        return packed

    def _readings(self, in_contact: bool, first: float, rng: np.random.Generator) -> WorldStep:
        """Sensor readings of the step just taken, from the IMU input and forces on its bins."""
        tau_link = self._tau + self._ring_torque if self._joint_modes is not None else self._tau
        if self._fused:
            packed = _fast_readings(
                self._imu_true,
                *self.imu.compiled_args(rng),
                self.drive.spec.broadband_mps2_per_radps,
                self._q,
                self._dq,
                tau_link,
                *self.joint_sensors.compiled_args(rng),
                self._tool_pos,
                self._tool_vel,
            )
            return self._unpack(packed, in_contact, first)
        # Any rate, any number of world steps per control step.
        extra = self._extra_noise
        extra[:3] = self.drive.broadband_rms(self._dq)  # isotropic white: the same in the sensor frame
        samples = np.vstack(
            [self.imu.process(self._imu_true[k * _BINS : (k + 1) * _BINS], rng, extra) for k in range(self.n_world)]
        ).astype(np.float32)
        acc, gyro = samples[:, :3], samples[:, 3:]
        q_m, dq_m, tau_m = (x.astype(np.float32) for x in self.joint_sensors.measure(self._q, self._dq, tau_link, rng))
        ee_pos = self._tool_pos.astype(np.float32)
        ee_vel = np.clip(self._tool_vel, -EE_SPEED_RANGE_MPS, EE_SPEED_RANGE_MPS).astype(np.float32)
        n_samples = samples.shape[0]
        touched = self._forces_dirty
        return WorldStep(
            imu_acc=acc,
            imu_gyro=gyro,
            joint_pos=q_m,
            joint_vel=dq_m,
            joint_torque=tau_m,
            ee_pos=ee_pos,
            ee_vel=ee_vel,
            contact_force_n=_resample(self._forces, n_samples) if touched else np.zeros(n_samples),
            in_contact=in_contact,
            first_contact_s=first,
            peak_force_n=float(self._forces.max()) if touched else 0.0,
        )

    def _unpack(self, packed: NDArray[np.float32], in_contact: bool, first: float) -> WorldStep:
        """The readings as views of one float32 buffer per step (so no step aliases another's)."""
        n = self._samples_per_block
        acc_sl, gyro_sl, q_sl, dq_sl, tau_sl, pos_sl, vel_sl = self._packed_slices
        acc = packed[acc_sl].reshape(n, 3)
        if self._forces_dirty:
            force = np.empty(n, np.float32)
            peak = _force_samples(self._forces, force) if self._forces.size % n == 0 else math.nan
            if math.isnan(peak):
                force[:], peak = _resample(self._forces, n), float(self._forces.max())
        else:
            force, peak = np.zeros(n, np.float32), 0.0
        return WorldStep(
            acc,
            packed[gyro_sl].reshape(n, 3),
            packed[q_sl],
            packed[dq_sl],
            packed[tau_sl],
            packed[pos_sl],
            packed[vel_sl],
            force,
            in_contact,
            first,
            peak,
        )

    # ------------------------------------------------------------------ output and lifetime
    def render(self) -> NDArray[np.uint8]:
        """An RGB frame looking at the impact location."""
        target = self.plan.surface_point_m if self.plan is not None else np.array([0.5, 0.0, 0.3])
        return self.sim.render(target_m=target)

    def close(self) -> None:
        """Release PyBullet (idempotent)."""
        self.sim.close()


def _resample(forces: NDArray[np.float64], count: int) -> NDArray[np.float64]:
    """Bin forces averaged onto ``count`` equal sample intervals (the IMU's samples of this step)."""
    if count == 0:
        return np.empty(0)
    if forces.size % count == 0:
        return forces.reshape(count, -1).mean(axis=1)
    edges = np.linspace(0, forces.size, count + 1).round().astype(int)
    return np.add.reduceat(forces, edges[:-1]) / np.diff(edges)


@njit(cache=True)
def _tangential(tool_vel, a_tool, n, jac, dt, direction, jt):  # pragma: no cover - compiled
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
def _normal_free_acc(jn, ddq_free, m_inv_jn, jac, friction, n, drift):  # pragma: no cover - compiled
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


@njit(cache=True)
def _force_samples(forces, out):  # pragma: no cover - compiled
    """:func:`_resample` for whole bins per sample, as float32 into ``out``; returns the largest bin force.

    Each sample is the bins' sum in order, divided by their count, as ``numpy``'s mean of a short
    contiguous row computes it (bit for bit); NaN (and ``out`` unwritten) if a force is NaN.
    """
    per = forces.size // out.size
    peak = forces[0]
    for r in range(out.size):
        s = 0.0
        for j in range(r * per, (r + 1) * per):
            x = forces[j]
            if np.isnan(x):
                return math.nan
            s += x
            peak = max(peak, x)
        out[r] = np.float32(s / per)
    return peak


@njit(cache=True)
def _sense_rigid(
    q,
    dq,
    pre,
    axes,
    tails,
    parents,
    frame_pos,
    frame_rot,
    frame_jac,
    tone_phase,
    tone_freq,
    tone_amp,
    tone_dirs,
    dt,
    vel_before,
    prev,
    out,
    tool_vel,
):  # pragma: no cover - compiled
    """Kinematics at ``(q, dq)`` and the rigid-body IMU input on the bins, sensor frame.

    Frame 0 is the IMU, frame 1 the sphere centre. The step's end values are the mean acceleration
    over the step (velocity difference, world) plus the drive tones minus gravity, and the angular
    rate, rotated into the sensor frame; the bins ramp linearly from ``prev`` (the last step's end)
    to them. ``vel_before``, ``prev``, the tone phases and ``tool_vel`` are updated in place.
    """
    _chain_fk(q, pre, axes, tails, parents, frame_pos, frame_rot, frame_jac)
    tones = np.empty(3)
    _tones(tone_phase, tone_freq, tone_amp, tone_dirs, dq, dt, tones)
    twist = frame_jac[0] @ dq
    tool_vel[:] = frame_jac[1, :3] @ dq
    rot = frame_rot[0]
    acc = np.empty(3)
    for i in range(3):
        acc[i] = (twist[i] - vel_before[i]) / dt + tones[i]
        vel_before[i] = twist[i]
    acc[2] += 9.81
    end = np.empty(6)
    for c in range(3):
        end[c] = acc[0] * rot[0, c] + acc[1] * rot[1, c] + acc[2] * rot[2, c]
        end[3 + c] = twist[3] * rot[0, c] + twist[4] * rot[1, c] + twist[5] * rot[2, c]
    n = out.shape[0]
    for k in range(n):
        w = (k + 1.0) / n
        for c in range(6):
            out[k, c] = prev[c] + (end[c] - prev[c]) * w
    prev[:] = end


@njit(cache=True)
def _fast_readings(
    imu_true,
    fused,
    state,
    noise,
    noise_sigma,
    full_scale,
    lsb,
    broadband_per_radps,
    q,
    dq,
    tau,
    bias,
    jnoise,
    resolution,
    vel_noise,
    torque_noise,
    vel_range,
    torque_range,
    tool_pos,
    tool_vel,
):  # pragma: no cover - compiled
    """One block of IMU samples and the joint readings, as float32, in one call (the 1 kHz fast path).

    The drives' broadband vibration is white and isotropic, so it joins the accelerometer noise in
    the sensor frame, with an RMS proportional to the summed joint speed.
    """
    extra = np.zeros(6)
    extra[:3] = broadband_per_radps * np.abs(dq).sum()
    n_out = fused.shape[0] - 2
    samples = np.empty((n_out, 6))
    _fused_block(fused, state, imu_true, noise, noise_sigma, extra, full_scale, lsb, samples)
    joints = np.empty((3, q.size))
    _joint_readings(q, dq, tau, bias, jnoise, resolution, vel_noise, torque_noise, vel_range, torque_range, joints)
    return _pack(samples, joints, tool_pos, tool_vel)


@njit(cache=True)
def _pack(samples, joints, tool_pos, tool_vel):  # pragma: no cover - compiled
    """acc | gyro | q | dq | tau | ee_pos | ee_vel as one float32 buffer."""
    n_out = samples.shape[0]
    dof = joints.shape[1]
    out = np.empty(n_out * 6 + 3 * dof + 6, np.float32)
    for r in range(n_out):
        for c in range(3):
            out[r * 3 + c] = samples[r, c]
            out[n_out * 3 + r * 3 + c] = samples[r, 3 + c]
    j = n_out * 6
    for row in range(3):
        for i in range(dof):
            out[j + row * dof + i] = joints[row, i]
    j += 3 * dof
    for c in range(3):
        out[j + c] = tool_pos[c]
        out[j + 3 + c] = min(max(tool_vel[c], -EE_SPEED_RANGE_MPS), EE_SPEED_RANGE_MPS)
    return out


@njit(cache=True)
def _add_axis_motion(acc_bins, normal, rot, out):  # pragma: no cover - compiled
    """Add the tool's high-rate motion along the approach axis (its deviation from the step mean).

    ``acc_bins`` is the tool's acceleration into the surface (along ``-normal``) per bin; PyBullet
    already carries its mean over the step, so only the deviation is added, in the sensor frame.
    """
    mean = acc_bins.mean()
    n_s = rot.T @ normal
    for k in range(acc_bins.size):
        d = acc_bins[k] - mean
        for c in range(3):
            out[k, c] -= d * n_s[c]


@njit(cache=True)
def _ring_and_read(
    q,
    dq,
    tau,
    pre,
    axes,
    tails,
    parents,
    frame_pos,
    frame_rot,
    frame_jac,
    tone_phase,
    tone_freq,
    tone_amp,
    tone_dirs,
    dt,
    vel_before,
    prev,
    imu_true,
    tool_vel,
    j_ad,
    j_bd,
    j_state,
    j_gain,
    j_lin,
    j_ang,
    j_tau,
    joint_active,
    l_ad,
    l_bd,
    l_state,
    l_gain,
    l_dirs,
    local_active,
    fused,
    state,
    noise,
    noise_sigma,
    full_scale,
    lsb,
    broadband_per_radps,
    bias,
    jnoise,
    resolution,
    vel_noise,
    torque_noise,
    vel_range,
    torque_range,
    tool_pos,
    ring,
    added,
):  # pragma: no cover - compiled
    """Free motion: rigid input, the modes still ringing (no force), the readings; in one call.

    Returns the packed readings; writes the joint ringing torque into ``ring`` (zeros when the joint
    bank is idle) and the largest acceleration each bank added into ``added`` (joint, local).
    """
    _sense_rigid(
        q,
        dq,
        pre,
        axes,
        tails,
        parents,
        frame_pos,
        frame_rot,
        frame_jac,
        tone_phase,
        tone_freq,
        tone_amp,
        tone_dirs,
        dt,
        vel_before,
        prev,
        imu_true,
        tool_vel,
    )
    no_force = np.zeros(imu_true.shape[0])
    rot = frame_rot[0]
    ring[:] = 0.0
    added[:] = 0.0
    if joint_active:
        added[0] = _modal_sensor_block(
            j_ad, j_bd, j_state, no_force, j_gain, dt / imu_true.shape[0], j_lin, j_ang, rot, imu_true
        )
        ring[:] = j_tau @ np.ascontiguousarray(j_state[:, 0])
    if local_active:
        added[1] = _modal_sensor_block(
            l_ad,
            l_bd,
            l_state,
            no_force,
            l_gain,
            dt / imu_true.shape[0],
            l_dirs,
            np.zeros_like(l_dirs),
            np.eye(3),
            imu_true,
        )
    packed = _fast_readings(
        imu_true,
        fused,
        state,
        noise,
        noise_sigma,
        full_scale,
        lsb,
        broadband_per_radps,
        q,
        dq,
        tau + ring,
        bias,
        jnoise,
        resolution,
        vel_noise,
        torque_noise,
        vel_range,
        torque_range,
        tool_pos,
        tool_vel,
    )
    return packed

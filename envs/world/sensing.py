"""Sensing: what the flange IMU and the joint sensors feel in a world step, and what they read.

The IMU feels the rigid-body specific force of its frame (the forward kinematics at the step's end,
the step's mean acceleration from the velocity difference, ramped linearly over the 25 us bins), the
drives' tones (``envs.physics.drive_vibration``), the tool's high-rate motion along the approach
axis in a contact, and whatever the structural modes add (``envs.world.structure``). The sensor
chains (``envs.world.sensors``) turn that input into samples; the joint sensors read the link side.

:class:`Sensing` owns that state: the frames and Jacobians at the arm's state (:class:`Frames`), the
IMU's rigid input between steps (:class:`RigidInput`), the sensors, the IMU's true input on the bins
of a control step and the contact force on them. :class:`SensingState` is the layout of what the
compiled kernels take (``Sensing.args``, plain tuples); it is built once, and every array in it is
updated in place.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from envs.model.kinematics import Frames, SerialChain, forward_kinematics
from envs.model.robots import RobotSpec
from envs.physics.drive_vibration import DriveTones, DriveVibration, DriveVibrationSpec, drive_tones
from envs.physics.transmission import TRANSMISSIONS
from envs.world.fastcall import BoundKernel
from envs.world.sensors import (
    G0,
    ImuSpec,
    JointSensorKernel,
    JointSensors,
    JointSensorSpec,
    MemsChannels,
    MemsKernel,
    joint_readings,
    mems_block,
)
from envs.world.timing import BIN_DT_S, BINS_PER_STEP, WORLD_DT_S

__all__ = [
    "EE_SPEED_RANGE_MPS",
    "SENSED_FRAMES",
    "RigidInput",
    "Sensing",
    "SensingState",
    "WorldStep",
    "add_axis_motion",
    "force_samples",
    "pack_readings",
    "read_block",
    "resample_forces",
    "sense_rigid",
]

EE_SPEED_RANGE_MPS = 5.0  # the reported tool speed saturates here (far above any protocol speed)
SENSED_FRAMES = ("imu_link", "tool_sphere")  # frame 0: the IMU, frame 1: the sphere centre
_GRAVITY = np.array([0.0, 0.0, -9.81])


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


class RigidInput(NamedTuple):
    """The IMU's rigid-body input between world steps.

    Attributes:
        vel_before: (3,) the IMU's linear velocity at the last step's end, world frame, m/s.
        prev: (6,) the IMU input on the last bin (specific force m/s^2, rate rad/s; sensor frame).
        tool_vel: (3,) the sphere centre's velocity, world frame, m/s.
        dt: the world step, s.
        scratch: (18,) :func:`sense_rigid`'s working space (the drives' tones, the IMU's twist, the
            step's end values), so that a world step allocates nothing.
    """

    vel_before: NDArray[np.float64]
    prev: NDArray[np.float64]
    tool_vel: NDArray[np.float64]
    dt: float
    scratch: NDArray[np.float64]


class SensingState(NamedTuple):
    """Everything the compiled sensing of a world step reads and writes, built once per world.

    Attributes:
        frames: the IMU's and the sphere centre's frames at the arm's state.
        tones: the drives' tones.
        rigid: the IMU's rigid input between steps.
        imu_true: (bins per control step, 6) the IMU's true input on the bins (sensor frame).
        mems: the IMU chain on fixed picks (a placeholder of the right type when the rate has none).
        joints: the joint sensors.
        broadband_per_radps: the drives' broadband RMS per rad/s of summed joint speed, m/s^2.
    """

    frames: Frames
    tones: DriveTones
    rigid: RigidInput
    imu_true: NDArray[np.float64]
    mems: MemsKernel
    joints: JointSensorKernel
    broadband_per_radps: float


class Sensing:
    """The flange IMU, the joint sensors and the drives' vibration, with the kinematic state they feel.

    Args:
        robot: the robot spec (its gear ratio sets the drive tones).
        chain: the compiled kinematics with the frames :data:`SENSED_FRAMES`.
        world_steps: world steps per control step.
        imu: the flange IMU spec.
        joint_sensors: the joint sensor spec.
        gear_error: whether the gears' kinematic error drives the joint modes (``StructureSpec.gear_error``):
            then the drive prior's meshing tone is off for a robot with a transmission model.
    """

    def __init__(
        self,
        robot: RobotSpec,
        chain: SerialChain,
        *,
        world_steps: int,
        imu: ImuSpec,
        joint_sensors: JointSensorSpec,
        gear_error: bool = False,
    ) -> None:
        if chain.frames != SENSED_FRAMES:
            raise ValueError(f"the chain's frames must be {SENSED_FRAMES}, got {chain.frames}")
        self.chain = chain.args
        self.world_steps = world_steps
        self.imu_spec = imu
        self.joint_sensor_spec = joint_sensors
        acc_fs, gyro_fs = imu.accel_range_g * G0, math.radians(imu.gyro_range_dps)
        self.imu = MemsChannels(
            bin_dt_s=BIN_DT_S,
            sample_rate_hz=imu.sample_rate_hz,
            aaf_cutoff_hz=imu.aaf_cutoff_hz,
            full_scale=np.array([acc_fs] * 3 + [gyro_fs] * 3),
            lsb=np.array([imu.accel_lsb_mps2] * 3 + [imu.gyro_lsb_radps] * 3),
            noise_density=imu.noise_scale
            * np.array(
                [imu.accel_noise_density_ug_per_sqrt_hz * 1e-6 * G0] * 3
                + [math.radians(imu.gyro_noise_density_mdps_per_sqrt_hz * 1e-3)] * 3
            ),
            block_bins=BINS_PER_STEP,
        )
        self.joint_sensors = JointSensors(joint_sensors, robot.dof)
        # Where the gears' kinematic error drives the joint modes (``gear_error``, a robot with a transmission
        # model: envs.world.structure), the drive prior's meshing tone is off, not counted twice.
        drive_spec = DriveVibrationSpec(gear_ratio=robot.gear_ratio)
        if gear_error and robot.name in TRANSMISSIONS:
            drive_spec = DriveVibrationSpec(gear_ratio=robot.gear_ratio, mesh_mps2_per_radps=0.0)
        self.drive = DriveVibration(drive_spec, robot.dof, bin_dt_s=BIN_DT_S, block_bins=BINS_PER_STEP)
        self.frames = chain.frames_buffer()
        # Views: the IMU frame (index 0) and the sphere centre (index 1).
        self.imu_rot, self.jac_imu = self.frames.rot[0], self.frames.jac[0]
        self.tool_pos, self.jac_tool = self.frames.pos[1], self.frames.jac[1]
        self.jac_tool_lin = self.jac_tool[:3]  # the sphere centre's linear Jacobian (3, n)
        self.rigid = RigidInput(np.zeros(3), np.zeros(6), np.zeros(3), WORLD_DT_S, np.zeros(18))
        self.tool_vel = self.rigid.tool_vel
        self.imu_true = np.zeros((BINS_PER_STEP * world_steps, 6))
        self.forces = np.zeros(BINS_PER_STEP * world_steps)  # the contact force on the bins of the step
        self.forces_dirty = False  # whether ``forces`` holds a subsystem output (else it is zero)
        # The compiled readings apply on fixed picks at one world step per control step.
        self.compiled_read = world_steps == 1 and self.imu.fixed_picks
        self.samples_per_block = round(imu.sample_rate_hz * WORLD_DT_S) if self.imu.fixed_picks else 0
        k, dof = 3 * self.samples_per_block, robot.dof
        bounds = np.cumsum([0, k, k, dof, dof, dof, 3, 3])  # acc | gyro | q | dq | tau | ee_pos | ee_vel
        self._packed_slices = tuple(slice(int(a), int(b)) for a, b in itertools.pairwise(bounds))
        self._frames_args = tuple(self.frames)
        # The IMU chain on fixed picks, or a placeholder of the same type where its rate has none.
        self._mems_args = self.imu.args or (np.zeros((2, 2)), np.zeros((2, 6)), np.zeros(6), np.ones(6), np.ones(6))
        self._broadband = float(self.drive.spec.broadband_mps2_per_radps)
        self.args = tuple(
            SensingState(
                self._frames_args,
                self.drive.args,
                tuple(self.rigid),
                self.imu_true,
                self._mems_args,
                self.joint_sensors.args,
                self._broadband,
            )
        )  # what the kernels take
        self._extra_noise = np.zeros(6)
        # Past numba's dispatch, which types the chain's and the frames' tuples on every call (fastcall).
        self._kinematics = BoundKernel(forward_kinematics)

    def update_kinematics(self, q: NDArray[np.float64], dq: NDArray[np.float64]) -> None:
        """Frames and Jacobians at ``q``, and the sphere centre's velocity at ``dq``."""
        self._kinematics.call(np.ascontiguousarray(q, dtype=np.float64), self.chain, self._frames_args)
        self.tool_vel[:] = self.jac_tool[:3] @ dq

    def imu_jacobian(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """(6, n) the IMU's Jacobian at ``q`` (a copy; the frames are left at ``q``, at rest)."""
        self.update_kinematics(q, np.zeros_like(np.asarray(q, dtype=float)))
        return self.jac_imu.copy()

    def reset(self, rng: np.random.Generator) -> None:
        """Draw this episode's torque-sensor biases, then its drive tones' directions and phases."""
        self.joint_sensors.reset(rng)
        self.drive.reset(rng)

    def settle(self, q: NDArray[np.float64], dq: NDArray[np.float64]) -> None:
        """Kinematics at ``(q, dq)``, and the IMU and its filter settled on the resting reading there."""
        self.update_kinematics(q, dq)
        self.rigid.vel_before[:] = self.jac_imu[:3] @ dq
        self.rigid.prev[:] = np.concatenate(((-_GRAVITY) @ self.imu_rot, np.zeros(3)))
        self.imu.reset(initial=self.rigid.prev)
        self.imu_true[:] = self.rigid.prev
        self.forces[:] = 0.0
        self.forces_dirty = False

    def read(
        self,
        q: NDArray[np.float64],
        dq: NDArray[np.float64],
        tau: NDArray[np.float64],
        rng: np.random.Generator,
        *,
        in_contact: bool,
        first_contact_s: float,
    ) -> WorldStep:
        """The readings of the control step just taken, from the IMU input and the forces on its bins.

        Args:
            q, dq: the arm's joint state, rad and rad/s.
            tau: the link-side joint torques, Nm.
            rng: the noise source.
            in_contact, first_contact_s: the contact's ground truth for :class:`WorldStep`.
        """
        if self.compiled_read:
            packed = read_block(
                self.imu_true,
                self._mems_args,
                self.imu.draw_noise(rng),
                self._broadband,
                q,
                dq,
                tau,
                self.joint_sensors.args,
                self.joint_sensors.draw_noise(rng),
                self.tool_pos,
                self.tool_vel,
            )
            return self.unpack(packed, in_contact, first_contact_s)
        # Any rate, any number of world steps per control step.
        extra = self._extra_noise
        extra[:3] = self.drive.broadband_rms(dq)  # isotropic white: the same in the sensor frame
        n = BINS_PER_STEP
        samples = np.vstack(
            [self.imu.process(self.imu_true[k * n : (k + 1) * n], rng, extra) for k in range(self.world_steps)]
        ).astype(np.float32)
        acc, gyro = samples[:, :3], samples[:, 3:]
        q_m, dq_m, tau_m = (x.astype(np.float32) for x in self.joint_sensors.measure(q, dq, tau, rng))
        ee_pos = self.tool_pos.astype(np.float32)
        ee_vel = np.clip(self.tool_vel, -EE_SPEED_RANGE_MPS, EE_SPEED_RANGE_MPS).astype(np.float32)
        n_samples = samples.shape[0]
        touched = self.forces_dirty
        return WorldStep(
            imu_acc=acc,
            imu_gyro=gyro,
            joint_pos=q_m,
            joint_vel=dq_m,
            joint_torque=tau_m,
            ee_pos=ee_pos,
            ee_vel=ee_vel,
            contact_force_n=resample_forces(self.forces, n_samples) if touched else np.zeros(n_samples),
            in_contact=in_contact,
            first_contact_s=first_contact_s,
            peak_force_n=float(self.forces.max()) if touched else 0.0,
        )

    def unpack(self, packed: NDArray[np.float32], in_contact: bool, first_contact_s: float) -> WorldStep:
        """The compiled readings as views of one float32 buffer per step (so no step aliases another's)."""
        n = self.samples_per_block
        acc_sl, gyro_sl, q_sl, dq_sl, tau_sl, pos_sl, vel_sl = self._packed_slices
        if self.forces_dirty:
            force = np.empty(n, np.float32)
            peak = force_samples(self.forces, force) if self.forces.size % n == 0 else math.nan
            if math.isnan(peak):
                force[:], peak = resample_forces(self.forces, n), float(self.forces.max())
        else:
            force, peak = np.zeros(n, np.float32), 0.0
        return WorldStep(
            packed[acc_sl].reshape(n, 3),
            packed[gyro_sl].reshape(n, 3),
            packed[q_sl],
            packed[dq_sl],
            packed[tau_sl],
            packed[pos_sl],
            packed[vel_sl],
            force,
            in_contact,
            first_contact_s,
            peak,
        )


def resample_forces(forces: NDArray[np.float64], count: int) -> NDArray[np.float64]:
    """Bin forces averaged onto ``count`` equal sample intervals (the IMU's samples of this step)."""
    if count == 0:
        return np.empty(0)
    if forces.size % count == 0:
        return forces.reshape(count, -1).mean(axis=1)
    edges = np.linspace(0, forces.size, count + 1).round().astype(int)
    return np.add.reduceat(forces, edges[:-1]) / np.diff(edges)


@njit(cache=True)
def force_samples(forces, out):  # pragma: no cover - compiled
    """:func:`resample_forces` for whole bins per sample, as float32 into ``out``; returns the largest bin force.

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
def sense_rigid(q, dq, chain, frames, tones, rigid, out):  # pragma: no cover - compiled
    """Kinematics at ``(q, dq)`` and the rigid-body IMU input on the bins ``out`` (n, 6), sensor frame.

    Args:
        q, dq: the joint state at the step's end.
        chain: the :class:`~envs.model.kinematics.ChainModel`.
        frames: the :class:`~envs.model.kinematics.Frames` to fill (frame 0 the IMU, 1 the sphere).
        tones: the drives' :class:`~envs.physics.drive_vibration.DriveTones` (phases advanced).
        rigid: the :class:`RigidInput` (updated in place; its scratch used).
        out: (n, 6) the IMU input on this step's bins.

    The step's end values are the mean acceleration over the step (velocity difference, world) plus
    the drive tones minus gravity, and the angular rate, rotated into the sensor frame; the bins ramp
    linearly from ``rigid.prev`` (the last step's end) to them. The products with the Jacobians are
    ``numpy``'s (the BLAS ``J @ dq``, bit for bit) into the scratch, and nothing is allocated.
    """
    vel_before, prev, tool_vel, dt, scratch = rigid
    forward_kinematics(q, chain, frames)
    _, frame_rot, frame_jac = frames
    tones_acc, twist, end = scratch[0:3], scratch[3:9], scratch[9:15]
    drive_tones(tones, dq, dt, tones_acc)
    np.dot(frame_jac[0], dq, twist)
    np.dot(frame_jac[1, :3], dq, tool_vel)
    rot = frame_rot[0]
    a0 = (twist[0] - vel_before[0]) / dt + tones_acc[0]
    a1 = (twist[1] - vel_before[1]) / dt + tones_acc[1]
    a2 = (twist[2] - vel_before[2]) / dt + tones_acc[2] + 9.81
    vel_before[0], vel_before[1], vel_before[2] = twist[0], twist[1], twist[2]
    w0, w1, w2 = twist[3], twist[4], twist[5]
    for c in range(3):
        end[c] = a0 * rot[0, c] + a1 * rot[1, c] + a2 * rot[2, c]
        end[3 + c] = w0 * rot[0, c] + w1 * rot[1, c] + w2 * rot[2, c]
    n = out.shape[0]
    for k in range(n):
        w = (k + 1.0) / n
        for c in range(6):
            out[k, c] = prev[c] + (end[c] - prev[c]) * w
    prev[:] = end


@njit(cache=True)
def add_axis_motion(acc_bins, normal, rot, out):  # pragma: no cover - compiled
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
def read_block(
    imu_true, mems, imu_noise, broadband_per_radps, q, dq, tau, joints, joint_noise, tool_pos, tool_vel
):  # pragma: no cover - compiled
    """One block of IMU samples and the joint readings, packed as float32 (see :func:`pack_readings`).

    The drives' broadband vibration is white and isotropic, so it joins the accelerometer noise in
    the sensor frame, with an RMS proportional to the summed joint speed.
    """
    extra = np.zeros(6)
    extra[:3] = broadband_per_radps * np.abs(dq).sum()
    n_out = mems[0].shape[1] - 2  # the fused response's outputs: the picks, then the next state
    samples = np.empty((n_out, 6))
    mems_block(mems, imu_true, imu_noise, extra, samples)
    readings = np.empty((3, q.size))
    joint_readings(q, dq, tau, joints, joint_noise, readings)
    return pack_readings(samples, readings, tool_pos, tool_vel)


@njit(cache=True)
def pack_readings(samples, joints, tool_pos, tool_vel):  # pragma: no cover - compiled
    """acc | gyro | q | dq | tau | ee_pos | ee_vel as one float32 buffer (the tool speed clipped)."""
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

"""The sensor observations that every ImpactGym env shares (the observation builder of :mod:`envs.core`).

The spaces of the sensor keys :data:`envs.contract.SENSOR_KEYS` (docs/design.md section 5:
``imu_acc``, ``imu_gyro``, ``joint_pos``, ``joint_vel``, ``joint_torque``, ``ee_pos``, ``ee_vel``) with
their finite bounds, and the observation dict built from a :class:`envs.world.impact_world.WorldStep`.
The action (a Cartesian twist of the tool) is :mod:`envs.contract`'s.
"""

from __future__ import annotations

import math

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from envs.world.impact_world import EE_SPEED_RANGE_MPS, WorldStep
from envs.world.sensors import G0, ImuSpec, JointSensorSpec

__all__ = ["box", "sensor_observation", "sensor_spaces"]


def box(lo: float, hi: float, shape: tuple[int, ...]) -> spaces.Box:
    """A float32 Box with scalar bounds."""
    return spaces.Box(np.float32(lo), np.float32(hi), shape=shape, dtype=np.float32)


def sensor_spaces(
    imu: ImuSpec, joints: JointSensorSpec, *, dof: int, control_dt_s: float, flatten_imu: bool
) -> dict[str, spaces.Box]:
    """The sensor keys' spaces: IMU blocks of K = rate x control period samples ((K, 3) or (3K,))."""
    k = round(imu.sample_rate_hz * control_dt_s)
    imu_shape = (3 * k,) if flatten_imu else (k, 3)
    acc_hi = imu.accel_range_g * G0
    gyro_hi = math.radians(imu.gyro_range_dps)
    return {
        "imu_acc": box(-acc_hi, acc_hi, imu_shape),
        "imu_gyro": box(-gyro_hi, gyro_hi, imu_shape),
        "joint_pos": box(-2 * math.pi, 2 * math.pi, (dof,)),
        "joint_vel": box(-joints.velocity_range_radps, joints.velocity_range_radps, (dof,)),
        "joint_torque": box(-joints.torque_range_nm, joints.torque_range_nm, (dof,)),
        "ee_pos": box(-2.0, 2.0, (3,)),
        "ee_vel": box(-EE_SPEED_RANGE_MPS, EE_SPEED_RANGE_MPS, (3,)),
    }


def sensor_observation(r: WorldStep, *, flatten_imu: bool) -> dict[str, NDArray[np.float32]]:
    """The sensor keys from a world step (its readings are float32 and within range already)."""
    return {
        "imu_acc": r.imu_acc.reshape(-1) if flatten_imu else r.imu_acc,
        "imu_gyro": r.imu_gyro.reshape(-1) if flatten_imu else r.imu_gyro,
        "joint_pos": r.joint_pos,
        "joint_vel": r.joint_vel,
        "joint_torque": r.joint_torque,
        "ee_pos": r.ee_pos,
        "ee_vel": r.ee_vel,
    }

"""The compiled part of a world step that follows PyBullet's: sensing, the contact's motion, the modes.

One call per 1 ms world step, on the world's state objects: the kinematics at the new joint state
and the IMU's rigid-body input (:func:`envs.world.sensing.sense_rigid`), the tool's high-rate motion
in a contact (:func:`envs.world.sensing.add_axis_motion`), the structural modes
(:func:`envs.world.structure.structure_step`) and, on the last world step of a control step whose
IMU samples on fixed bins, the readings (:func:`envs.world.sensing.read_block`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from envs.world.sensing import add_axis_motion, read_block, sense_rigid
from envs.world.structure import structure_step

__all__ = ["sense_world_step"]


@njit(cache=True)
def sense_world_step(
    q, dq, tau, chain, sensing, structure, contact, k, read, imu_noise, joint_noise
):  # pragma: no cover - compiled
    """Everything a world step's sensors feel, after PyBullet's step and the coupling's correction.

    Args:
        q, dq: the joint state at the step's end, rad and rad/s.
        tau: the drive torques of the step, Nm.
        chain: the :class:`~envs.model.kinematics.ChainModel`.
        sensing: the :class:`~envs.world.sensing.SensingState` (frames, rigid input, IMU input).
        structure: the :class:`~envs.world.structure.StructureState`.
        contact: the :class:`~envs.world.coupling.ContactState` of this step.

    Each state object comes as a plain tuple in its NamedTuple's field order (its owner's ``args``).
        k: the world step's index within the control step (its bins in ``sensing.imu_true``).
        read: whether to take the readings (the compiled read, on the control step's last world step).
        imu_noise, joint_noise: the readings' unit noise (ignored unless ``read``).

    Returns:
        The packed float32 readings (see :func:`~envs.world.sensing.pack_readings`), or an empty
        array without ``read``.
    """
    frames, tones, rigid, imu_true, mems, joints, broadband_per_radps = sensing
    force, tool_acc, normal, flags = contact
    n = force.size
    out = imu_true[k * n : (k + 1) * n]
    sense_rigid(q, dq, chain, frames, tones, rigid, out)
    rot = frames[1][0]  # the IMU's rotation
    ran, hit = flags[0], flags[1]
    if ran:
        # The tool's own high-rate motion in the contact; PyBullet already has its step mean.
        add_axis_motion(tool_acc, normal, rot, out)
    ring = structure_step(structure, force, hit, rot, read and not ran, out)
    if not read:
        return np.empty(0, np.float32)
    return read_block(
        imu_true,
        mems,
        imu_noise,
        broadband_per_radps,
        q,
        dq,
        tau + ring,
        joints,
        joint_noise,
        frames[0][1],  # the sphere centre
        rigid[2],  # its velocity
    )

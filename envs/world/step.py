"""The compiled part of a world step that follows PyBullet's: sensing, the contact's motion, the modes.

One call per 1 ms world step, on the world's state objects (held in one :class:`StepKernel`): the
kinematics at the new joint state and the IMU's rigid-body input
(:func:`envs.world.sensing.sense_rigid`), the tool's high-rate motion in a contact
(:func:`envs.world.sensing.add_axis_motion`), the structural modes
(:func:`envs.world.structure.structure_step`) and, on the last world step of a control step whose
IMU samples on fixed bins, the readings (:func:`envs.world.sensing.read_block`).
"""

from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.experimental import structref

from envs.world.sensing import add_axis_motion, read_block, sense_rigid
from envs.world.structure import structure_step

__all__ = ["StepKernel", "new_step_kernel", "sense_world_step", "set_step_structure", "step_kernel_call"]


@structref.register
class StepKernelType(types.StructRef):
    """numba's type of :class:`StepKernel` (its fields typed as the state tuples they hold)."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class StepKernel(structref.StructRefProxy):
    """The state tuples one world's :func:`sense_world_step` reads, held in one compiled object.

    Passing the four state tuples (about fifty arrays) to a compiled call costs numba a type
    fingerprint and an unboxing of every array on every call: about 17 us a world step on this
    machine, against about 3 us for this object (one pointer). The tuples hold the world's arrays
    themselves (shared, not copied), so the world's in-place updates reach the kernel; a state whose
    tuple is rebuilt (the structure at a reset and at a contact's start) is handed over again with
    :func:`set_step_structure`.

    Fields: ``chain``, ``sensing``, ``structure``, ``contact`` (as :func:`sense_world_step` takes them).
    """

    def __new__(cls, chain, sensing, structure, contact):
        return structref.StructRefProxy.__new__(cls, chain, sensing, structure, contact)


structref.define_proxy(StepKernel, StepKernelType, ["chain", "sensing", "structure", "contact"])


@njit(cache=True)
def new_step_kernel(chain, sensing, structure, contact):  # pragma: no cover - compiled
    """A :class:`StepKernel` of the four state tuples (compiled and cached, unlike the proxy's constructor)."""
    return StepKernel(chain, sensing, structure, contact)


@njit(cache=True)
def set_step_structure(kernel, structure):  # pragma: no cover - compiled
    """Hand ``kernel`` the structure's rebuilt state tuple."""
    kernel.structure = structure


@njit(cache=True)
def step_kernel_call(kernel, q, dq, tau, k, read, imu_noise, joint_noise):  # pragma: no cover - compiled
    """:func:`sense_world_step` on the state tuples ``kernel`` holds (the same arithmetic, bit for bit)."""
    return sense_world_step(
        q, dq, tau, kernel.chain, kernel.sensing, kernel.structure, kernel.contact, k, read, imu_noise, joint_noise
    )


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

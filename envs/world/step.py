"""The compiled part of a world step that follows PyBullet's: sensing, the contact's motion, the modes.

One call per 1 ms world step, on the world's state objects (held in one :class:`StepKernel`): the
kinematics at the new joint state and the IMU's rigid-body input
(:func:`envs.world.sensing.sense_rigid`), the tool's high-rate motion in a contact
(:func:`envs.world.sensing.add_axis_motion`), the structural modes
(:func:`envs.world.structure.structure_step`) and, on the last world step of a control step whose
IMU samples on fixed bins, the readings (:func:`envs.world.sensing.read_block`).

Before PyBullet's step, :func:`drive_torques` gives the controller's drive torques and the link
side's (less the joint friction) in one call on a :class:`DriveKernel`. The world calls both past
numba's dispatcher (:class:`envs.world.fastcall.BoundKernel`).

On the default path (the Cartesian controller with its compiled dynamics, an ungated instrumented
surface on the compiled coupling) the world makes one call per world step instead, :func:`world_step`
on a :class:`WorldKernel`: PyBullet's joint states in, the coupling's correction
(:func:`envs.world.coupling.follow_step`), the step above, and, where another world step of the same
control step follows (the twist is known), that step's drive torques and the coupling's exchange
(:func:`envs.world.coupling.exchange_step`); the first world step of a control step gets its drive and
exchange from a call of its own (the twist arrives with the control step).

numba's cache keys a compiled function on its own file's contents only, and the functions here
compile in what they call (``envs.world.sensing``, ``envs.world.sensors``, ``envs.world.structure``,
``envs.model.rigid_body``, ``envs.model.kinematics``, ``envs.model.controller``, ``envs.world.coupling`` and,
through its exchange and follow, ``envs.physics.impact`` and ``envs.physics.foam``): a
change there that leaves this file as it is leaves its cached kernels running the old code. Such a change must change
this file too: count it up in the callee revision comment below the imports.
"""

from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.experimental import structref

from envs.model.controller import _impedance
from envs.model.kinematics import forward_kinematics
from envs.model.rigid_body import mass_matrix_work, rnea
from envs.world.coupling import IO_IMPULSE, IO_IN_CONTACT, IO_NORMAL_N, exchange_step, follow_step
from envs.world.sensing import add_axis_motion, read_block, sense_rigid
from envs.world.structure import structure_step

# Callee revision 8 (see the module docstring): 2, MemsKernel.fused_t (mems_block reads it transposed);
# 3, structure_step drives the joint modes with the gears' kinematic error (takes q, dq); 4, the rigid-body
# mass_matrix keeps the composite body in compact form (mass, first moment, inertia); 5, StructureState's
# link-side readings (joint_phi, link_tau, link_damp, link_read, link_side; structure.link_readings); 6,
# sense_rigid's scratch (RigidInput.scratch); 7, structure_step's two readings in one branch; 8, world_step
# compiles in envs.world.coupling's exchange_step and follow_step.

__all__ = [
    "WORLD_DIRTY",
    "WORLD_FOLLOW",
    "WORLD_PRE",
    "WORLD_READ",
    "WORLD_SENSE",
    "WORLD_STATES",
    "DriveKernel",
    "StepKernel",
    "WorldKernel",
    "drive_torques",
    "link_side_torque",
    "new_drive_kernel",
    "new_drive_work",
    "new_step_kernel",
    "new_world_kernel",
    "sense_world_step",
    "set_step_structure",
    "step_kernel_call",
    "world_pre",
    "world_step",
]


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


@structref.register
class DriveKernelType(types.StructRef):
    """numba's type of :class:`DriveKernel`."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class DriveKernel(structref.StructRefProxy):
    """What :func:`drive_torques` reads: the controller's model and state, the friction, the normal.

    The arrays are the owners' own (shared, not copied): the controller's reference ``q_ref`` moves
    in place, the surface normal is the coupling's. A controller reset replaces the controller's
    arrays, and the world makes a new kernel then.

    Fields: ``rigid`` (the compiled RNEA's model, its scratch used), ``no_acc`` (zeros), ``nle``
    (scratch: ``C dq + g``), ``posture``, ``q_ref``, ``k``, ``d``, ``max_error``, ``effort`` (the
    controller's), ``phi1``, ``phi2``, ``phi3`` (the friction's, ``GazFriction.arrays``; empty: none),
    ``normal`` (the instrumented surface's), ``gains`` (``dls_damping**2``, the posture gain 1/s, the
    control period s, the world step s), ``six`` ((4, 6, 6)) and ``work`` ((2 n + 4, n)): the friction's
    scratch (:func:`new_drive_work`), so that a call allocates nothing.
    """

    def __new__(
        cls, rigid, no_acc, nle, posture, q_ref, k, d, max_error, effort, phi1, phi2, phi3, normal, gains, six, work
    ):
        return structref.StructRefProxy.__new__(
            cls, rigid, no_acc, nle, posture, q_ref, k, d, max_error, effort, phi1, phi2, phi3, normal, gains, six, work
        )


_DRIVE_FIELDS = [
    "rigid",
    "no_acc",
    "nle",
    "posture",
    "q_ref",
    "k",
    "d",
    "max_error",
    "effort",
    "phi1",
    "phi2",
    "phi3",
    "normal",
    "gains",
    "six",
    "work",
]
structref.define_proxy(DriveKernel, DriveKernelType, _DRIVE_FIELDS)


def new_drive_work(dof: int) -> tuple[np.ndarray, np.ndarray]:
    """The friction's scratch of a :class:`DriveKernel` for ``dof`` joints: ``(six, work)``, shapes (4, 6, 6)
    and (2 dof + 4, dof)."""
    return np.zeros((4, 6, 6)), np.zeros((2 * dof + 4, dof))


@njit(cache=True)
def new_drive_kernel(
    rigid, no_acc, nle, posture, q_ref, k, d, max_error, effort, phi1, phi2, phi3, normal, gains, six, work
):  # pragma: no cover - compiled
    """A :class:`DriveKernel` (compiled and cached, unlike the proxy's constructor)."""
    return DriveKernel(
        rigid, no_acc, nle, posture, q_ref, k, d, max_error, effort, phi1, phi2, phi3, normal, gains, six, work
    )


@njit(cache=True)
def drive_torques(kernel, jac, twist, q, dq, normal_force, tau, tau_link):  # pragma: no cover - compiled
    """The controller's drive torques into ``tau`` and the link side's (less the friction) into ``tau_link``.

    One call for what :meth:`envs.model.controller.CartesianVelocityController.torque` (with its
    compiled dynamics) and :func:`link_side_torque` compute, bit for bit: the friction's ``C dq + g``
    is the controller's (the same RNEA at the same state).

    Args:
        kernel: the :class:`DriveKernel`.
        jac: (6, n) the sphere centre's Jacobian at ``q``.
        twist: (6,) the commanded tool twist, m/s and rad/s.
        q, dq: the joint state, rad and rad/s.
        normal_force: the latest step's mean normal contact force, N.
        tau, tau_link: (n,) the outputs, Nm.
    """
    rigid, nle, gains = kernel.rigid, kernel.nle, kernel.gains
    rnea(q, dq, kernel.no_acc, rigid, True, nle)
    _impedance(
        jac,
        twist,
        q,
        dq,
        nle,
        kernel.posture,
        kernel.q_ref,
        kernel.k,
        kernel.d,
        kernel.max_error,
        kernel.effort,
        gains[0],
        gains[1],
        gains[2],
        tau,
    )
    if kernel.phi1.size == 0:  # no friction model: the link gets the drive torques
        tau_link[:] = tau
        return
    phi1, phi2, phi3 = kernel.phi1, kernel.phi2, kernel.phi3
    _link_side_torque(
        q,
        dq,
        tau,
        jac,
        kernel.normal,
        normal_force,
        rigid,
        nle,
        phi1,
        phi2,
        phi3,
        gains[3],
        tau_link,
        kernel.six,
        kernel.work,
    )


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
        array without ``read``. The joint readings are of ``q``, ``dq`` and ``tau`` plus the structure's
        ringing torque; with ``StructureSpec.link_side_readings`` (default) of the link side's position and velocity
        (``q + Phi eta``, ``dq + Phi eta'``) and the transmission's torque on the link (docs/physics.md 7.6).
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
    ring = structure_step(structure, force, hit, rot, read and not ran, q, dq, out)
    if not read:
        return np.empty(0, np.float32)
    if structure[23]:  # StructureState.link_side: the encoders read the link side (structure_step's link_read)
        link = structure[22]
        return read_block(
            imu_true,
            mems,
            imu_noise,
            broadband_per_radps,
            link[0],
            link[1],
            tau + ring,
            joints,
            joint_noise,
            frames[0][1],
            rigid[2],
        )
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


@njit(cache=True)
def link_side_torque(
    q, dq, tau, jac_tool, normal, normal_force, rigid, phi1, phi2, phi3, dt, out
):  # pragma: no cover - compiled
    """``tau`` less the link-side joint friction over one world step, linearly implicit, into ``out``.

    The compiled form of :meth:`envs.physics.friction.GazFriction.implicit_link_torque` fed as
    :meth:`envs.world.impact_world.ImpactWorld` feeds it (tested against it): with the friction
    ``tau_f(dq) = phi1 (s(phi2 (dq + phi3)) - s(phi2 phi3))`` (``s`` the logistic function), its
    slope ``C`` times ``dt``, the joints' free acceleration ``a = M^-1 (tau + J^T n F - C dq - g)``
    (the latest step's normal contact force ``F``) and ``b = tau_f(dq) + dt C a``:
    ``tau_f = b - dt C (M + dt C)^-1 b``.

    Args:
        q, dq: the joint state, rad and rad/s.
        tau: the drive torques, Nm.
        jac_tool: (3, n) the sphere centre's linear Jacobian.
        normal: (3,) the instrumented surface's normal; normal_force: the latest step's mean normal force, N.
        rigid: the :class:`~envs.model.rigid_body.RigidBodyModel` (its scratch is used).
        phi1, phi2, phi3: the friction's parameters per joint (``GazFriction.arrays``).
        dt: the world step, s.
        out: (n,) the link-side torque, Nm.
    """
    n = q.size
    nle = np.empty(n)
    zero = np.zeros(n)
    rnea(q, dq, zero, rigid, True, nle)
    six, work = np.empty((4, 6, 6)), np.empty((2 * n + 4, n))
    _link_side_torque(q, dq, tau, jac_tool, normal, normal_force, rigid, nle, phi1, phi2, phi3, dt, out, six, work)


@njit(cache=True)
def _link_side_torque(
    q, dq, tau, jac_tool, normal, normal_force, rigid, nle, phi1, phi2, phi3, dt, out, six, work
):  # pragma: no cover - compiled
    """:func:`link_side_torque` with ``C(q, dq) dq + g(q)`` given (``nle``); ``jac_tool``'s first 3 rows are read.

    ``six`` ((4, 6, 6)) and ``work`` ((2 n + 4, n)): scratch (the mass matrix, its factor, four vectors).
    """
    n = q.size
    m = work[0:n]
    mass_matrix_work(q, rigid, six, m)
    rhs, c_dt, b, y = work[2 * n], work[2 * n + 1], work[2 * n + 2], work[2 * n + 3]
    for j in range(n):
        push = 0.0
        if normal_force > 0.0:
            for i in range(3):
                push += jac_tool[i, j] * (normal[i] * normal_force)
        rhs[j] = tau[j] + push - nle[j]
    chol = work[n : 2 * n]
    chol[:] = m
    _cholesky_solve(chol, rhs)  # rhs <- the free acceleration
    for j in range(n):
        x0 = phi2[j] * phi3[j]
        x = phi2[j] * (dq[j] + phi3[j])
        s = _logistic(x)
        c_dt[j] = phi1[j] * phi2[j] * s * (1.0 - s) * dt
        b[j] = phi1[j] * (s - _logistic(x0)) + c_dt[j] * rhs[j]
    for j in range(n):
        m[j, j] += c_dt[j]
    y[:] = b
    _cholesky_solve(m, y)  # y <- (M + dt C)^-1 b
    for j in range(n):
        out[j] = tau[j] - (b[j] - c_dt[j] * y[j])


@njit(cache=True, inline="always")
def _logistic(x):  # pragma: no cover - compiled
    """``1 / (1 + exp(-x))`` without overflow (as ``envs.physics.friction``'s)."""
    e = np.exp(-abs(x))
    return 1.0 / (1.0 + e) if x >= 0.0 else e / (1.0 + e)


@njit(cache=True, inline="always")
def _cholesky_solve(a, b):  # pragma: no cover - compiled
    """Solve ``a x = b`` for symmetric positive definite ``a`` (factorised in place), ``x`` into ``b``."""
    n = b.size
    for r in range(n):
        for c in range(r + 1):
            v = a[r, c]
            for k in range(c):
                v -= a[r, k] * a[c, k]
            a[r, c] = np.sqrt(v) if r == c else v / a[c, c]
    for r in range(n):
        v = b[r]
        for k in range(r):
            v -= a[r, k] * b[k]
        b[r] = v / a[r, r]
    for r in range(n - 1, -1, -1):
        v = b[r]
        for k in range(r + 1, n):
            v -= a[k, r] * b[k]
        b[r] = v / a[r, r]


# world_step's flags: what the call does (bits), in this order.
WORLD_STATES = 1  # read PyBullet's joint states (its getJointStates tuple) into the state's q, dq
WORLD_FOLLOW = 2  # the coupling's correction of the arm onto the subsystem's normal motion
WORLD_SENSE = 4  # the step kernel (sensing, structure) and the contact force onto the control step's bins
WORLD_READ = 8  # ... and the readings (the compiled read)
WORLD_DIRTY = 16  # the force bins hold an earlier output: a step the subsystem skips writes zeros
WORLD_PRE = 32  # the next world step's drive torques and exchange with the subsystem
# Slots of the kernel's io vector: the exchange's code (coupling.exchange_step), whether the follow corrected
# the state, the first bin with a force (-1: none).
WORLD_IO_CODE, WORLD_IO_CORRECTED, WORLD_IO_FIRST_BIN = 0, 1, 2
_WORLD_IO_SIZE = 3


@structref.register
class WorldKernelType(types.StructRef):
    """numba's type of :class:`WorldKernel`."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class WorldKernel(structref.StructRefProxy):
    """What :func:`world_step` reads and writes: the world's three kernels and its state, in one object.

    The kernels are held by reference (a :func:`set_step_structure` on ``step`` reaches this object);
    the world makes a new one when the controller's or the coupling's kernel is replaced.

    Fields: ``step`` (:class:`StepKernel`), ``drive`` (:class:`DriveKernel`), ``exchange``
    (:class:`~envs.world.coupling.ExchangeKernel`), ``state`` ((4, n): the joint positions rad and
    velocities rad/s at the latest step's end, the step's drive torques and the link side's, Nm),
    ``joint_new`` ((2, n): the follow's output), ``forces`` (the contact force on the control step's
    bins, :attr:`envs.world.sensing.Sensing.forces`), ``io`` (the ``WORLD_IO_*`` slots).
    """

    def __new__(cls, step, drive, exchange, state, joint_new, forces, io):
        return structref.StructRefProxy.__new__(cls, step, drive, exchange, state, joint_new, forces, io)


structref.define_proxy(
    WorldKernel, WorldKernelType, ["step", "drive", "exchange", "state", "joint_new", "forces", "io"]
)


@njit(cache=True)
def new_world_kernel(step, drive, exchange, state, joint_new, forces, io):  # pragma: no cover - compiled
    """A :class:`WorldKernel` (compiled and cached, unlike the proxy's constructor)."""
    return WorldKernel(step, drive, exchange, state, joint_new, forces, io)


@njit(cache=True)
def world_step(world, joint_states, twist, k, flags, imu_noise, joint_noise):  # pragma: no cover - compiled
    """One world step's compiled work after PyBullet's step, and the next one's before it, in one call.

    What :meth:`envs.world.impact_world.ImpactWorld.step` does between PyBullet's calls on its separate
    path, in its order, bit for bit; ``flags`` (the ``WORLD_*`` bits) says which parts:

    1. ``WORLD_STATES``: PyBullet's joint positions and velocities from ``joint_states`` (the
       ``getJointStates`` tuple, as PyBullet returns it) into ``state``'s rows 0 and 1.
    2. ``WORLD_FOLLOW``: where the subsystem ran and touched or pushed, the frames at that state and
       :func:`~envs.world.coupling.follow_step`; a correction replaces the state (``io`` says so: the
       caller hands it to PyBullet).
    3. ``WORLD_SENSE``: :func:`sense_world_step` (with ``WORLD_READ``, the readings) and the contact
       force onto bins ``k`` of ``forces`` (the first bin with a force into ``io``).
    4. ``WORLD_PRE``: :func:`drive_torques` at the state (rows 2 and 3) and
       :func:`~envs.world.coupling.exchange_step` with the link side's torques (its code into ``io``):
       :func:`world_pre`.

    Args:
        world: the :class:`WorldKernel`.
        joint_states: PyBullet's joint states (read only with ``WORLD_STATES``; a tuple of the same type otherwise).
        twist: (6,) the commanded tool twist, m/s and rad/s (read only with ``WORLD_PRE``).
        k: the world step's index within the control step.
        flags: the ``WORLD_*`` bits.
        imu_noise, joint_noise: the readings' unit noise (read only with ``WORLD_READ``).

    Returns:
        The packed float32 readings with ``WORLD_READ`` (:func:`~envs.world.sensing.pack_readings`), else empty.
    """
    step, state, io, exchange = world.step, world.state, world.io, world.exchange
    sensing, contact = step.sensing, step.contact
    q, dq, tau = state[0], state[1], state[2]
    frames = sensing[0]
    tool_pos, jac_tool, tool_vel = frames[0][1], frames[2][1], sensing[2][2]
    force, flags_c = contact[0], contact[3]
    packed = np.empty(0, np.float32)
    if flags & WORLD_STATES:
        for i in range(q.size):
            joint = joint_states[i]
            q[i] = joint[0]
            dq[i] = joint[1]
    if flags & WORLD_FOLLOW:
        io[WORLD_IO_CORRECTED] = 0.0
        x_io = exchange.io
        if flags_c[0] and (x_io[IO_IN_CONTACT] > 0.5 or x_io[IO_IMPULSE] > 0.0):
            forward_kinematics(q, step.chain, frames)  # Sensing.update_kinematics
            np.dot(jac_tool[:3], dq, tool_vel)
            new = world.joint_new
            if follow_step(exchange, q, dq, tool_pos, tool_vel, jac_tool, new[0], new[1]):
                q[:] = new[0]
                dq[:] = new[1]
                io[WORLD_IO_CORRECTED] = 1.0
    if flags & WORLD_SENSE:
        read = (flags & WORLD_READ) != 0
        packed = sense_world_step(
            q, dq, tau, step.chain, sensing, step.structure, contact, k, read, imu_noise, joint_noise
        )
        forces, n = world.forces, force.size
        io[WORLD_IO_FIRST_BIN] = -1.0
        if flags_c[0]:
            for i in range(n):
                forces[k * n + i] = force[i]
            for i in range(n):
                if force[i] > 0.0:
                    io[WORLD_IO_FIRST_BIN] = i
                    break
        elif flags & WORLD_DIRTY:
            for i in range(n):
                forces[k * n + i] = 0.0
    if flags & WORLD_PRE:
        world_pre(world, twist)
    return packed


@njit(cache=True)
def world_pre(world, twist):  # pragma: no cover - compiled
    """:func:`world_step`'s ``WORLD_PRE`` alone, for the first world step of a control step: the drive
    torques at the state and the exchange with the subsystem; returns the exchange's code (also in ``io``).

    A call of its own rather than :func:`world_step` with only that flag: it takes no joint-state tuple
    and returns no array (numba's unboxing and boxing of those cost a few microseconds a call).
    """
    step, state, exchange = world.step, world.state, world.exchange
    frames = step.sensing[0]
    tool_pos, jac_tool, tool_vel = frames[0][1], frames[2][1], step.sensing[2][2]
    q, dq, tau, tau_link = state[0], state[1], state[2], state[3]
    last_normal = exchange.io[IO_NORMAL_N]
    drive_torques(world.drive, jac_tool, twist, q, dq, last_normal, tau, tau_link)
    code = exchange_step(exchange, q, dq, tau_link, tool_pos, tool_vel, jac_tool, last_normal)
    world.io[WORLD_IO_CODE] = code
    return code

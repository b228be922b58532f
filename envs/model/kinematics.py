"""The forward kinematics of the serial arm: one implementation, compiled, for envs and detection alike.

Pinocchio is the dynamics of record (mass matrix, gravity and Coriolis, inverse kinematics, and the
reference these kernels are tested against to 1e-9). This module computes the frame placements and
Jacobians that the controller and the IMU need every millisecond, in one compiled call instead of a
dozen binding calls, and the sensor orientation that gravity compensation needs (the detectors'
streaming cycle and the batch features). It reads the same URDF text PyBullet and Pinocchio load.

* :class:`SerialChain` parses the URDF into a :class:`ChainModel` (the constants of the kernels).

The kernels take their state objects as plain tuples in the NamedTuple's field order (each owner
keeps one as ``args``): numba's dispatcher types a plain tuple of arrays in C and a NamedTuple in
Python, 4 against 24 us a call for the world step's state on this machine.
* :func:`forward_kinematics` fills a :class:`Frames` buffer: positions, rotations and Jacobians.
* :func:`frame_rotation` and :func:`frame_rotations` give one frame's orientation only (no
  Jacobian), for one configuration or a batch of them; the same products in the same order as
  :func:`forward_kinematics`, so the two agree bit for bit.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = ["ChainModel", "Frames", "SerialChain", "forward_kinematics", "frame_rotation", "frame_rotations"]


def _rpy_matrix(rpy: tuple[float, float, float]) -> NDArray[np.float64]:
    """URDF fixed-axis roll-pitch-yaw: ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _origin(joint: ET.Element) -> NDArray[np.float64]:
    el = joint.find("origin")
    xyz = [float(v) for v in (el.get("xyz", "0 0 0") if el is not None else "0 0 0").split()]
    rpy = [float(v) for v in (el.get("rpy", "0 0 0") if el is not None else "0 0 0").split()]
    t = np.eye(4)
    t[:3, :3] = _rpy_matrix(tuple(rpy))
    t[:3, 3] = xyz
    return t


class ChainModel(NamedTuple):
    """The constants of a serial chain, as the compiled kernels take them.

    Attributes:
        pre: (n, 4, 4) fixed transform from each joint's parent frame to the joint frame (the
            previous actuated joint's child link, through any fixed joints between).
        axes: (n, 3) unit rotation axis of each joint, in its own frame.
        tails: (m, 4, 4) fixed transform from the child link of joint ``parents[k]`` to frame ``k``.
        parents: (m,) int64 index of the joint whose child link carries frame ``k``.
    """

    pre: NDArray[np.float64]
    axes: NDArray[np.float64]
    tails: NDArray[np.float64]
    parents: NDArray[np.int64]


class Frames(NamedTuple):
    """Output buffers of :func:`forward_kinematics` for ``m`` frames of an ``n``-joint chain.

    Attributes:
        pos: (m, 3) frame origins in the base frame, m.
        rot: (m, 3, 3) base-from-frame rotations.
        jac: (m, 6, n) Jacobians at the frame origins (linear over angular, base-aligned).
    """

    pos: NDArray[np.float64]
    rot: NDArray[np.float64]
    jac: NDArray[np.float64]


class SerialChain:
    """Forward kinematics of the actuated chain and of frames fixed beyond its last joint.

    Args:
        urdf_text: the URDF.
        joint_names: the actuated revolute joints, base to tip.
        frames: link names, each fixed (through fixed joints) to a link the chain moves: the flange
            IMU, or an accelerometer near joint 2 as in the modal paper.

    Raises:
        ValueError: the joints do not form one chain, or a frame is not on a moved link.
    """

    def __init__(self, urdf_text: str, joint_names: tuple[str, ...], frames: tuple[str, ...]) -> None:
        root = ET.fromstring(urdf_text)
        by_child = {j.find("child").get("link"): j for j in root.findall("joint")}
        by_name = {j.get("name"): j for j in root.findall("joint")}
        missing = [name for name in joint_names if name not in by_name]
        if missing:
            raise ValueError(f"joints {missing} not in the URDF")
        n = len(joint_names)
        self.pre = np.zeros((n, 4, 4))
        self.axes = np.zeros((n, 3))
        previous_child = None
        for i, name in enumerate(joint_names):
            joint = by_name[name]
            if joint.get("type") not in ("revolute", "continuous"):
                raise ValueError(f"joint {name!r} is {joint.get('type')}, expected revolute")
            # Fixed joints between the previous actuated joint's child and this joint.
            t = _origin(joint)
            link = joint.find("parent").get("link")
            while link != previous_child:
                parent_joint = by_child.get(link)
                if parent_joint is None:
                    if previous_child is None:
                        break  # reached the root
                    raise ValueError(f"joint {name!r} is not downstream of the previous actuated joint")
                if parent_joint.get("type") != "fixed":
                    raise ValueError(f"unexpected movable joint {parent_joint.get('name')!r} in the chain")
                t = _origin(parent_joint) @ t
                link = parent_joint.find("parent").get("link")
            self.pre[i] = t
            axis = joint.find("axis")
            a = np.array([float(v) for v in (axis.get("xyz") if axis is not None else "1 0 0").split()])
            self.axes[i] = a / np.linalg.norm(a)
            previous_child = joint.find("child").get("link")
        # Each frame hangs, through fixed joints, on the child link of one actuated joint.
        child_of = {by_name[name].find("child").get("link"): i for i, name in enumerate(joint_names)}
        self.tails = np.zeros((len(frames), 4, 4))
        self.parents = np.zeros(len(frames), dtype=np.int64)
        for k, frame in enumerate(frames):
            t = np.eye(4)
            link = frame
            while link not in child_of:
                joint = by_child.get(link)
                if joint is None or joint.get("type") != "fixed":
                    raise ValueError(f"frame {frame!r} is not fixed to a link moved by {list(joint_names)}")
                t = _origin(joint) @ t
                link = joint.find("parent").get("link")
            self.tails[k] = t
            self.parents[k] = child_of[link]
        self.frames = tuple(frames)
        self.dof = n
        self.model = ChainModel(self.pre, self.axes, self.tails, self.parents)
        self.args = tuple(self.model)  # what the kernels take

    def frame_index(self, frame: str) -> int:
        """Index of ``frame`` among the chain's frames; a ValueError names the ones it has."""
        if frame not in self.frames:
            raise ValueError(f"frame {frame!r} is not one of this chain's frames {list(self.frames)}")
        return self.frames.index(frame)

    def frames_buffer(self) -> Frames:
        """Zeroed output buffers for :func:`forward_kinematics` of every frame."""
        m = len(self.frames)
        return Frames(np.zeros((m, 3)), np.zeros((m, 3, 3)), np.zeros((m, 6, self.dof)))

    def compute(self, q: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Positions (m, 3), rotations (m, 3, 3) and world-aligned Jacobians (m, 6, n) of the frames."""
        out = self.frames_buffer()
        forward_kinematics(np.asarray(q, dtype=np.float64), self.args, tuple(out))
        return out.pos, out.rot, out.jac

    def rotation(self, q: NDArray[np.float64], frame: str) -> NDArray[np.float64]:
        """Base-from-frame rotation (3, 3) of ``frame`` at joint positions ``q`` (rad)."""
        out = np.empty((3, 3))
        frame_rotation(np.asarray(q, dtype=np.float64), self.args, self.frame_index(frame), out)
        return out

    def rotations(self, q: NDArray[np.float64], frame: str) -> NDArray[np.float64]:
        """Rotations (T, 3, 3) of ``frame`` at each row of ``q`` (T, n), in one compiled call."""
        qs = np.ascontiguousarray(q, dtype=np.float64)
        out = np.empty((qs.shape[0], 3, 3))
        frame_rotations(qs, self.args, self.frame_index(frame), out)
        return out


@njit(cache=True)
def forward_kinematics(q, chain, out):  # pragma: no cover - compiled
    """Serial forward kinematics with Jacobians (linear over angular, world-aligned, at each frame).

    Args:
        q: (n,) joint positions, rad.
        chain: the :class:`ChainModel`.
        out: the :class:`Frames` to fill.

    Frame ``k`` is fixed by ``tails[k]`` to the child link of joint ``parents[k]``; only the joints
    up to that one move it (the other Jacobian columns are zero).
    """
    pre, axes, tails, parents = chain
    pos, rot, jac = out
    n = q.size
    r = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)  # base-from-link rotation, row-major
    p0, p1, p2 = 0.0, 0.0, 0.0
    link_rot = np.empty((n, 3, 3))
    link_pos = np.empty((n, 3))
    joint_pos = np.empty((n, 3))
    joint_axis = np.empty((n, 3))
    for i in range(n):
        t = pre[i]  # fixed transform to the joint frame
        p0 += r[0] * t[0, 3] + r[1] * t[1, 3] + r[2] * t[2, 3]
        p1 += r[3] * t[0, 3] + r[4] * t[1, 3] + r[5] * t[2, 3]
        p2 += r[6] * t[0, 3] + r[7] * t[1, 3] + r[8] * t[2, 3]
        r = _times_fixed(r, t)
        x, y, z = axes[i, 0], axes[i, 1], axes[i, 2]
        joint_pos[i, 0], joint_pos[i, 1], joint_pos[i, 2] = p0, p1, p2
        joint_axis[i, 0] = r[0] * x + r[1] * y + r[2] * z
        joint_axis[i, 1] = r[3] * x + r[4] * y + r[5] * z
        joint_axis[i, 2] = r[6] * x + r[7] * y + r[8] * z
        r = _times_joint(r, x, y, z, q[i])
        _store(r, link_rot[i])
        link_pos[i, 0], link_pos[i, 1], link_pos[i, 2] = p0, p1, p2
    for k in range(tails.shape[0]):
        j = parents[k]
        rl, pl, tail = link_rot[j], link_pos[j], tails[k]
        for a in range(3):
            pos[k, a] = pl[a] + rl[a, 0] * tail[0, 3] + rl[a, 1] * tail[1, 3] + rl[a, 2] * tail[2, 3]
        _store(_times_fixed(_load(rl), tail), rot[k])
        for i in range(n):
            if i > j:
                for a in range(6):
                    jac[k, a, i] = 0.0
                continue
            ax, ay, az = joint_axis[i, 0], joint_axis[i, 1], joint_axis[i, 2]
            dx, dy, dz = pos[k, 0] - joint_pos[i, 0], pos[k, 1] - joint_pos[i, 1], pos[k, 2] - joint_pos[i, 2]
            jac[k, 0, i] = ay * dz - az * dy
            jac[k, 1, i] = az * dx - ax * dz
            jac[k, 2, i] = ax * dy - ay * dx
            jac[k, 3, i] = ax
            jac[k, 4, i] = ay
            jac[k, 5, i] = az


@njit(cache=True, inline="always")
def frame_rotation(q, chain, k, out):  # pragma: no cover - compiled
    """Rotation (3, 3) of frame ``k`` at ``q`` into ``out``: the rotations of :func:`forward_kinematics`
    up to the frame's link, then its tail, by the same steps.

    Called from compiled code it is inlined, and so takes the caller's floating-point flags (the
    spectrum detector, compiled with ``fastmath``, keeps the fused arithmetic its models were trained
    with; the steps work on scalars, which fixes the order in which the compiler sees the operands).
    """
    pre, axes, tails, parents = chain
    r = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    for i in range(parents[k] + 1):
        r = _times_joint(_times_fixed(r, pre[i]), axes[i, 0], axes[i, 1], axes[i, 2], q[i])
    _store(_times_fixed(r, tails[k]), out)


@njit(cache=True)
def frame_rotations(q, chain, k, out):  # pragma: no cover - compiled
    """:func:`frame_rotation` for each row of ``q`` (T, n) into ``out`` (T, 3, 3)."""
    for t in range(q.shape[0]):
        frame_rotation(q[t], chain, k, out[t])


@njit(cache=True, inline="always")
def _times_fixed(r, p):  # pragma: no cover - compiled
    """``r @ p[:3, :3]`` for a row-major 9-tuple ``r`` and a (4, 4) transform ``p``; a 9-tuple."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    return (
        r00 * p[0, 0] + r01 * p[1, 0] + r02 * p[2, 0],
        r00 * p[0, 1] + r01 * p[1, 1] + r02 * p[2, 1],
        r00 * p[0, 2] + r01 * p[1, 2] + r02 * p[2, 2],
        r10 * p[0, 0] + r11 * p[1, 0] + r12 * p[2, 0],
        r10 * p[0, 1] + r11 * p[1, 1] + r12 * p[2, 1],
        r10 * p[0, 2] + r11 * p[1, 2] + r12 * p[2, 2],
        r20 * p[0, 0] + r21 * p[1, 0] + r22 * p[2, 0],
        r20 * p[0, 1] + r21 * p[1, 1] + r22 * p[2, 1],
        r20 * p[0, 2] + r21 * p[1, 2] + r22 * p[2, 2],
    )


@njit(cache=True, inline="always")
def _times_joint(t, x, y, z, angle):  # pragma: no cover - compiled
    """``t @ Rot(axis, angle)`` (Rodrigues) for a row-major 9-tuple ``t`` and a unit axis; a 9-tuple."""
    t00, t01, t02, t10, t11, t12, t20, t21, t22 = t
    c, s = np.cos(angle), np.sin(angle)
    v = 1.0 - c
    m00, m01, m02 = c + x * x * v, x * y * v - z * s, x * z * v + y * s
    m10, m11, m12 = y * x * v + z * s, c + y * y * v, y * z * v - x * s
    m20, m21, m22 = z * x * v - y * s, z * y * v + x * s, c + z * z * v
    return (
        t00 * m00 + t01 * m10 + t02 * m20,
        t00 * m01 + t01 * m11 + t02 * m21,
        t00 * m02 + t01 * m12 + t02 * m22,
        t10 * m00 + t11 * m10 + t12 * m20,
        t10 * m01 + t11 * m11 + t12 * m21,
        t10 * m02 + t11 * m12 + t12 * m22,
        t20 * m00 + t21 * m10 + t22 * m20,
        t20 * m01 + t21 * m11 + t22 * m21,
        t20 * m02 + t21 * m12 + t22 * m22,
    )


@njit(cache=True, inline="always")
def _load(m):  # pragma: no cover - compiled
    """A (3, 3) array as a row-major 9-tuple."""
    return (m[0, 0], m[0, 1], m[0, 2], m[1, 0], m[1, 1], m[1, 2], m[2, 0], m[2, 1], m[2, 2])


@njit(cache=True, inline="always")
def _store(r, out):  # pragma: no cover - compiled
    """A row-major 9-tuple into the (3, 3) array ``out``."""
    out[0, 0], out[0, 1], out[0, 2] = r[0], r[1], r[2]
    out[1, 0], out[1, 1], out[1, 2] = r[3], r[4], r[5]
    out[2, 0], out[2, 1], out[2, 2] = r[6], r[7], r[8]

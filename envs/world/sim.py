"""The PyBullet facade: one client per env, bodies by name, no global ``p.*`` calls elsewhere."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import pybullet as p
import pybullet_data
from numpy.typing import NDArray
from pybullet_utils.bullet_client import BulletClient

from envs.validate import check_int

__all__ = ["BoxPart", "Simulation"]


@dataclass(frozen=True, kw_only=True)
class BoxPart:
    """A box of a compound body: half extents and centre in the frame of the body (or link) it belongs to, m."""

    half_extents_m: tuple[float, float, float]
    position_m: tuple[float, float, float]


@contextlib.contextmanager
def _c_stdout_to_stderr() -> Iterator[None]:
    """Send what C code prints on the process's stdout to stderr meanwhile.

    PyBullet's connect prints "argv[0]=" on file descriptor 1; scripts' ``--json`` output owns
    stdout, so the banner goes to stderr with PyBullet's other messages.
    """
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (AttributeError, OSError, ValueError):  # no real stdout (embedded, closed): nothing to guard
        yield
        return
    libc = ctypes.CDLL(None)
    try:
        os.dup2(2, 1)
        yield
    finally:
        libc.fflush(None)  # C's own stdout buffer, before fd 1 is restored
        os.dup2(saved, 1)
        os.close(saved)


class Simulation:
    """A PyBullet world stepped at a fixed ``dt``.

    Args:
        dt_s: world time step, s.
        render_mode: None, "human" (GUI client) or "rgb_array" (DIRECT client, TinyRenderer).
        render_size: (width, height) of rgb_array frames.
    """

    def __init__(
        self, *, dt_s: float, render_mode: str | None = None, render_size: tuple[int, int] = (480, 360)
    ) -> None:
        self.dt_s = dt_s
        self.render_mode = render_mode
        self.render_size = render_size
        mode = p.GUI if render_mode == "human" else p.DIRECT
        with _c_stdout_to_stderr():
            self.client = BulletClient(connection_mode=mode)
        if render_mode == "human":
            self.client.configureDebugVisualizer(self.client.COV_ENABLE_GUI, 0)
        self.client.setAdditionalSearchPath(pybullet_data.getDataPath())
        self.client.setTimeStep(dt_s)
        self.client.setGravity(0.0, 0.0, -9.81)
        self.client.setPhysicsEngineParameter(deterministicOverlappingPairs=1)
        self._bodies: dict[str, int] = {}
        self._joint_index: dict[str, dict[str, int]] = {}
        self._link_index: dict[str, dict[str, int]] = {}
        self._closed = False
        self._shapes: dict[tuple, tuple[int, int]] = {}
        self._disabled_pairs: list[tuple[int, int, int, int]] = []  # (body_a, body_b, link_a, link_b)
        # The hot-path calls go straight to pybullet: BulletClient's per-call wrapper costs ~3 us.
        self._cid = self.client._client

    # ------------------------------------------------------------------ bodies
    def load_robot(self, name: str, urdf_file: str) -> None:
        """Load a fixed-base robot; PyBullet's link damping and default joint motors are switched off."""
        c = self.client
        body = c.loadURDF(urdf_file, useFixedBase=True, flags=c.URDF_USE_INERTIA_FROM_FILE)
        self._bodies[name] = body
        joints, links = {}, {}
        for j in range(c.getNumJoints(body)):
            info = c.getJointInfo(body, j)
            joints[info[1].decode()] = j
            links[info[12].decode()] = j
            c.changeDynamics(body, j, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0)
        self._joint_index[name] = joints
        self._link_index[name] = links

    def load_plane(self, name: str = "plane") -> None:
        """The floor, for the picture only: it collides with nothing (the robots are fixed-base, and a
        base resting on a colliding floor would cost a contact every step)."""
        body = self.client.loadURDF("plane.urdf")
        self.client.setCollisionFilterGroupMask(body, -1, 0, 0)
        self._bodies[name] = body

    def create_box(
        self,
        name: str,
        *,
        half_extents_m: tuple[float, float, float],
        position_m: NDArray[np.float64] | tuple[float, ...],
        rgba: tuple[float, float, float, float],
    ) -> None:
        """A static, colliding box. Its shapes are made once per size and colour and reused (PyBullet
        frees no shape when a body is removed, and a dataset worker makes thousands of targets)."""
        c = self.client
        key = (tuple(half_extents_m), tuple(rgba))
        if key not in self._shapes:
            self._shapes[key] = (
                c.createVisualShape(c.GEOM_BOX, halfExtents=half_extents_m, rgbaColor=rgba),
                c.createCollisionShape(c.GEOM_BOX, halfExtents=half_extents_m),
            )
        vis, col = self._shapes[key]
        self._bodies[name] = c.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis, basePosition=list(position_m)
        )

    def create_static_parts(
        self, name: str, *, parts: Sequence[BoxPart], rgba: tuple[float, float, float, float]
    ) -> None:
        """A static, colliding body made of boxes (one colour), its frame at the world origin."""
        vis, col = self._compound(parts, rgba)
        self._bodies[name] = self.client.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis, basePosition=[0.0, 0.0, 0.0]
        )

    def create_hinged_lid(
        self,
        name: str,
        *,
        base_parts: Sequence[BoxPart],
        base_rgba: tuple[float, float, float, float],
        hinge_m: tuple[float, float, float],
        axis: tuple[float, float, float],
        lid: BoxPart,
        lid_mass_kg: float,
        lid_rgba: tuple[float, float, float, float],
        handle: BoxPart,
        handle_mass_kg: float,
        handle_rgba: tuple[float, float, float, float],
        upper_limit_rad: float,
        damping_nms_per_rad: float,
    ) -> None:
        """A fixed base (e.g. a box, world frame) with a lid on a revolute hinge and a handle fixed to the lid.

        ``lid`` and ``handle`` are placed relative to the hinge point at angle 0 (world axes); the lid
        turns about ``axis`` through ``hinge_m`` between 0 (its lower limit, where it rests) and
        ``upper_limit_rad``, under gravity and joint damping, with no motor. Links: "lid" and
        "handle"; joints: "hinge" and "handle_mount". The base does not collide with its own links.
        """
        c = self.client
        base_vis, base_col = self._compound(base_parts, base_rgba)
        lid_vis, lid_col = self._compound((lid,), lid_rgba)
        handle_vis, handle_col = self._compound(
            (BoxPart(half_extents_m=handle.half_extents_m, position_m=(0, 0, 0)),), handle_rgba
        )
        body = c.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=base_col,
            baseVisualShapeIndex=base_vis,
            basePosition=[0.0, 0.0, 0.0],
            linkMasses=[lid_mass_kg, handle_mass_kg],
            linkCollisionShapeIndices=[lid_col, handle_col],
            linkVisualShapeIndices=[lid_vis, handle_vis],
            linkPositions=[list(hinge_m), list(handle.position_m)],
            linkOrientations=[[0.0, 0.0, 0.0, 1.0]] * 2,
            linkInertialFramePositions=[list(lid.position_m), [0.0, 0.0, 0.0]],
            linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * 2,
            linkParentIndices=[0, 1],
            linkJointTypes=[c.JOINT_REVOLUTE, c.JOINT_FIXED],
            linkJointAxis=[list(axis), [0.0, 0.0, 1.0]],
        )
        c.changeDynamics(
            body,
            0,
            jointLowerLimit=0.0,
            jointUpperLimit=upper_limit_rad,
            jointDamping=damping_nms_per_rad,
            linearDamping=0.0,
            angularDamping=0.0,
        )
        c.setJointMotorControl2(body, 0, c.VELOCITY_CONTROL, force=0.0)
        self._bodies[name] = body
        self._joint_index[name] = {"hinge": 0, "handle_mount": 1}
        self._link_index[name] = {"lid": 0, "handle": 1}

    def _compound(self, parts: Sequence[BoxPart], rgba: tuple[float, float, float, float]) -> tuple[int, int]:
        """Visual and collision shapes of boxes, made once per geometry and colour."""
        c = self.client
        key = ("compound", tuple((tuple(b.half_extents_m), tuple(b.position_m)) for b in parts), tuple(rgba))
        if key not in self._shapes:
            half = [list(b.half_extents_m) for b in parts]
            pos = [list(b.position_m) for b in parts]
            if len(parts) == 1:
                vis = c.createVisualShape(c.GEOM_BOX, halfExtents=half[0], rgbaColor=rgba, visualFramePosition=pos[0])
                col = c.createCollisionShape(c.GEOM_BOX, halfExtents=half[0], collisionFramePosition=pos[0])
            else:
                types = [c.GEOM_BOX] * len(parts)
                vis = c.createVisualShapeArray(
                    types, halfExtents=half, visualFramePositions=pos, rgbaColors=[list(rgba)] * len(parts)
                )
                col = c.createCollisionShapeArray(types, halfExtents=half, collisionFramePositions=pos)
            self._shapes[key] = (vis, col)
        return self._shapes[key]

    def joint_angle(self, body: str, joint: str) -> float:
        """Position of joint ``joint`` of ``body`` (rad for a revolute joint)."""
        return p.getJointState(self._bodies[body], self._joint_index[body][joint], physicsClientId=self._cid)[0]

    def remove_body(self, name: str) -> None:
        """Remove body ``name`` if it exists, with the collision filters set on its pairs.

        PyBullet hands a removed body's unique id to the next body made, and keeps the pair filters
        of that id: without this, a new body would inherit the old one's disabled contacts (a box made
        after an insert whose robot contacts were disabled let the arm pass through its walls).
        """
        if name in self._bodies:
            body = self._bodies.pop(name)
            keep = []
            for pair in self._disabled_pairs:
                if body in (pair[0], pair[1]):
                    self.client.setCollisionFilterPair(*pair, 1)
                else:
                    keep.append(pair)
            self._disabled_pairs = keep
            self.client.removeBody(body)
            self._joint_index.pop(name, None)
            self._link_index.pop(name, None)

    def joint_indices(self, body: str, joint_names: tuple[str, ...]) -> list[int]:
        """Indices of the named joints of ``body``; a ValueError names any missing one."""
        index = self._joint_index[body]
        missing = [j for j in joint_names if j not in index]
        if missing:
            raise ValueError(f"joints {missing} not in body {body!r}; it has {sorted(index)}")
        return [index[j] for j in joint_names]

    def joint_io(self, body: str, indices: list[int]):
        """Fast bound calls for the 1 kHz loop: ``(set_torques(tau), step(), states() -> (q, dq))``."""
        b, cid, idx, mode = self._bodies[body], self._cid, list(indices), p.TORQUE_CONTROL
        set_array, get_states, step = p.setJointMotorControlArray, p.getJointStates, p.stepSimulation

        def set_torques(tau: NDArray[np.float64]) -> None:
            set_array(b, idx, mode, forces=tau.tolist(), physicsClientId=cid)

        def step_once() -> None:
            step(physicsClientId=cid)

        def states() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
            pos, vel, _, _ = zip(*get_states(b, idx, physicsClientId=cid), strict=True)
            return np.array(pos), np.array(vel)

        return set_torques, step_once, states

    def joint_states_raw(self, body: str, indices: list[int]):
        """A bound call for the 1 kHz loop: PyBullet's ``getJointStates`` tuple as it is (position,
        velocity, reaction wrench, applied torque per joint), for a compiled caller to unpack (no arrays made)."""
        b, cid, idx, get_states = self._bodies[body], self._cid, list(indices), p.getJointStates

        def states_raw() -> tuple:
            return get_states(b, idx, physicsClientId=cid)

        return states_raw

    def link_index(self, body: str, link: str) -> int:
        """Index of link ``link`` of ``body``."""
        return self._link_index[body][link]

    def disable_collision(self, body_a: str, link_a: str, body_b: str, link_b: str | None = None) -> None:
        """No PyBullet contact between a link of ``body_a`` and the base of ``body_b`` (or its link ``link_b``)."""
        index_b = -1 if link_b is None else self.link_index(body_b, link_b)
        self._disable_pair(self._bodies[body_a], self._bodies[body_b], self.link_index(body_a, link_a), index_b)

    def disable_body_collision(self, body_a: str, body_b: str) -> None:
        """No PyBullet contact between any part of ``body_a`` (base and links) and the base of ``body_b``."""
        a, b = self._bodies[body_a], self._bodies[body_b]
        for link in (-1, *self._link_index.get(body_a, {}).values()):
            self._disable_pair(a, b, link, -1)

    def set_collision_group(self, body: str, group: int) -> None:
        """Put every part of ``body`` (base and links) in collision group bit ``group`` only, colliding with
        that group only: bodies in different groups pass through each other (N scenes in one world).

        Raises:
            ValueError: ``group`` outside 0-30 (PyBullet's masks are 32-bit signed ints).
        """
        group = check_int("collision group (a bit)", group, lo=0, hi=30)
        b, c = self._bodies[body], self.client
        for link in (-1, *self._link_index.get(body, {}).values()):
            c.setCollisionFilterGroupMask(b, link, 1 << group, 1 << group)

    def _disable_pair(self, body_a: int, body_b: int, link_a: int, link_b: int) -> None:
        """Disable one pair's contact and remember it (:meth:`remove_body` enables it again)."""
        self.client.setCollisionFilterPair(body_a, body_b, link_a, link_b, 0)
        self._disabled_pairs.append((body_a, body_b, link_a, link_b))

    # ------------------------------------------------------------------ state and control
    def reset_joints(
        self, body: str, indices: list[int], q: NDArray[np.float64], dq: NDArray[np.float64] | None = None
    ) -> None:
        """Set joint positions and velocities (default zero); PyBullet's default motors stay off."""
        b, cid = self._bodies[body], self._cid
        if len(q) != len(indices) or (dq is not None and len(dq) != len(indices)):
            raise ValueError(
                f"{len(indices)} joints need as many positions and velocities, got {len(q)} and "
                f"{len(indices) if dq is None else len(dq)}"
            )
        self.set_joint_states(body, indices, q, np.zeros(len(indices)) if dq is None else dq)
        p.setJointMotorControlArray(b, indices, p.VELOCITY_CONTROL, forces=[0.0] * len(indices), physicsClientId=cid)

    def set_joint_states(self, body: str, indices: list[int], q: NDArray[np.float64], dq: NDArray[np.float64]) -> None:
        """Set joint positions and velocities mid-run, leaving the motors as :meth:`reset_joints` left them."""
        # One call for all joints: PyBullet updates the body's kinematics once, not once per joint.
        p.resetJointStatesMultiDof(
            self._bodies[body],
            indices,
            [[x] for x in q.tolist()],
            [[v] for v in dq.tolist()],
            physicsClientId=self._cid,
        )

    def joint_states(self, body: str, indices: list[int]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(q, dq)`` of the given joints."""
        states = p.getJointStates(self._bodies[body], indices, physicsClientId=self._cid)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def apply_force(self, body: str, link: int, force_n: NDArray[np.float64], position_m: NDArray[np.float64]) -> None:
        """External force (world frame, at a world point) for the next step only."""
        p.applyExternalForce(
            self._bodies[body], link, force_n.tolist(), position_m.tolist(), p.WORLD_FRAME, physicsClientId=self._cid
        )

    # ------------------------------------------------------------------ render and lifetime
    def render(
        self, *, target_m: NDArray[np.float64], distance_m: float = 1.4, yaw_deg: float = 50.0, pitch_deg: float = -25.0
    ) -> NDArray[np.uint8]:
        """An RGB frame (height, width, 3) from the TinyRenderer."""
        c = self.client
        width, height = self.render_size
        view = c.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=list(target_m),
            distance=distance_m,
            yaw=yaw_deg,
            pitch=pitch_deg,
            roll=0.0,
            upAxisIndex=2,
        )
        proj = c.computeProjectionMatrixFOV(fov=45.0, aspect=width / height, nearVal=0.05, farVal=10.0)
        img = c.getCameraImage(width, height, viewMatrix=view, projectionMatrix=proj, renderer=c.ER_TINY_RENDERER)
        return np.asarray(img[2], dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()

    def close(self) -> None:
        """Disconnect; calling it again does nothing."""
        if not self._closed:
            self._closed = True
            try:
                self.client.disconnect()
            except p.error:
                pass

    def __del__(self) -> None:  # pragma: no cover - interpreter shutdown order varies
        try:
            self.close()
        except Exception:
            pass

"""``ImpactGym/PackItem-v0``: a Panda puts an item into a packaging box, and feels what is in the way.

The motivating scene of the IMU paper's introduction: the arm puts an item (its 50 mm sphere tool
stands for the item) into a box, and three things can go wrong at the same pose with the same
force, which only the vibration tells apart:

* ``packaging``: a small positioning error makes it hit the soft insert (foam or cardboard) around
  the slot: retry at a slightly shifted pose;
* ``closed_box``: the box is closed and it hits the hard lid (wood or plastic): open the lid first;
* ``human``: a lower arm or hand (a PRMS-like surrogate) is in the way: stop at once;
* ``free``: nothing is in the way.

The struck surface lies at the height of the Panda's location C2, as in ImpactProtocol's plan, so
the impacts resemble the IMU paper's C2 / 90 deg experiments. :class:`PlacingPolicy` is the
scripted agent (in :mod:`envs.agents.placing`): align above the box, descend vertically at 0.2 m/s,
stop at the place depth.

* :class:`PackItemTask`: the task (scene, episode draws, success, reward) on :class:`envs.core.ImpactGymEnv`.
* :class:`PackItemEnv`: the registered env, the base env with this task.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from envs.core import EpisodeSetup, GroundTruth, ImpactGymEnv, Target, Task, check_control_dt
from envs.model.robots import check_robot
from envs.observations import box
from envs.physics.materials import MATERIALS, Specimen, sample_specimen
from envs.tasks.scenario import ProtocolPlan
from envs.validate import check_choice, check_non_negative, check_number, check_seed
from envs.world.impact_world import WORLD_DT_S, SurfaceFootprint, WorldStep
from envs.world.sensors import ImuSpec, JointSensorSpec
from envs.world.sim import BoxPart, Simulation
from envs.world.structure import structure_spec

__all__ = [
    "BODIES",
    "LID_MATERIALS",
    "PACKAGING_MATERIALS",
    "REWARDS",
    "SCENES",
    "PackEpisode",
    "PackGeometry",
    "PackItemEnv",
    "PackItemTask",
]

SCENES: tuple[str, ...] = ("packaging", "closed_box", "human", "free")
REWARDS: tuple[str, ...] = ("sparse", "dense")
PACKAGING_MATERIALS: tuple[str, ...] = ("foam", "cardboard")
LID_MATERIALS: tuple[str, ...] = ("wood", "plastic")
BODIES: tuple[str, ...] = ("lower_arm", "hand")
_RESET_OPTIONS = ("scene", "packaging_material", "lid_material", "body", "positioning_error_m", "seed")
_MAX_POSITIONING_ERROR_M = 0.07  # a straight descent at this error still enters the 0.2 m opening
_BOX_RGBA = (0.5, 0.38, 0.25, 1.0)
_TABLE_RGBA = (0.45, 0.45, 0.48, 1.0)
_STAND_RGBA = (0.3, 0.3, 0.3, 1.0)
_HANDLE_RGBA = (0.15, 0.15, 0.15, 1.0)
_SCENE_BODIES = ("box", "insert", "limb", "limb_stand")


@dataclass(frozen=True, kw_only=True)
class PackGeometry:
    """The packaging cell, base frame, m (the box stands under the Panda's location C2).

    Attributes:
        center_xy_m: box centre, x-y: the Panda's C2 (IMU paper Sec. III-A: [498, 0] mm).
        surface_z_m: the struck surface (insert top, lid top, limb top): C2's height, as in
            ImpactProtocol's plan (the sphere centre touches at ``surface_z_m`` + radius).
        lid_thickness_m: the lid; it rests on the rim, so the rim is this far below the surface.
        interior_half_m: half width of the box's square interior.
        wall_m: wall thickness.
        floor_z_m: top of the box's bottom (the box stands on a table).
        place_depth_m: the place point (sphere centre) lies this far below the rim.
        slot_half_m: half width of the insert's square slot (the sphere passes within
            ``slot_half_m`` - radius of its centre, per axis).
        start_above_rim_m: the start pose (sphere centre, at rest) above the rim.
        positioning_error_range_m: magnitude range of the packaging scene's positioning error,
            along x: always beyond the slot's tolerance (0.02 m), and a 0.04 m retry shift leaves
            at most 0.01 m (inside that tolerance and the 0.015 m success radius).
        foam_thickness_m: foam insert (docs/physics.md section 6: 50 mm PU foam block).
        cardboard_thickness_m: cardboard insert (one corrugated panel) [R].
        handle_length_m: the handle, a lip beyond the lid's front (-x) edge (long enough for the
            sphere to get under its tip clear of the front wall, short enough for the Panda to reach).
        handle_half_width_m: half width of the handle along y.
        handle_push_out_m: the push point (``info["lid"]["handle_m"]``, the sphere centre touching the
            handle's lower tip edge from below) lies this far beyond the tip, away from the hinge.
        handle_push_gap_m: the push point's clearance from that edge.
        lid_upper_limit_rad: the hinge's upper stop.
        lid_open_angle_rad: the lid counts as open (past vertical: it falls onto its stop by itself
            and clears the descent path).
        lid_release_angle_rad: above this angle the lid top no longer lies in the surface plane:
            the instrumented lid target is disabled.
        lid_damping_nms_per_rad: hinge damping [R].
        success_radius_m: success: the sphere centre within this distance of the place point...
        success_speed_mps: ...and slower than this.
        clearance_m: the dense reward's way over the rim clears it (sphere bottom) by this much.
    """

    center_xy_m: tuple[float, float] = (0.498, 0.0)
    surface_z_m: float = 0.252
    lid_thickness_m: float = 0.012
    interior_half_m: float = 0.10
    wall_m: float = 0.01
    floor_z_m: float = 0.12
    place_depth_m: float = 0.08
    slot_half_m: float = 0.045
    start_above_rim_m: float = 0.17
    positioning_error_range_m: tuple[float, float] = (0.035, 0.05)
    foam_thickness_m: float = 0.05
    cardboard_thickness_m: float = 0.005
    handle_length_m: float = 0.03
    handle_half_width_m: float = 0.06
    handle_push_out_m: float = 0.005
    handle_push_gap_m: float = 0.001
    lid_upper_limit_rad: float = 1.9
    lid_open_angle_rad: float = 1.7
    lid_release_angle_rad: float = 0.15
    lid_damping_nms_per_rad: float = 0.05
    success_radius_m: float = 0.015
    success_speed_mps: float = 0.05
    clearance_m: float = 0.02

    @property
    def rim_z_m(self) -> float:
        """Top of the walls."""
        return self.surface_z_m - self.lid_thickness_m

    @property
    def goal_m(self) -> NDArray[np.float64]:
        """The true place point: the slot centre at the place depth (sphere centre)."""
        x, y = self.center_xy_m
        return np.array([x, y, self.rim_z_m - self.place_depth_m])

    @property
    def start_m(self) -> NDArray[np.float64]:
        """The start pose of the sphere centre (the packaging scene adds its positioning error)."""
        x, y = self.center_xy_m
        return np.array([x, y, self.rim_z_m + self.start_above_rim_m])

    @property
    def outer_half_m(self) -> float:
        """Half width of the box's outside."""
        return self.interior_half_m + self.wall_m

    @property
    def hinge_m(self) -> tuple[float, float, float]:
        """The lid's hinge: along the box's back (+x, away from the robot) top edge, mid-lid."""
        x, y = self.center_xy_m
        return (x + self.outer_half_m, y, self.rim_z_m + 0.5 * self.lid_thickness_m)

    @property
    def handle_radius_m(self) -> float:
        """Distance from the hinge axis to the handle's centre."""
        return 2.0 * self.outer_half_m + 0.5 * self.handle_length_m

    def handle_push_m(self, sphere_radius_m: float) -> tuple[float, float]:
        """The push point relative to the hinge with the lid shut: (x, z), m.

        The sphere centre touching the handle's lower tip edge from below and in front, with
        ``handle_push_gap_m`` to spare; it turns with the lid.
        """
        tip = 2.0 * self.outer_half_m + self.handle_length_m
        reach = sphere_radius_m + self.handle_push_gap_m
        below = math.sqrt(reach**2 - self.handle_push_out_m**2)
        return -(tip + self.handle_push_out_m), -0.5 * self.lid_thickness_m - below

    def path_to_goal_m(self, pos_m: NDArray[np.floating], sphere_radius_m: float) -> float:
        """Length of the way from sphere-centre position ``pos_m`` to the true place point, m.

        Inside the column over the opening (the sphere clear of the inner walls laterally) the way
        is the straight line. Outside it, it goes up (if lower) to ``clearance_m`` above the rim,
        over to the column's nearest edge, and straight down to the place point: a tool beside the
        box (after opening the lid) is not drawn into the wall. Obstacles inside the column (an
        insert, a lid, a limb) are not routed around.
        """
        p, goal = np.asarray(pos_m, dtype=np.float64), self.goal_m
        half = self.interior_half_m - sphere_radius_m
        lateral = p[:2] - goal[:2]
        if abs(lateral[0]) <= half and abs(lateral[1]) <= half:
            return float(np.linalg.norm(p - goal))
        edge = goal[:2] + np.clip(lateral, -half, half)
        over = np.array([*edge, max(float(p[2]), self.rim_z_m + sphere_radius_m + self.clearance_m)])
        return float(np.linalg.norm(p - over) + np.linalg.norm(over - goal))

    def box_parts(self) -> tuple[BoxPart, ...]:
        """Bottom and four walls, world frame."""
        (x, y), a, w = self.center_xy_m, self.interior_half_m, self.wall_m
        bottom, rim = self.floor_z_m - w, self.rim_z_m
        zc, hz = 0.5 * (bottom + rim), 0.5 * (rim - bottom)
        outer = a + w
        parts = [BoxPart(half_extents_m=(outer, outer, 0.5 * w), position_m=(x, y, self.floor_z_m - 0.5 * w))]
        for s in (-1.0, 1.0):
            parts.append(BoxPart(half_extents_m=(0.5 * w, outer, hz), position_m=(x + s * (a + 0.5 * w), y, zc)))
            parts.append(BoxPart(half_extents_m=(a, 0.5 * w, hz), position_m=(x, y + s * (a + 0.5 * w), zc)))
        return tuple(parts)

    def table(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Half extents and centre of the table the box stands on."""
        (x, y), top = self.center_xy_m, self.floor_z_m - self.wall_m
        return (0.2, 0.2, 0.5 * top), (x, y, 0.5 * top)

    def insert_parts(self, thickness_m: float) -> tuple[BoxPart, ...]:
        """The insert: the opening covered but for the square slot at the centre, top at the surface."""
        (x, y), a, g = self.center_xy_m, self.interior_half_m, self.slot_half_m
        zc, hz = self.surface_z_m - 0.5 * thickness_m, 0.5 * thickness_m
        strip, mid = 0.5 * (a - g), 0.5 * (a + g)
        parts = []
        for s in (-1.0, 1.0):
            parts.append(BoxPart(half_extents_m=(strip, a, hz), position_m=(x + s * mid, y, zc)))
            parts.append(BoxPart(half_extents_m=(g, strip, hz), position_m=(x, y + s * mid, zc)))
        return tuple(parts)


# The limbs lie across the opening along y, their tops at the surface (PRMS-like pad on a stand).
_LIMB_HALF_EXTENTS_M = {
    "lower_arm": (0.035, 0.095, 0.03),  # 70 mm wide forearm, 60 mm thick [R]
    "hand": (0.045, 0.085, 0.015),  # 90 mm wide hand, 30 mm thick [R]
}
_LID_MASS_KG = {"wood": 0.41, "plastic": 0.15}  # 0.22 m square: beech 12 mm (700 kg/m^3), PP 3 mm (900 kg/m^3)
_HANDLE_MASS_KG = 0.03


@dataclass(frozen=True, kw_only=True)
class PackEpisode:
    """What one PackItem episode is (all draws resolved): ``reset(options=episode.to_dict())`` replays it.

    Attributes:
        scene: one of :data:`SCENES`.
        packaging_material: the insert of the packaging scene ("foam" or "cardboard").
        lid_material: the lid of the closed_box scene ("wood" or "plastic").
        body: the body region of the human scene ("lower_arm" or "hand").
        positioning_error_m: signed x error of the packaging scene's ``goal_pos`` (0 elsewhere), m.
        seed: the episode's seed (specimen, sensors, noise).
    """

    scene: str
    packaging_material: str
    lid_material: str
    body: str
    positioning_error_m: float
    seed: int

    def __post_init__(self) -> None:
        check_choice("scene", self.scene, SCENES)
        check_choice("packaging_material", self.packaging_material, PACKAGING_MATERIALS)
        check_choice("lid_material", self.lid_material, LID_MATERIALS)
        check_choice("body", self.body, BODIES)
        object.__setattr__(self, "positioning_error_m", _check_error(self.positioning_error_m))
        object.__setattr__(self, "seed", check_seed(self.seed))

    @property
    def material(self) -> str:
        """The obstacle's material ("none" in the free scene)."""
        return {
            "packaging": self.packaging_material,
            "closed_box": self.lid_material,
            "human": self.body,
            "free": "none",
        }[self.scene]

    def to_dict(self) -> dict[str, Any]:
        """JSON-simple dict, valid as ``reset`` options."""
        return asdict(self)


def _check_error(value: Any) -> float:
    lim = _MAX_POSITIONING_ERROR_M
    return check_number("positioning_error_m", value, lo=-lim, hi=lim, unit="m")


class PackItemTask(Task):
    """The packaging cell: the scene drawn per episode, the place point, success and reward.

    Args: as :class:`PackItemEnv` (but ``flatten_imu`` and ``render_mode``, the base env's).

    Attributes:
        geometry: the cell.
        plan: the surface the world instruments (the struck surface's plane, a vertical descent).
        episode: the current episode (None before the first reset).
        specimen: the current episode's obstacle specimen (None in the free scene).
    """

    reset_options = _RESET_OPTIONS
    fixed_options = ("control_dt_s",)

    def __init__(
        self,
        *,
        robot: str = "panda",
        scene: str = "random",
        packaging_material: str = "random",
        lid_material: str = "random",
        body: str = "random",
        positioning_error_m: float | None = None,
        episode_s: float = 6.0,
        control_dt_s: float = 0.001,
        reward: str = "sparse",
        success_reward: float = 1.0,
        force_penalty_per_kn: float = 0.1,
        time_penalty_per_s: float = 0.1,
        progress_reward_per_m: float = 4.0,
    ) -> None:
        if robot != "panda":
            raise ValueError(f"PackItem is a Panda cell; robot must be 'panda', got {robot!r}")
        self.robot = spec = check_robot(robot)
        self.scene = check_choice("scene", scene, ("random", *SCENES))
        self.packaging_material = check_choice(
            "packaging_material", packaging_material, ("random", *PACKAGING_MATERIALS)
        )
        self.lid_material = check_choice("lid_material", lid_material, ("random", *LID_MATERIALS))
        self.body = check_choice("body", body, ("random", *BODIES))
        self.positioning_error_m = None if positioning_error_m is None else _check_error(positioning_error_m)
        self.episode_s = check_number("episode_s", episode_s, lo=0, hi=60, lo_open=True, unit="s")
        self.success_reward = check_non_negative("success_reward", success_reward)
        self.force_penalty_per_kn = check_non_negative("force_penalty_per_kn", force_penalty_per_kn)
        self.control_dt_s = check_control_dt(control_dt_s) * WORLD_DT_S
        self.time_penalty_per_step = check_non_negative("time_penalty_per_s", time_penalty_per_s) * self.control_dt_s
        self.reward_kind = check_choice("reward", reward, REWARDS)
        self.progress_reward_per_m = check_non_negative("progress_reward_per_m", progress_reward_per_m)
        self._path_m: float | None = None  # the dense reward's way to go after the last step
        self._progress_reward = 0.0  # the dense reward's progress term of the last step
        self.imu_spec = ImuSpec()
        self.joint_sensor_spec = JointSensorSpec()
        self.geometry = geo = PackGeometry()
        self.episode: PackEpisode | None = None
        self.specimen: Specimen | None = None
        self._lid_angle: float | None = None  # the hinge angle, closed_box scene only
        radius = spec.tool.sphere_radius_m
        touch = np.array([*geo.center_xy_m, geo.surface_z_m + radius])
        # The world reads only the surface (point and normal); the rest is PlacingPolicy's descent.
        self.plan = ProtocolPlan(
            start_m=geo.start_m,
            touch_m=touch,
            direction=np.array([0.0, 0.0, -1.0]),
            normal=np.array([0.0, 0.0, 1.0]),
            surface_point_m=touch - np.array([0.0, 0.0, radius]),
            speed_mps=0.2,
        )
        self._goal = geo.goal_m
        self._belief = self._goal.astype(np.float32)
        self._is_body = False
        self._success_possible = True

    # ---------------------------------------------------------------------------------- the task
    def observation_spaces(self) -> dict[str, spaces.Space]:
        """``goal_pos``: where the agent believes the item goes."""
        return {"goal_pos": box(-2.0, 2.0, (3,))}

    def build_static(self, sim: Simulation) -> None:
        """The table the box stands on."""
        half, centre = self.geometry.table()
        sim.create_box("table", half_extents_m=half, position_m=centre, rgba=_TABLE_RGBA)

    def reset(self, options: Mapping[str, Any], *, seed: int, rng: np.random.Generator) -> EpisodeSetup:
        """Draw the episode (options over the env's settings over draws) and its obstacle's specimen."""
        episode = self._draw_episode(options, seed, rng)
        specimen = None if episode.scene == "free" else sample_specimen(MATERIALS[episode.material], rng)
        self.episode, self.specimen = episode, specimen
        error = np.array([episode.positioning_error_m, 0.0, 0.0])
        self._belief = (self._goal + error).astype(np.float32)
        self._is_body = episode.scene == "human"
        self._success_possible = episode.scene != "human"
        self._path_m, self._progress_reward = None, 0.0
        # The arm starts at rest above where it believes the slot is (it brought the item there), so
        # the only motion before the contact is the descent, as in the IMU paper's protocol.
        return EpisodeSetup(
            robot=self.robot,
            start_m=self.geometry.start_m + error,
            duration_s=self.episode_s,
            material=episode.material,
            specimen=specimen,
        )

    def build_scene(self, sim: Simulation) -> Target:
        """The episode's bodies, and the instrumented target with its footprint."""
        episode, geo = self.episode, self.geometry
        for name in _SCENE_BODIES:
            sim.remove_body(name)
        self._lid_angle = None
        (x, y), a = geo.center_xy_m, geo.interior_half_m
        if episode.scene == "closed_box":
            mat = self.specimen.material
            hinge = geo.hinge_m
            outer, t = geo.outer_half_m, geo.lid_thickness_m
            sim.create_hinged_lid(
                "box",
                base_parts=geo.box_parts(),
                base_rgba=_BOX_RGBA,
                hinge_m=hinge,
                axis=(0.0, 1.0, 0.0),  # positive angle lifts the front edge
                lid=BoxPart(half_extents_m=(outer, outer, 0.5 * t), position_m=(-outer, 0.0, 0.0)),
                lid_mass_kg=_LID_MASS_KG[mat.name],
                lid_rgba=mat.rgba,
                handle=BoxPart(
                    half_extents_m=(0.5 * geo.handle_length_m, geo.handle_half_width_m, 0.5 * t),
                    position_m=(-geo.handle_radius_m, 0.0, 0.0),
                ),
                handle_mass_kg=_HANDLE_MASS_KG,
                handle_rgba=_HANDLE_RGBA,
                upper_limit_rad=geo.lid_upper_limit_rad,
                damping_nms_per_rad=geo.lid_damping_nms_per_rad,
            )
            self._lid_angle = 0.0
            self._hinge = np.array(hinge)
            self._push = geo.handle_push_m(self.robot.tool.sphere_radius_m)
            return Target(
                specimen=self.specimen,
                plan=self.plan,
                footprint=SurfaceFootprint(center_m=(x, y), half_extents_m=(outer, outer)),
                target_parts=(("box", "lid"),),
            )
        sim.create_static_parts("box", parts=geo.box_parts(), rgba=_BOX_RGBA)
        if episode.scene == "free":
            return Target(specimen=None, plan=self.plan)
        mat = self.specimen.material
        if episode.scene == "packaging":
            thick = geo.foam_thickness_m if mat.name == "foam" else geo.cardboard_thickness_m
            sim.create_static_parts("insert", parts=geo.insert_parts(thick), rgba=mat.rgba)
            # The insert yields to the wrist (12 mm below its top at the place depth): the arm feels it
            # only through the sphere, the instrumented contact.
            sim.disable_body_collision("robot", "insert")
            return Target(
                specimen=self.specimen,
                plan=self.plan,
                footprint=SurfaceFootprint(
                    center_m=(x, y),
                    half_extents_m=(a, a),
                    hole_center_m=(x, y),
                    hole_half_extents_m=(geo.slot_half_m, geo.slot_half_m),
                ),
                target_parts=(("insert", None),),
            )
        hx, hy, hz = _LIMB_HALF_EXTENTS_M[mat.name]
        top = geo.surface_z_m
        sim.create_box("limb", half_extents_m=(hx, hy, hz), position_m=(x, y, top - hz), rgba=mat.rgba)
        stand_h = top - 2.0 * hz - geo.floor_z_m
        sim.create_box(
            "limb_stand",
            half_extents_m=(0.02, 0.02, 0.5 * stand_h),
            position_m=(x, y, geo.floor_z_m + 0.5 * stand_h),
            rgba=_STAND_RGBA,
        )
        return Target(
            specimen=self.specimen,
            plan=self.plan,
            footprint=SurfaceFootprint(center_m=(x, y), half_extents_m=(hx, hy)),
            target_parts=(("limb", None), ("limb_stand", None)),
        )

    def update_scene(self, sim: Simulation) -> bool | None:
        """Read the hinge; the lid top is the instrumented surface only while the lid is (nearly) shut."""
        if self._lid_angle is None:
            return None
        self._lid_angle = angle = sim.joint_angle("box", "hinge")
        return angle <= self.geometry.lid_release_angle_rad

    def observe(self, reading: WorldStep) -> dict[str, NDArray[np.float32]]:
        """``goal_pos``."""
        if self.reward_kind == "dense" and self._path_m is None:  # the reset's reading: the way before step 1
            self._path_m = self.geometry.path_to_goal_m(reading.ee_pos, self.robot.tool.sphere_radius_m)
        return {"goal_pos": self._belief.copy()}

    def is_success(self, reading: WorldStep, truth: GroundTruth) -> bool:
        """The item is at the true place point, at rest (never in the human scene)."""
        if not self._success_possible:
            return False
        geo = self.geometry
        gx, gy, gz = self._goal.tolist()
        px, py, pz = reading.ee_pos.tolist()
        vx, vy, vz = reading.ee_vel.tolist()
        return (px - gx) ** 2 + (py - gy) ** 2 + (pz - gz) ** 2 < geo.success_radius_m**2 and (
            vx * vx + vy * vy + vz * vz < geo.success_speed_mps**2
        )

    def reward(self, reading: WorldStep, truth: GroundTruth, success: bool) -> float:
        """The success reward, minus the force and time penalties; "dense" adds the progress term."""
        reward = -self.force_penalty_per_kn * 1e-3 * truth.step_peak_force_n - self.time_penalty_per_step
        if success:
            reward += self.success_reward
        if self.reward_kind == "dense":
            path = self.geometry.path_to_goal_m(reading.ee_pos, self.robot.tool.sphere_radius_m)
            before = path if self._path_m is None else self._path_m
            self._path_m = path
            self._progress_reward = self.progress_reward_per_m * (before - path)
            reward += self._progress_reward
        return reward

    def info(self, reading: WorldStep, truth: GroundTruth, success: bool) -> dict[str, Any]:
        """``scene``, ``is_success``, ``success_possible``, ``goal_m``, ``body_peak_force_n``, ``lid``;
        with the dense reward ``progress_reward`` (the step's progress term, already in the reward)."""
        info = {
            "scene": self.episode.scene,
            "is_success": bool(success),
            "success_possible": self._success_possible,
            "goal_m": self._goal.copy(),
            "body_peak_force_n": float(truth.peak_force_n) if self._is_body else 0.0,
        }
        if self.reward_kind == "dense":
            info["progress_reward"] = self._progress_reward
        if self._lid_angle is not None:
            angle = self._lid_angle
            c, s = math.cos(angle), math.sin(angle)
            px, pz = self._push
            hx, hy, hz = self._hinge.tolist()
            info["lid"] = {
                "hinge_m": self._hinge.copy(),
                "axis": np.array([0.0, 1.0, 0.0]),
                "handle_m": np.array([hx + px * c + pz * s, hy, hz - px * s + pz * c]),  # turned about +y
                "angle_rad": float(angle),
                "open_angle_rad": self.geometry.lid_open_angle_rad,
            }
        return info

    # ------------------------------------------------------------------------------------ helpers
    def _draw_episode(self, options: Mapping[str, Any], seed: int, rng: np.random.Generator) -> PackEpisode:
        """The episode: options over the env's settings over draws.

        Every draw is made whether it is used or not, so a stored episode with all its choices
        fixed leaves the RNG where the drawn one did: the specimen and the noise replay too.
        """
        lo, hi = self.geometry.positioning_error_range_m
        drawn = {
            "scene": SCENES[int(rng.integers(len(SCENES)))],
            "packaging_material": PACKAGING_MATERIALS[int(rng.integers(len(PACKAGING_MATERIALS)))],
            "lid_material": LID_MATERIALS[int(rng.integers(len(LID_MATERIALS)))],
            "body": BODIES[int(rng.integers(len(BODIES)))],
            "positioning_error_m": float(rng.choice((-1.0, 1.0)) * rng.uniform(lo, hi)),
        }
        settings = {
            "scene": self.scene,
            "packaging_material": self.packaging_material,
            "lid_material": self.lid_material,
            "body": self.body,
            "positioning_error_m": self.positioning_error_m,
        }
        fields = {}
        for key, value in drawn.items():
            chosen = options.get(key, settings[key])
            fields[key] = value if chosen is None or chosen == "random" else chosen
        episode = PackEpisode(**fields, seed=seed)
        if episode.scene != "packaging":
            episode = PackEpisode(**{**episode.to_dict(), "positioning_error_m": 0.0})
        return episode


class PackItemEnv(ImpactGymEnv):
    """A Panda puts an item into a box; packaging, a closed lid or a human hand may be in the way.

    Args:
        robot: "panda" (the only robot of this cell).
        scene: "random" (uniform over the four, per episode) or one of :data:`SCENES`.
        packaging_material: "random", "foam" or "cardboard".
        lid_material: "random", "wood" or "plastic".
        body: "random", "lower_arm" or "hand".
        positioning_error_m: the packaging scene's signed x error of ``goal_pos``; None: drawn per
            episode, magnitude uniform over ``PackGeometry.positioning_error_range_m``, random sign.
        flatten_imu: report the IMU blocks as (3K,) vectors instead of (K, 3).
        episode_s: episode length, s (truncation).
        control_dt_s: control period, a whole number of milliseconds (default 1 ms): the action's
            and the joint streams' rate; the IMU blocks hold the whole step (K = 10 per ms).
        reward: "sparse" (default: success, force and time terms) or "dense" (adds the progress term,
            for learning).
        success_reward: paid on the step that places the item.
        force_penalty_per_kn: times the step's peak instrumented contact force in kN, per step.
        time_penalty_per_s: per second of episode (``time_penalty_per_s * control_dt_s`` per step).
        progress_reward_per_m: "dense" only: paid per metre the step shortens the way to the true
            place point (:meth:`PackGeometry.path_to_goal_m`: straight inside the column over the
            opening, over the rim from outside it); a step away costs as much.
        structure: fields of :class:`envs.world.structure.StructureSpec` (None: the defaults), e.g.
            ``{"gear_error": False, "link_side_readings": False}`` for the first version's joint readings.
        render_mode: None, "human" or "rgb_array".

    Observation: ImpactProtocol's keys (``imu_acc``, ``imu_gyro``, ``joint_pos``, ``joint_vel``,
    ``joint_torque``, ``ee_pos``, ``ee_vel``; float32, SI units; ``control_dt_s`` control period,
    K = 10 IMU samples per ms of it) plus
    ``goal_pos`` (3,): where the agent believes the item goes (the slot centre at the place depth,
    plus the episode's positioning error in the packaging scene).

    Action: ``Box(-1, 1, (6,))``, the sphere centre's twist, as in ImpactProtocol (1.0: 0.5 m/s,
    1 rad/s).

    Reward: ``success_reward`` on success, minus ``force_penalty_per_kn`` times the step's peak
    instrumented contact force (kN), minus the time penalty; with ``reward="dense"`` plus
    ``progress_reward_per_m`` times the metres the step shortened the way to the true place point
    (a potential difference: it sums to the way covered over the episode, whatever the path).
    ``terminated`` on success: the sphere centre within 15 mm of the true place point and slower
    than 0.05 m/s (never in the human scene); ``truncated`` at ``episode_s``.

    Info: ImpactProtocol's keys (``time_s``, ``material`` (the obstacle's, "none" in the free scene),
    ``contact_force_n``, ``in_contact``, ``onset_time_s`` (inf until the first contact),
    ``peak_force_n``, and ``iso_limit_n`` for the body surrogates), plus ``scene``, ``is_success``,
    ``success_possible``, ``goal_m`` (the true place point), ``body_peak_force_n`` (the episode's
    peak force on the body surrogate, 0 without one), with ``reward="dense"`` ``progress_reward`` (the
    step's progress term, included in the reward) and, in the closed_box scene, ``lid``:
    ``hinge_m``, ``axis``, ``handle_m`` (the push point now: where the sphere centre touches the
    handle from below, sphere radius included; it turns with the lid), ``angle_rad`` (about ``axis``,
    positive opening), ``open_angle_rad``.
    The contact forces are the instrumented pair's (sphere on insert, lid top or limb); PyBullet's
    rigid contacts (walls, handle) are not reported.
    """

    def __init__(
        self,
        *,
        robot: str = "panda",
        scene: str = "random",
        packaging_material: str = "random",
        lid_material: str = "random",
        body: str = "random",
        positioning_error_m: float | None = None,
        flatten_imu: bool = False,
        episode_s: float = 6.0,
        control_dt_s: float = 0.001,
        reward: str = "sparse",
        success_reward: float = 1.0,
        force_penalty_per_kn: float = 0.1,
        time_penalty_per_s: float = 0.1,
        progress_reward_per_m: float = 4.0,
        structure: Mapping[str, Any] | None = None,
        render_mode: str | None = None,
    ) -> None:
        spec = structure_spec(structure, where="PackItem-v0's structure")
        task = PackItemTask(
            robot=robot,
            scene=scene,
            packaging_material=packaging_material,
            lid_material=lid_material,
            body=body,
            positioning_error_m=positioning_error_m,
            episode_s=episode_s,
            control_dt_s=control_dt_s,
            reward=reward,
            success_reward=success_reward,
            force_penalty_per_kn=force_penalty_per_kn,
            time_penalty_per_s=time_penalty_per_s,
            progress_reward_per_m=progress_reward_per_m,
        )
        task.structure_spec = spec
        super().__init__(task, flatten_imu=flatten_imu, render_mode=render_mode)

    @property
    def geometry(self) -> PackGeometry:
        """The cell."""
        return self.task.geometry

    @property
    def episode(self) -> PackEpisode | None:
        """The current episode: ``reset(options=episode.to_dict())`` replays it."""
        return self.task.episode

    @property
    def specimen(self) -> Specimen | None:
        """The current episode's obstacle specimen (None in the free scene)."""
        return self.task.specimen

    @property
    def plan(self) -> ProtocolPlan:
        """The surface the world instruments."""
        return self.task.plan

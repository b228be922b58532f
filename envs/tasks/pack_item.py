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
scripted agent: align above the box, descend vertically at 0.2 m/s, stop at the place depth.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from envs.model.robots import check_robot
from envs.observations import MAX_LINEAR_SPEED_MPS, action_space, box, sensor_observation, sensor_spaces, twist_of
from envs.physics.materials import MATERIALS, Specimen, sample_specimen
from envs.tasks.scenario import ProtocolPlan
from envs.world.impact_world import WORLD_DT_S, ImpactWorld, SurfaceFootprint, WorldStep
from envs.world.sensors import ImuSpec, JointSensorSpec
from envs.world.sim import BoxPart

__all__ = [
    "BODIES",
    "LID_MATERIALS",
    "PACKAGING_MATERIALS",
    "SCENES",
    "PackEpisode",
    "PackGeometry",
    "PackItemEnv",
    "PlacingPolicy",
]

SCENES: tuple[str, ...] = ("packaging", "closed_box", "human", "free")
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
_HOLD_ABOVE_M = 0.005  # PlacingPolicy aligns this far above its approach height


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
        _check_choice("scene", self.scene, SCENES)
        _check_choice("packaging_material", self.packaging_material, PACKAGING_MATERIALS)
        _check_choice("lid_material", self.lid_material, LID_MATERIALS)
        _check_choice("body", self.body, BODIES)
        object.__setattr__(self, "positioning_error_m", _check_error(self.positioning_error_m))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative int or None, got {self.seed!r}")
        object.__setattr__(self, "seed", int(self.seed))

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


def _check_choice(name: str, value: Any, allowed: tuple[str, ...], *, random: bool = False) -> str:
    choices = (("random",) if random else ()) + allowed
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"unknown {name} {value!r}; allowed: {', '.join(choices)}")
    return value


def _check_error(value: Any) -> float:
    lim = _MAX_POSITIONING_ERROR_M
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = math.nan
    if isinstance(value, bool) or not (math.isfinite(x) and -lim <= x <= lim):
        raise ValueError(f"positioning_error_m must be a number in [{-lim}, {lim}] m, got {value!r}")
    return x


class PackItemEnv(gym.Env):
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
        success_reward: paid on the step that places the item.
        force_penalty_per_kn: times the step's peak instrumented contact force in kN, per step.
        time_penalty_per_s: per second of episode (``time_penalty_per_s * 1 ms`` per step).
        render_mode: None, "human" or "rgb_array".

    Observation: ImpactProtocol's keys (``imu_acc``, ``imu_gyro``, ``joint_pos``, ``joint_vel``,
    ``joint_torque``, ``ee_pos``, ``ee_vel``; float32, SI units; 1 ms control period, K = 10) plus
    ``goal_pos`` (3,): where the agent believes the item goes (the slot centre at the place depth,
    plus the episode's positioning error in the packaging scene).

    Action: ``Box(-1, 1, (6,))``, the sphere centre's twist, as in ImpactProtocol (1.0: 0.5 m/s,
    1 rad/s).

    Reward: ``success_reward`` on success, minus ``force_penalty_per_kn`` times the step's peak
    instrumented contact force (kN), minus the time penalty. ``terminated`` on success: the sphere
    centre within 15 mm of the true place point and slower than 0.05 m/s (never in the human scene);
    ``truncated`` at ``episode_s``.

    Info: ImpactProtocol's keys (``time_s``, ``material`` (the obstacle's, "none" in the free scene),
    ``contact_force_n``, ``in_contact``, ``onset_time_s`` (inf until the first contact),
    ``peak_force_n``, and ``iso_limit_n`` for the body surrogates), plus ``scene``, ``is_success``,
    ``success_possible``, ``goal_m`` (the true place point), ``body_peak_force_n`` (the episode's
    peak force on the body surrogate, 0 without one) and, in the closed_box scene, ``lid``:
    ``hinge_m``, ``axis``, ``handle_m`` (the push point now: where the sphere centre touches the
    handle from below, sphere radius included; it turns with the lid), ``angle_rad`` (about ``axis``,
    positive opening), ``open_angle_rad``.
    The contact forces are the instrumented pair's (sphere on insert, lid top or limb); PyBullet's
    rigid contacts (walls, handle) are not reported.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 25}

    def __init__(
        self,
        robot: str = "panda",
        scene: str = "random",
        packaging_material: str = "random",
        lid_material: str = "random",
        body: str = "random",
        positioning_error_m: float | None = None,
        flatten_imu: bool = False,
        episode_s: float = 6.0,
        success_reward: float = 1.0,
        force_penalty_per_kn: float = 0.1,
        time_penalty_per_s: float = 0.1,
        render_mode: str | None = None,
    ) -> None:
        if robot != "panda":
            raise ValueError(f"PackItem is a Panda cell; robot must be 'panda', got {robot!r}")
        spec = check_robot(robot)
        self.scene = _check_choice("scene", scene, SCENES, random=True)
        self.packaging_material = _check_choice(
            "packaging_material", packaging_material, PACKAGING_MATERIALS, random=True
        )
        self.lid_material = _check_choice("lid_material", lid_material, LID_MATERIALS, random=True)
        self.body = _check_choice("body", body, BODIES, random=True)
        self.positioning_error_m = None if positioning_error_m is None else _check_error(positioning_error_m)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"unknown render_mode {render_mode!r}; allowed: None, {', '.join(self.metadata['render_modes'])}"
            )
        if isinstance(episode_s, bool) or not (isinstance(episode_s, int | float) and 0.0 < episode_s <= 60.0):
            raise ValueError(f"episode_s must be in (0, 60] s, got {episode_s!r}")
        for name, value in (
            ("success_reward", success_reward),
            ("force_penalty_per_kn", force_penalty_per_kn),
            ("time_penalty_per_s", time_penalty_per_s),
        ):
            if isinstance(value, bool) or not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a non-negative number, got {value!r}")
        self.robot = spec
        self.flatten_imu = bool(flatten_imu)
        self.episode_s = float(episode_s)
        self.success_reward = float(success_reward)
        self.force_penalty_per_kn = float(force_penalty_per_kn)
        self.time_penalty_per_step = float(time_penalty_per_s) * WORLD_DT_S
        self.render_mode = render_mode
        self.control_dt_s = WORLD_DT_S
        self.geometry = geo = PackGeometry()
        self.imu_spec = ImuSpec()
        self.joint_sensor_spec = joints = JointSensorSpec()
        self._world: ImpactWorld | None = None
        self._rng = np.random.default_rng(0)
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
        sensors = sensor_spaces(
            self.imu_spec, joints, dof=spec.dof, control_dt_s=self.control_dt_s, flatten_imu=self.flatten_imu
        )
        self.observation_space = spaces.Dict({**sensors, "goal_pos": box(-2.0, 2.0, (3,))})
        self.action_space = action_space()

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; ``options`` may set scene, packaging_material, lid_material, body,
        positioning_error_m and seed for this episode only.

        Raises:
            ValueError: an unknown option or a bad value (the message names the allowed ones).
        """
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(_RESET_OPTIONS))
        if unknown:
            raise ValueError(f"unknown reset options {unknown}; allowed: {', '.join(_RESET_OPTIONS)}")
        episode_seed = options.get("seed")
        if episode_seed is None:
            episode_seed = int(self.np_random.integers(2**31))
        episode, rng = self._draw_episode(options, episode_seed)
        if self._world is None:
            self._world = ImpactWorld(
                self.robot,
                control_dt_s=self.control_dt_s,
                render_mode=self.render_mode,
                imu=self.imu_spec,
                joint_sensors=self.joint_sensor_spec,
            )
            half, centre = self.geometry.table()
            self._world.sim.create_box("table", half_extents_m=half, position_m=centre, rgba=_TABLE_RGBA)
            self._q0 = self._world.start_configuration(self.geometry.start_m)
        world = self._world
        self.episode, self._rng = episode, rng
        self.specimen = None if episode.scene == "free" else sample_specimen(MATERIALS[episode.material], rng)
        self._build_scene(episode)
        error = np.array([episode.positioning_error_m, 0.0, 0.0])
        self._belief = (self._goal + error).astype(np.float32)
        # The arm starts at rest above where it believes the slot is (it brought the item there), so
        # the only motion before the contact is the descent, as in the IMU paper's protocol.
        q0 = self._q0 if not error.any() else world.start_configuration(self.geometry.start_m + error)
        self._onset = math.inf
        self._peak = 0.0
        self._is_body = episode.scene == "human"
        self._success_possible = episode.scene != "human"
        reading = world.reset(q0, rng)
        return self._obs(reading), self._info(reading, False)

    def step(self, action: NDArray[np.float32]):
        """Apply a Cartesian velocity command for one 1 ms control step.

        Raises:
            ValueError: the action has the wrong shape or is not finite.
            RuntimeError: ``step`` before ``reset``.
        """
        world = self._world
        if world is None or self.episode is None:
            raise RuntimeError("call reset() before step()")
        reading = world.step(twist_of(action), self._rng)
        if self._lid_angle is not None:
            self._update_lid()
        step_peak = 0.0
        if not math.isnan(reading.first_contact_s) or reading.in_contact or self._peak > 0.0:
            if math.isinf(self._onset) and not math.isnan(reading.first_contact_s):
                self._onset = reading.first_contact_s
            step_peak = reading.peak_force_n
            self._peak = max(self._peak, step_peak)
        success = self._success_possible and self._placed(reading)
        reward = -self.force_penalty_per_kn * 1e-3 * step_peak - self.time_penalty_per_step
        if success:
            reward += self.success_reward
        truncated = world.time_s >= self.episode_s - 1e-9
        return self._obs(reading), float(reward), success, truncated, self._info(reading, success)

    def render(self) -> NDArray[np.uint8] | None:
        """An RGB frame for ``render_mode="rgb_array"``; the GUI shows itself for "human"."""
        if self.render_mode == "rgb_array" and self._world is not None:
            return self._world.render()
        return None

    def close(self) -> None:
        """Release PyBullet; safe to call twice."""
        if self._world is not None:
            self._world.close()
            self._world = None

    # ------------------------------------------------------------------ helpers
    @property
    def world(self) -> ImpactWorld:
        """The simulated world."""
        if self._world is None:
            raise RuntimeError("call reset() first")
        return self._world

    def _draw_episode(self, options: Mapping[str, Any], seed: Any) -> tuple[PackEpisode, np.random.Generator]:
        """The episode (options over the env's settings over draws) and its RNG after the draws.

        Every draw is made whether it is used or not, so a stored episode with all its choices
        fixed leaves the RNG where the drawn one did: the specimen and the noise replay too.
        """
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed must be a non-negative int or None, got {seed!r}")
        rng = np.random.default_rng(int(seed))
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
        return episode, rng

    def _build_scene(self, episode: PackEpisode) -> None:
        """The episode's bodies, and the instrumented target with its footprint."""
        world, geo = self._world, self.geometry
        sim = world.sim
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
            world.set_target(
                self.specimen,
                self.plan,
                footprint=SurfaceFootprint(center_m=(x, y), half_extents_m=(outer, outer)),
                target_parts=(("box", "lid"),),
            )
            return
        sim.create_static_parts("box", parts=geo.box_parts(), rgba=_BOX_RGBA)
        if episode.scene == "free":
            world.set_target(None, self.plan)
        elif episode.scene == "packaging":
            mat = self.specimen.material
            thick = geo.foam_thickness_m if mat.name == "foam" else geo.cardboard_thickness_m
            sim.create_static_parts("insert", parts=geo.insert_parts(thick), rgba=mat.rgba)
            # The insert yields to the wrist (12 mm below its top at the place depth): the arm feels it
            # only through the sphere, the instrumented contact.
            sim.disable_body_collision("robot", "insert")
            world.set_target(
                self.specimen,
                self.plan,
                footprint=SurfaceFootprint(
                    center_m=(x, y),
                    half_extents_m=(a, a),
                    hole_center_m=(x, y),
                    hole_half_extents_m=(geo.slot_half_m, geo.slot_half_m),
                ),
                target_parts=(("insert", None),),
            )
        else:
            mat = self.specimen.material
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
            world.set_target(
                self.specimen,
                self.plan,
                footprint=SurfaceFootprint(center_m=(x, y), half_extents_m=(hx, hy)),
                target_parts=(("limb", None), ("limb_stand", None)),
            )

    def _update_lid(self) -> None:
        """Read the hinge; the lid top is the instrumented surface only while the lid is (nearly) shut."""
        world = self._world
        angle = world.sim.joint_angle("box", "hinge")
        self._lid_angle = angle
        shut = angle <= self.geometry.lid_release_angle_rad
        if shut != world.target_enabled:
            world.set_target_enabled(shut)

    def _placed(self, r: WorldStep) -> bool:
        """The item is at the true place point, at rest."""
        geo = self.geometry
        gx, gy, gz = self._goal.tolist()
        px, py, pz = r.ee_pos.tolist()
        vx, vy, vz = r.ee_vel.tolist()
        return (px - gx) ** 2 + (py - gy) ** 2 + (pz - gz) ** 2 < geo.success_radius_m**2 and (
            vx * vx + vy * vy + vz * vz < geo.success_speed_mps**2
        )

    def _obs(self, r: WorldStep) -> dict[str, NDArray[np.float32]]:
        return {**sensor_observation(r, flatten_imu=self.flatten_imu), "goal_pos": self._belief.copy()}

    def _info(self, r: WorldStep, success: bool) -> dict[str, Any]:
        info = {
            "time_s": float(self._world.time_s),
            "material": self.episode.material,
            "contact_force_n": r.contact_force_n.astype(np.float32),
            "in_contact": bool(r.in_contact),
            "onset_time_s": float(self._onset),
            "peak_force_n": float(self._peak),
            "scene": self.episode.scene,
            "is_success": bool(success),
            "success_possible": self._success_possible,
            "goal_m": self._goal.copy(),
            "body_peak_force_n": float(self._peak) if self._is_body else 0.0,
        }
        if self._is_body:
            info["iso_limit_n"] = float(self.specimen.material.body.transient_limit_n)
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


class PlacingPolicy:
    """The scripted placing agent of ``ImpactGym/PackItem-v0``: a function of the observation.

    Above the approach height (``goal_pos`` z + ``approach_above_goal_m``) it aligns x-y with
    ``goal_pos`` (P control) 5 mm above the approach height; once aligned it descends vertically at
    ``descent_speed_mps``. Below the approach height it never moves sideways: it goes straight
    down to ``goal_pos``'s depth and stops there (P control on z), so that after a retry has shifted
    the tool past the insert it just goes on down. Below the approach height and more than
    ``realign_radius_m`` away from ``goal_pos`` in x-y (control handed back beside the box, e.g.
    after opening the lid) it rises vertically to the approach height, aligns and descends again.

    Args:
        descent_speed_mps: the vertical descent, within the classifier's training range 0.1-0.25 m/s.
        approach_above_goal_m: the approach height above the place depth (0.21 m: sphere centre
            at 0.37 m, 93 mm above the touching point; a retry must back off less than that).
        realign_radius_m: x-y distance from ``goal_pos`` beyond which it re-approaches (above any
            retry shift, below the distance to the lid's handle).
        gain_per_s: the P gain on position errors, 1/s.
        align_tolerance_m: the x-y error below which it starts descending.
        max_accel_mps2: the commanded velocity stays within ``max_accel_mps2`` x ``accel_horizon_s``
            of the measured one (``ee_vel``) on every axis where it would speed the tool up (braking
            is not limited), so the arm accelerates smoothly (the IMU paper's protocol
            and a real arm's motion generator do; a velocity step rings the IMU at 10 m/s^2, which the
            classifier has never seen without a contact).
        accel_horizon_s: the look-ahead of that limit.
    """

    def __init__(
        self,
        *,
        descent_speed_mps: float = 0.2,
        approach_above_goal_m: float = 0.21,
        realign_radius_m: float = 0.06,
        gain_per_s: float = 8.0,
        align_tolerance_m: float = 0.002,
        max_accel_mps2: float = 3.0,
        accel_horizon_s: float = 0.02,
    ) -> None:
        for name, value in (
            ("descent_speed_mps", descent_speed_mps),
            ("approach_above_goal_m", approach_above_goal_m),
            ("realign_radius_m", realign_radius_m),
            ("gain_per_s", gain_per_s),
            ("align_tolerance_m", align_tolerance_m),
            ("max_accel_mps2", max_accel_mps2),
            ("accel_horizon_s", accel_horizon_s),
        ):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if descent_speed_mps > MAX_LINEAR_SPEED_MPS:
            raise ValueError(f"descent_speed_mps must be at most {MAX_LINEAR_SPEED_MPS} m/s, got {descent_speed_mps!r}")
        self.descent_speed_mps = float(descent_speed_mps)
        self.approach_above_goal_m = float(approach_above_goal_m)
        self.realign_radius_m = float(realign_radius_m)
        self.gain_per_s = float(gain_per_s)
        self.align_tolerance_m = float(align_tolerance_m)
        self._max_dv = float(max_accel_mps2) * float(accel_horizon_s)

    def act(self, obs: Mapping[str, NDArray[np.float32]]) -> NDArray[np.float32]:
        """The action for observation ``obs`` (only ``ee_pos``, ``ee_vel`` and ``goal_pos`` are read)."""
        px, py, pz = (float(v) for v in obs["ee_pos"])
        gx, gy, gz = (float(v) for v in obs["goal_pos"])
        k, speed = self.gain_per_s, self.descent_speed_mps
        ex, ey = gx - px, gy - py
        lateral = math.hypot(ex, ey)
        approach_z = gz + self.approach_above_goal_m
        vx = vy = 0.0
        if pz >= approach_z:
            scale = min(1.0, speed / (k * lateral)) if lateral > 0.0 else 1.0
            vx, vy = k * ex * scale, k * ey * scale
            # Aligned: down; else hold just above the approach height.
            hold = min(max(k * (approach_z + _HOLD_ABOVE_M - pz), -speed), speed)
            vz = -speed if lateral < self.align_tolerance_m else hold
        elif lateral > self.realign_radius_m:
            vz = speed
        else:
            vz = min(max(k * (gz - pz), -speed), speed)
        # Acceleration limit: no further than max_accel x horizon from the measured velocity, on the
        # axes where the command would speed the tool up or turn it round. Where it asks for less
        # speed the same way (braking, or holding still against a drift) it is not limited: a limit
        # there keeps the command next to a velocity the arm is pushed into (a tool pressed into an
        # insert drifts sideways, and the command followed the drift, 5 cm in a second).
        cur = np.asarray(obs["ee_vel"], dtype=np.float64)[:3]
        want = np.array([vx, vy, vz])
        braking = (want * cur >= 0.0) & (np.abs(want) <= np.abs(cur))
        step = np.where(braking, 0.0, want - cur)
        norm = float(np.linalg.norm(step))
        if norm > self._max_dv:
            step *= self._max_dv / norm
        out = np.zeros(6, np.float32)
        out[:3] = np.where(braking, want, cur + step) / MAX_LINEAR_SPEED_MPS
        return out

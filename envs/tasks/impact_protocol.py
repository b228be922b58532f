"""``ImpactGym/ImpactProtocol-v0``: the IMU paper's impact experiment as a Gymnasium environment.

The arm starts at rest at a static pose, and the action (a Cartesian velocity of the sphere
centre) drives it; :class:`envs.agents.protocol.ProtocolController` replays the paper's protocol (static
pose, accelerate, straight line into the surface, collide, return). Each episode draws a specimen
of the material, the sensors' biases and the structural spread from the env's RNG.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from envs.model.robots import check_robot
from envs.observations import action_space, sensor_observation, sensor_spaces, twist_of
from envs.physics.materials import MATERIALS, sample_specimen
from envs.tasks.scenario import ImpactScenario, ProtocolPlan
from envs.world.impact_world import WORLD_DT_S, ImpactWorld
from envs.world.sensors import ImuSpec, JointSensorSpec

__all__ = ["ImpactProtocolEnv"]

MIN_EPISODE_S = 3.0  # IMU paper Sec. III-B: each experiment lasts about 3 s
_SCENARIO_OPTIONS = (
    "seed",
    "robot",
    "material",
    "location",
    "direction_deg",
    "speed_mps",
    "azimuth_deg",
    "location_offset_m",
)


class ImpactProtocolEnv(gym.Env):
    """A robot arm hits a material or a body surrogate and feels it.

    Args:
        robot: "panda" or "iiwa".
        material: "none", or foam, cardboard, wood, metal, plastic, hand, lower_arm, upper_arm.
        location: "C2" or "C3".
        direction_deg: angle between path and surface, 30-90 deg.
        speed_mps: path speed, 0.05-0.45 m/s.
        control_dt_s: control period, a whole number of milliseconds (default 1 ms).
        azimuth_deg: heading of the path in the base x-y plane (0: +x).
        location_offset_m: shift of the impact point, m.
        specimen_spread: draw a specimen per episode (False: the nominal material every time).
        flatten_imu: report the IMU blocks as (3K,) vectors instead of (K, 3).
        episode_s: episode length; None: at least 3 s and long enough for the protocol.
        render_mode: None, "human" or "rgb_array".

    Observation (float32, SI units): ``imu_acc`` (K, 3) specific force in the sensor frame,
    ``imu_gyro`` (K, 3), ``joint_pos``, ``joint_vel``, ``joint_torque`` (link side), ``ee_pos`` and
    ``ee_vel`` (sphere centre, base frame); K = IMU samples per control step. With
    ``flatten_imu=True`` the IMU blocks are (3K,) vectors, sample-major (SB3's policies take 1-D
    vectors, and its checker flags other shapes).

    Info: ``time_s``, ``material``, ``contact_force_n`` (K), ``in_contact``, ``onset_time_s``,
    ``peak_force_n``, and for body surrogates ``iso_limit_n``. ``onset_time_s`` is ``inf`` until
    the first contact (docs/design.md section 5: Gymnasium's ``check_env`` compares infos with ``==``,
    which no NaN passes, so "not yet" is the time that never comes: test with ``math.isinf``).

    Reward: minus the step's peak contact force in kN (the protocol is for data, not for a task).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 25}

    def __init__(
        self,
        robot: str = "panda",
        material: str = "foam",
        location: str = "C2",
        direction_deg: float = 90.0,
        speed_mps: float = 0.25,
        control_dt_s: float = 0.001,
        azimuth_deg: float = 0.0,
        location_offset_m: tuple[float, float, float] | list[float] = (0.0, 0.0, 0.0),
        specimen_spread: bool = True,
        flatten_imu: bool = False,
        episode_s: float | None = None,
        render_mode: str | None = None,
    ) -> None:
        self.scenario = ImpactScenario(
            robot=robot,
            material=material,
            location=location,
            direction_deg=direction_deg,
            speed_mps=speed_mps,
            azimuth_deg=azimuth_deg,
            location_offset_m=_offset(location_offset_m),
        )
        steps = _check_control_dt(control_dt_s)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"unknown render_mode {render_mode!r}; allowed: None, {', '.join(self.metadata['render_modes'])}"
            )
        if episode_s is not None and (
            isinstance(episode_s, bool) or not (isinstance(episode_s, int | float) and 0.0 < episode_s <= 60.0)
        ):
            raise ValueError(f"episode_s must be None or in (0, 60] s, got {episode_s!r}")
        self.control_dt_s = steps * WORLD_DT_S
        self.specimen_spread = bool(specimen_spread)
        self.flatten_imu = bool(flatten_imu)
        self.episode_s = episode_s
        self.render_mode = render_mode
        self.imu_spec = ImuSpec()
        self.joint_sensor_spec = joints = JointSensorSpec()
        self._world: ImpactWorld | None = None
        self._rng = np.random.default_rng(0)
        self._world_robot: str | None = None
        self.plan: ProtocolPlan | None = None
        self.specimen = None
        self.episode_scenario = self.scenario
        self.observation_space = spaces.Dict(
            sensor_spaces(
                self.imu_spec,
                joints,
                dof=check_robot(robot).dof,
                control_dt_s=self.control_dt_s,
                flatten_imu=self.flatten_imu,
            )
        )
        self.action_space = action_space()

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; ``options`` may override any scenario setting for this episode only.

        Raises:
            ValueError: an unknown option or a bad value (the message names the allowed ones).
        """
        super().reset(seed=seed)
        options = dict(options or {})
        if "control_dt_s" in options:
            raise ValueError(
                "control_dt_s cannot change per episode: it sets the observation shape "
                f"(got {options['control_dt_s']!r}); make a new env instead"
            )
        unknown = sorted(set(options) - set(_SCENARIO_OPTIONS))
        if unknown:
            raise ValueError(f"unknown reset options {unknown}; allowed: {', '.join(_SCENARIO_OPTIONS)}")
        if "location_offset_m" in options:
            options["location_offset_m"] = _offset(options["location_offset_m"])
        # The episode's own seed draws its specimen, biases, spreads and noise: a stored scenario
        # (with its seed) replays its episode through reset(options=scenario.to_dict()).
        if options.get("seed") is None:
            options["seed"] = int(self.np_random.integers(2**31))
        scenario = self.scenario.replace(**options)
        robot = check_robot(scenario.robot)
        if robot.dof != self.observation_space["joint_pos"].shape[0]:
            raise ValueError(
                f"robot {scenario.robot!r} has {robot.dof} joints; this env was made for "
                f"{self.observation_space['joint_pos'].shape[0]}"
            )
        self.episode_scenario = scenario
        self._rng = np.random.default_rng(scenario.seed)
        if self._world is None or self._world_robot != scenario.robot:
            if self._world is not None:
                self._world.close()
                self._world, self._world_robot = None, None
            self._world = ImpactWorld(
                robot,
                control_dt_s=self.control_dt_s,
                render_mode=self.render_mode,
                imu=self.imu_spec,
                joint_sensors=self.joint_sensor_spec,
            )
            self._world_robot = scenario.robot
        world = self._world
        plan = ProtocolPlan.for_scenario(
            scenario,
            location_m=np.array(robot.locations_m[scenario.location]),
            sphere_radius_m=robot.tool.sphere_radius_m,
        )
        q0 = world.start_configuration(plan.start_m)  # raises before anything changes if out of reach
        self.plan = plan
        if scenario.material == "none":
            self.specimen = None
        else:
            self.specimen = sample_specimen(MATERIALS[scenario.material], self._rng if self.specimen_spread else None)
        world.set_target(self.specimen, plan)
        self._duration_s = self.episode_s or max(MIN_EPISODE_S, plan.duration_s + 0.3)
        self._onset = math.inf
        self._peak = 0.0
        reading = world.reset(q0, self._rng)
        return self._obs(reading), self._info(reading)

    def step(self, action: NDArray[np.float32]):
        """Apply a Cartesian velocity command for one control step.

        Raises:
            ValueError: the action has the wrong shape or is not finite.
            RuntimeError: ``step`` before ``reset``.
        """
        world = self._world
        if world is None:
            raise RuntimeError("call reset() before step()")
        reading = world.step(twist_of(action), self._rng)
        step_peak = 0.0
        if not math.isnan(reading.first_contact_s) or reading.in_contact or self._peak > 0.0:
            if math.isinf(self._onset) and not math.isnan(reading.first_contact_s):
                self._onset = reading.first_contact_s
            step_peak = reading.peak_force_n
            self._peak = max(self._peak, step_peak)
        truncated = world.time_s >= self._duration_s - 1e-9
        return self._obs(reading), -1e-3 * step_peak, False, truncated, self._info(reading)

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
            self._world_robot = None

    # ------------------------------------------------------------------ helpers
    @property
    def world(self) -> ImpactWorld:
        """The simulated world (for scripts and the protocol controller)."""
        if self._world is None:
            raise RuntimeError("call reset() first")
        return self._world

    @property
    def duration_s(self) -> float:
        """This episode's length, s."""
        return self._duration_s

    def _obs(self, r) -> dict[str, NDArray[np.float32]]:
        return sensor_observation(r, flatten_imu=self.flatten_imu)

    def _info(self, r) -> dict[str, Any]:
        info = {
            "time_s": float(self._world.time_s),
            "material": self.episode_scenario.material,
            "contact_force_n": r.contact_force_n.astype(np.float32),
            "in_contact": bool(r.in_contact),
            "onset_time_s": float(self._onset),
            "peak_force_n": float(self._peak),
        }
        if self.specimen is not None and self.specimen.material.body is not None:
            info["iso_limit_n"] = float(self.specimen.material.body.transient_limit_n)
        return info


def _check_control_dt(control_dt_s: Any) -> int:
    """World steps per control step; a ValueError names the allowed values."""
    try:
        dt = float(control_dt_s)
    except (TypeError, ValueError):
        dt = math.nan
    steps = round(dt / WORLD_DT_S) if math.isfinite(dt) else 0
    if not (1 <= steps <= 100 and abs(steps * WORLD_DT_S - dt) < 1e-9):
        raise ValueError(f"control_dt_s must be a whole number of milliseconds in [0.001, 0.1] s, got {control_dt_s!r}")
    return steps


def _offset(value: Any) -> tuple[float, ...]:
    """``location_offset_m`` as a tuple; a ValueError (not a TypeError) for a non-sequence."""
    try:
        return tuple(value)
    except TypeError:
        raise ValueError(f"location_offset_m must be 3 numbers (m), got {value!r}") from None

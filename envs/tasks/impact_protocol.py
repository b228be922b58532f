"""``ImpactGym/ImpactProtocol-v0``: the IMU paper's impact experiment as a Gymnasium environment.

The arm starts at rest at a static pose, and the action (a Cartesian velocity of the sphere
centre) drives it; :class:`envs.agents.protocol.ProtocolController` replays the paper's protocol (static
pose, accelerate, straight line into the surface, collide, return). Each episode draws a specimen
of the material, the sensors' biases and the structural spread from the env's RNG.

* :class:`ImpactProtocolTask`: the task (scenario, plan, specimen, reward) on :class:`envs.core.ImpactGymEnv`.
* :class:`ImpactProtocolEnv`: the registered env, the base env with this task.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from envs.core import EpisodeSetup, GroundTruth, ImpactGymEnv, Target, Task, check_control_dt
from envs.model.robots import check_robot
from envs.physics.materials import MATERIALS, Specimen, sample_specimen
from envs.tasks.scenario import ImpactScenario, ProtocolPlan
from envs.validate import check_bool, check_number
from envs.world.impact_world import WORLD_DT_S, WorldStep
from envs.world.sensors import ImuSpec, JointSensorSpec
from envs.world.sim import Simulation
from envs.world.structure import structure_spec

__all__ = ["MIN_EPISODE_S", "ImpactProtocolEnv", "ImpactProtocolTask"]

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


class ImpactProtocolTask(Task):
    """The protocol's scenario: one straight-line impact on a material or a body surrogate.

    Args: as :class:`ImpactProtocolEnv` (but ``flatten_imu`` and ``render_mode``, the base env's).

    Attributes:
        scenario: the env's scenario (its settings; reset options override them per episode).
        episode_scenario: the current episode's scenario, seed included (replays it as options).
        plan: the current episode's plan (None before the first reset).
        specimen: the current episode's specimen (None: no target).
    """

    reset_options = _SCENARIO_OPTIONS
    fixed_options = ("control_dt_s",)

    def __init__(
        self,
        *,
        robot: str = "panda",
        material: str = "foam",
        location: str = "C2",
        direction_deg: float = 90.0,
        speed_mps: float = 0.25,
        control_dt_s: float = 0.001,
        azimuth_deg: float = 0.0,
        location_offset_m: tuple[float, float, float] | list[float] = (0.0, 0.0, 0.0),
        specimen_spread: bool = True,
        episode_s: float | None = None,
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
        self.robot = check_robot(robot)
        self.control_dt_s = check_control_dt(control_dt_s) * WORLD_DT_S
        if episode_s is not None:
            episode_s = check_number("episode_s", episode_s, lo=0, hi=60, lo_open=True, unit="s")
        self.episode_s = episode_s
        self.specimen_spread = check_bool("specimen_spread", specimen_spread)
        self.imu_spec = ImuSpec()
        self.joint_sensor_spec = JointSensorSpec()
        self.episode_scenario = self.scenario
        self.plan: ProtocolPlan | None = None
        self.specimen: Specimen | None = None

    def reset(self, options: Mapping[str, Any], *, seed: int, rng: np.random.Generator) -> EpisodeSetup:
        """Replace the scenario's settings by ``options`` for this episode; draw its specimen."""
        options = dict(options)
        if "location_offset_m" in options:
            options["location_offset_m"] = _offset(options["location_offset_m"])
        scenario = self.scenario.replace(**options, seed=seed)
        robot = check_robot(scenario.robot)
        plan = ProtocolPlan.for_scenario(
            scenario,
            location_m=np.array(robot.locations_m[scenario.location]),
            sphere_radius_m=robot.tool.sphere_radius_m,
        )
        specimen = None
        if scenario.material != "none":
            specimen = sample_specimen(MATERIALS[scenario.material], rng if self.specimen_spread else None)
        self.episode_scenario, self.plan, self.specimen = scenario, plan, specimen
        return EpisodeSetup(
            robot=robot,
            start_m=plan.start_m,
            duration_s=self.episode_s or max(MIN_EPISODE_S, plan.duration_s + 0.3),
            material=scenario.material,
            specimen=specimen,
        )

    def build_scene(self, sim: Simulation) -> Target:
        """No bodies of its own: the world shows the target (a plate, or a body surrogate's pad)."""
        return Target(specimen=self.specimen, plan=self.plan)

    def reward(self, reading: WorldStep, truth: GroundTruth, success: bool) -> float:
        """Minus the step's peak contact force in kN."""
        return -1e-3 * truth.step_peak_force_n


class ImpactProtocolEnv(ImpactGymEnv):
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
        structure: fields of :class:`envs.world.structure.StructureSpec` (None: the defaults), e.g.
            ``{"gear_error": False, "link_side_readings": False}`` for the first version's joint readings.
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

    Reset options: ``seed`` and any scenario setting (``robot`` of the same joint count, ``material``,
    ``location``, ``direction_deg``, ``speed_mps``, ``azimuth_deg``, ``location_offset_m``), for that
    episode only; ``episode_scenario.to_dict()`` replays an episode.
    """

    def __init__(
        self,
        *,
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
        structure: Mapping[str, Any] | None = None,
        render_mode: str | None = None,
    ) -> None:
        spec = structure_spec(structure, where="ImpactProtocol-v0's structure")
        task = ImpactProtocolTask(
            robot=robot,
            material=material,
            location=location,
            direction_deg=direction_deg,
            speed_mps=speed_mps,
            control_dt_s=control_dt_s,
            azimuth_deg=azimuth_deg,
            location_offset_m=location_offset_m,
            specimen_spread=specimen_spread,
            episode_s=episode_s,
        )
        task.structure_spec = spec
        super().__init__(task, flatten_imu=flatten_imu, render_mode=render_mode)

    @property
    def scenario(self) -> ImpactScenario:
        """The env's scenario (its settings)."""
        return self.task.scenario

    @property
    def episode_scenario(self) -> ImpactScenario:
        """The current episode's scenario, seed included: ``reset(options=...to_dict())`` replays it."""
        return self.task.episode_scenario

    @property
    def plan(self) -> ProtocolPlan | None:
        """The current episode's plan (what :class:`envs.agents.ProtocolController` follows)."""
        return self.task.plan

    @property
    def specimen(self) -> Specimen | None:
        """The current episode's specimen (None: no target)."""
        return self.task.specimen

    @property
    def specimen_spread(self) -> bool:
        """Whether a specimen is drawn per episode."""
        return self.task.specimen_spread


def _offset(value: Any) -> tuple[float, ...]:
    """``location_offset_m`` as a tuple; a ValueError (not a TypeError) for a non-sequence."""
    try:
        return tuple(value)
    except TypeError:
        raise ValueError(f"location_offset_m must be 3 numbers (m), got {value!r}") from None

"""The base env of every ImpactGym environment: one world, one robot, one task.

panda-gym's split (``RobotTaskEnv``): :class:`ImpactGymEnv` owns the world
(:class:`envs.world.impact_world.ImpactWorld`: the arm, its controller and sensors, the instrumented
contact), the step, the contact ground truth (:class:`GroundTruth`), ``render`` and ``close``; a
:class:`Task` owns its scene, its episode draws, reward, success and info; the robot spec
(:class:`envs.model.robots.RobotSpec`) owns the URDF, the tool with its IMU mount, and the control
gains. ``step`` is: action -> twist (the task's ``command``: :func:`envs.contract.twist_of`) -> world
step -> the task's scene update -> ground truth -> observation -> the task's success, reward and info.

Writing a new environment
=========================

A new env is a task file under ``envs/tasks/`` and one line in ``envs/__init__.py``'s registry
table. The task file holds a :class:`Task` subclass and a thin env class that builds it::

    class SingleJointTask(Task):
        reset_options = ("joint", "seed")  # "seed": the base draws or checks it

        def __init__(self, *, robot: str = "iiwa", joint: int = 3) -> None:
            self.robot = check_robot(robot)  # the robot: a name of envs.model.robots.ROBOTS
            self.control_dt_s = 0.002  # 500 Hz control and joint streams (a whole number of ms)
            self.imu_spec = ImuSpec()  # the flange IMU: K = rate x control_dt_s samples a step
            self.joint_sensor_spec = JointSensorSpec()
            self.sensor_keys = ("joint_pos", "joint_vel", "joint_torque")  # a subset of SENSOR_KEYS
            ...

        def reset(self, options, *, seed, rng) -> EpisodeSetup: ...
        def build_scene(self, sim) -> Target: ...
        def reward(self, reading, truth, success) -> float: ...


    class SingleJointEnv(ImpactGymEnv):
        def __init__(self, *, robot="iiwa", joint=3, flatten_imu=False, render_mode=None) -> None:
            super().__init__(SingleJointTask(robot=robot, joint=joint), flatten_imu=flatten_imu,
                             render_mode=render_mode)

and ``_ENVS["ImpactGym/SingleJoint-v0"] = "envs.tasks.single_joint:SingleJointEnv"`` in
``envs/__init__.py``. The env's keyword arguments are its ``gym.make`` kwargs (JSON-simple); a
misspelt one is refused by :func:`envs.validate.check_kwargs`, naming the closest.

What a task sets in ``__init__`` (the base reads them once, when the env is made):

* ``robot`` (:class:`RobotSpec`): the arm, from :func:`envs.model.robots.check_robot`. Its joint
  count sizes the joint observations. A new arm (the xArm6) is a new entry of
  ``envs.model.robots.ROBOTS``; a task may also return another robot of the same joint count per
  episode (``EpisodeSetup.robot``: ImpactProtocol's ``robot`` option), and the base rebuilds the world.
* ``control_dt_s``: the control period, a whole number of 1 ms world steps (default 1 ms): the
  rate of the action, of the joint streams (``joint_pos``, ``joint_vel``, ``joint_torque``: one
  reading a step; 2 ms for the single-joint bed's 500 Hz) and of ``ee_pos``/``ee_vel``. The IMU
  block has ``imu_spec.sample_rate_hz * control_dt_s`` samples.
* ``imu_spec`` (:class:`ImuSpec`) and ``joint_sensor_spec`` (:class:`JointSensorSpec`): the sensor
  models and rates (defaults: the paper's 10 kHz IMU, the arm's joint sensors).
* ``structure_spec`` (:class:`~envs.world.structure.StructureSpec`): the structural modes, the gears'
  kinematic error and what the joints read of them (default: ``StructureSpec()``; the envs' ``structure``
  make kwarg, :func:`envs.world.structure.structure_spec`).
* ``sensor_keys``: which of :data:`envs.contract.SENSOR_KEYS` the env observes (default all).
* ``reset_options``: the ``reset(options=...)`` names it takes, ``"seed"`` among them (the base
  refuses others, naming these, and draws or checks the seed); ``fixed_options``: names it refuses
  per episode with a hint to make a new env (ImpactProtocol's ``control_dt_s``: it sets the
  observation shape).

What the base hands a task, and what it answers (R: required; the rest have defaults):

* ``observation_spaces() -> dict[str, Space]``: the task's own observation keys (``goal_pos``),
  added to the sensor keys' spaces (a clash with a sensor key is refused); a task-specific stream
  is a key here with its values from ``observe``. The modal arm's link accelerometers at 3.2 kHz,
  say, are ``K = 3200 * control_dt_s`` rows a step (an integer: pick ``control_dt_s`` for it, 5 ms
  gives 16): a stream the world senses arrives as a field of the step's ``WorldStep`` (the world's
  sensing computes it); one the task reads from PyBullet itself it reads in ``update_scene(sim)``
  and hands out in ``observe``. Default: none.
* ``build_static(sim)``: bodies that live as long as the world (a table), through the sim facade
  :class:`envs.world.sim.Simulation`; called each time the base makes a world. Default: nothing.
* R ``reset(options, *, seed, rng) -> EpisodeSetup``: validate ``options`` (the base has checked
  the names), draw the episode from ``rng`` (the episode's generator, seeded by ``seed``; the
  world's noise comes from it after the task's draws, so a stored episode replays), keep the
  episode's state, and answer the robot, the tool's start position, the episode length, the
  struck material's name and its specimen. Nothing is built yet; a ValueError here leaves the env
  as it was.
* R ``build_scene(sim) -> Target``: build this episode's bodies through ``sim`` and answer the
  instrumented target (specimen, plan, footprint, the bodies that show it), which the base hands
  to the world.
* ``action_space() -> Box`` and ``command(action)``: the action and what the world is commanded
  with. Default: the contract's tool twist in ``[-1, 1]`` (:func:`envs.contract.twist_of`); the
  world's ``step`` takes a tool twist (m/s, rad/s), so an action of another kind (joint torques of
  a test bed) maps to a twist here, or needs a world input of its own.
* ``update_scene(sim) -> bool | None``: after each world step; whether the instrumented surface
  is there (a lid swung open), None: leave it. Default: None.
* ``observe(reading) -> dict``: the task's observation keys from the step's
  :class:`envs.world.impact_world.WorldStep`. Default: none.
* ``is_success(reading, truth) -> bool``: the episode is done and won (``terminated``). Default False.
* R ``reward(reading, truth, success) -> float``.
* ``info(reading, truth, success) -> dict``: the task's info keys, added to
  :data:`envs.contract.INFO_KEYS` (and ``iso_limit_n`` where the specimen is a body surrogate).
  Default: none.

``truth`` is the env's :class:`GroundTruth` (first contact time, the episode's and the step's peak
instrumented force). A task never reaches into the world: it sees the sim facade, the step's
readings and the ground truth.
"""

from __future__ import annotations

import inspect
import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from envs.contract import INFO_KEYS, ISO_LIMIT_KEY, SENSOR_KEYS, action_space, twist_of
from envs.model.robots import RobotSpec
from envs.observations import sensor_observation, sensor_spaces
from envs.physics.materials import Specimen
from envs.tasks.scenario import ProtocolPlan
from envs.validate import check_bool, check_choice, check_kwargs, check_seed
from envs.world.impact_world import WORLD_DT_S, ImpactWorld, SurfaceFootprint, WorldStep
from envs.world.sensors import ImuSpec, JointSensorSpec
from envs.world.sim import Simulation
from envs.world.structure import StructureSpec

__all__ = ["EpisodeSetup", "GroundTruth", "ImpactGymEnv", "Target", "Task", "check_control_dt"]

_RENDER_MODES = ("human", "rgb_array")


def check_control_dt(control_dt_s: Any) -> int:
    """World steps per control step of a control period; a ValueError names the allowed values.

    >>> check_control_dt(0.002)
    2
    """
    try:
        dt = float(control_dt_s)
    except (TypeError, ValueError):
        dt = math.nan
    steps = round(dt / WORLD_DT_S) if math.isfinite(dt) else 0
    if not (1 <= steps <= 100 and abs(steps * WORLD_DT_S - dt) < 1e-9):
        raise ValueError(f"control_dt_s must be a whole number of milliseconds in [0.001, 0.1] s, got {control_dt_s!r}")
    return steps


@dataclass(frozen=True, kw_only=True)
class Target:
    """An episode's instrumented target, as :meth:`ImpactWorld.set_target` takes it.

    Attributes:
        specimen: the struck specimen; None: nothing is instrumented (a free path).
        plan: the plan whose surface (``surface_point_m``, ``normal``) the tool meets.
        footprint: where that plane exists (None: everywhere).
        target_parts: ``(body, link)`` pairs the task built to show the target (None: the world
            shows its own plate or body surrogate).
    """

    specimen: Specimen | None
    plan: ProtocolPlan
    footprint: SurfaceFootprint | None = None
    target_parts: tuple[tuple[str, str | None], ...] | None = None


@dataclass(frozen=True, kw_only=True)
class EpisodeSetup:
    """What a task's :meth:`Task.reset` answers: the episode the base starts.

    Attributes:
        robot: the episode's robot (the task's, or another of the same joint count).
        start_m: where the sphere centre starts, at rest, tool pointing down, base frame, m.
        duration_s: the episode's length (``truncated`` from then on), s.
        material: ``info["material"]``: the struck material's name, "none" without one.
        specimen: the struck specimen (its body-surrogate limit goes into ``info["iso_limit_n"]``).
    """

    robot: RobotSpec
    start_m: NDArray[np.float64]
    duration_s: float
    material: str
    specimen: Specimen | None


class GroundTruth:
    """The episode's contact ground truth, kept by the base env from each step's readings.

    Attributes:
        onset_time_s: when the first instrumented contact began, s (``inf`` until then: Gymnasium's
            ``check_env`` compares infos with ``==``, which no NaN passes).
        peak_force_n: the episode's peak instrumented contact force so far, N.
        step_peak_force_n: this step's peak instrumented contact force, N (0 before the first contact).
    """

    __slots__ = ("onset_time_s", "peak_force_n", "step_peak_force_n")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """A new episode: no contact yet."""
        self.onset_time_s = math.inf
        self.peak_force_n = 0.0
        self.step_peak_force_n = 0.0

    def update(self, r: WorldStep) -> None:
        """Take one step's readings."""
        step_peak = 0.0
        if not math.isnan(r.first_contact_s) or r.in_contact or self.peak_force_n > 0.0:
            if math.isinf(self.onset_time_s) and not math.isnan(r.first_contact_s):
                self.onset_time_s = r.first_contact_s
            step_peak = r.peak_force_n
            self.peak_force_n = max(self.peak_force_n, step_peak)
        self.step_peak_force_n = step_peak


class Task(ABC):
    """What an env does with its world: scene, episode draws, reward, success and info.

    See the module docstring for what a task sets, what the base hands it, and what it answers.
    """

    robot: RobotSpec
    control_dt_s: float = WORLD_DT_S
    imu_spec: ImuSpec = ImuSpec()
    joint_sensor_spec: JointSensorSpec = JointSensorSpec()
    structure_spec: StructureSpec = StructureSpec()
    sensor_keys: tuple[str, ...] = SENSOR_KEYS
    reset_options: tuple[str, ...] = ("seed",)
    fixed_options: tuple[str, ...] = ()

    def observation_spaces(self) -> dict[str, spaces.Space]:
        """The task's own observation keys and their spaces (none by default)."""
        return {}

    def action_space(self) -> spaces.Box:
        """The action space: the contract's tool twist ``Box(-1, 1, (6,))`` by default."""
        return action_space()

    def command(self, action: NDArray[np.floating]) -> NDArray[np.float64]:
        """The world's command for an action: the contract's twist (m/s, rad/s) by default.

        Raises:
            ValueError: a bad action (wrong shape, not finite).
        """
        return twist_of(action)

    def build_static(self, sim: Simulation) -> None:
        """Build the bodies that live as long as the world (none by default)."""
        return None

    @abstractmethod
    def reset(self, options: Mapping[str, Any], *, seed: int, rng: np.random.Generator) -> EpisodeSetup:
        """Validate ``options``, draw the episode from ``rng``, keep its state; nothing is built yet."""

    @abstractmethod
    def build_scene(self, sim: Simulation) -> Target:
        """Build this episode's bodies through ``sim``; the instrumented target."""

    def update_scene(self, sim: Simulation) -> bool | None:
        """After a world step: whether the instrumented surface is there (None: leave it)."""
        return None

    def observe(self, reading: WorldStep) -> dict[str, NDArray[np.float32]]:
        """The task's own observation keys (none by default)."""
        return {}

    def is_success(self, reading: WorldStep, truth: GroundTruth) -> bool:
        """Whether the episode is won (``terminated``); never by default."""
        return False

    @abstractmethod
    def reward(self, reading: WorldStep, truth: GroundTruth, success: bool) -> float:
        """The step's reward."""

    def info(self, reading: WorldStep, truth: GroundTruth, success: bool) -> dict[str, Any]:
        """The task's own info keys (none by default)."""
        return {}


class ImpactGymEnv(gym.Env):
    """A robot arm with the instrumented tool, in a task's scene.

    Args:
        task: the task (its robot, rates, scene, reward).
        flatten_imu: report the IMU blocks as (3K,) vectors instead of (K, 3).
        render_mode: None, "human" or "rgb_array".

    Observation: ``Dict`` of the task's :attr:`Task.sensor_keys` (float32, SI units; see
    :data:`envs.contract.SENSOR_KEYS`) and its own keys. Action: ``Box(-1, 1, (6,))``, the tool's
    twist (:mod:`envs.contract`). Info: :data:`envs.contract.INFO_KEYS`, ``iso_limit_n`` for a body
    surrogate, and the task's keys.

    Raises:
        ValueError: a bad ``render_mode``.
        envs.validate.KwargError: a keyword argument the (sub)class does not take, naming the closest.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": list(_RENDER_MODES), "render_fps": 25}

    def __new__(cls, *args: Any, **kwargs: Any) -> ImpactGymEnv:
        params = inspect.signature(cls.__init__).parameters.values()
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            valid = [p.name for p in params if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD) and p.name != "self"]
            check_kwargs(kwargs, valid, cls.__name__)
        return super().__new__(cls)

    def __init__(self, task: Task, *, flatten_imu: bool = False, render_mode: str | None = None) -> None:
        if not isinstance(task, Task):
            raise TypeError(f"task must be an envs.core.Task, got {task!r}")
        if render_mode is not None and render_mode not in _RENDER_MODES:
            raise ValueError(f"unknown render_mode {render_mode!r}; allowed: None, {', '.join(_RENDER_MODES)}")
        for key in task.sensor_keys:
            check_choice("sensor key", key, SENSOR_KEYS)
        self.task = task
        self.flatten_imu = check_bool("flatten_imu", flatten_imu)
        self.render_mode = render_mode
        self.control_dt_s = check_control_dt(task.control_dt_s) * WORLD_DT_S
        self.truth = GroundTruth()
        self._world: ImpactWorld | None = None
        self._episode: EpisodeSetup | None = None
        self._rng = np.random.default_rng(0)
        self._q0: dict[bytes, NDArray[np.float64]] = {}
        self._dof = task.robot.dof
        self._unobserved = tuple(k for k in SENSOR_KEYS if k not in task.sensor_keys)
        sensors = sensor_spaces(
            task.imu_spec,
            task.joint_sensor_spec,
            dof=self._dof,
            control_dt_s=self.control_dt_s,
            flatten_imu=self.flatten_imu,
        )
        own = task.observation_spaces()
        clash = sorted(set(own) & set(SENSOR_KEYS))
        if clash:
            raise ValueError(f"task observation keys {clash} clash with the sensor keys {SENSOR_KEYS}")
        self.observation_space = spaces.Dict({**{k: sensors[k] for k in task.sensor_keys}, **own})
        self.action_space = task.action_space()

    # ------------------------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; ``options`` may set ``seed`` and the task's :attr:`Task.reset_options`.

        Raises:
            ValueError: an unknown option or a bad value (the message names the allowed ones).
        """
        super().reset(seed=seed)
        task = self.task
        options = dict(options or {})
        for key in task.fixed_options:
            if key in options:
                raise ValueError(
                    f"{key} cannot change per episode: it sets the observation shape "
                    f"(got {options[key]!r}); make a new env instead"
                )
        allowed = task.reset_options
        unknown = sorted(set(options) - set(allowed))
        if unknown:
            raise ValueError(f"unknown reset options {unknown}; allowed: {', '.join(allowed)}")
        # The episode's own seed draws its scene, specimen, biases and noise: a stored episode (with
        # its seed) replays through reset(options=...).
        episode_seed = options.pop("seed", None)
        episode_seed = int(self.np_random.integers(2**31)) if episode_seed is None else check_seed(episode_seed)
        self._episode = None  # until this reset has succeeded, step() refuses
        rng = np.random.default_rng(episode_seed)
        episode = task.reset(options, seed=episode_seed, rng=rng)
        if episode.robot.dof != self._dof:
            raise ValueError(
                f"robot {episode.robot.name!r} has {episode.robot.dof} joints; this env was made for {self._dof}"
            )
        world = self._world_for(episode.robot)
        q0 = self._start_configuration(world, episode.start_m)  # raises before the scene changes if out of reach
        target = task.build_scene(world.sim)
        world.set_target(target.specimen, target.plan, footprint=target.footprint, target_parts=target.target_parts)
        self.truth.reset()
        self._rng = rng
        reading = world.reset(q0, rng)
        self._episode = episode
        return self._observe(reading), self._info(reading, False)

    def step(self, action: NDArray[np.float32]):
        """Apply a Cartesian velocity command for one control step.

        Raises:
            ValueError: the action has the wrong shape or is not finite.
            RuntimeError: ``step`` before ``reset``.
        """
        world, task = self._world, self.task
        if world is None or self._episode is None:
            raise RuntimeError("call reset() before step()")
        reading = world.step(task.command(action), self._rng)
        enabled = task.update_scene(world.sim)
        if enabled is not None and enabled != world.target_enabled:
            world.set_target_enabled(enabled)
        self.truth.update(reading)
        success = bool(task.is_success(reading, self.truth))
        reward = float(task.reward(reading, self.truth, success))
        truncated = world.time_s >= self._episode.duration_s - 1e-9
        return self._observe(reading), reward, success, truncated, self._info(reading, success)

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
        self._episode = None

    # ---------------------------------------------------------------------------------- accessors
    @property
    def world(self) -> ImpactWorld:
        """The simulated world (for scripts and tests; tasks never reach into it)."""
        if self._world is None:
            raise RuntimeError("call reset() first")
        return self._world

    @property
    def robot(self) -> RobotSpec:
        """The robot of the current episode (before the first reset: the task's)."""
        return self._episode.robot if self._episode is not None else self.task.robot

    @property
    def robot_name(self) -> str:
        """The robot's name (a detector built for another robot refuses the env by it)."""
        return self.robot.name

    @property
    def duration_s(self) -> float:
        """This episode's length, s."""
        if self._episode is None:
            raise RuntimeError("call reset() first")
        return self._episode.duration_s

    # ------------------------------------------------------------------------------------ helpers
    def _world_for(self, robot: RobotSpec) -> ImpactWorld:
        """The world of ``robot``: the current one, or a new one (the old closed) with the task's static bodies."""
        if self._world is not None and self._world.robot.name == robot.name:
            return self._world
        if self._world is not None:
            self._world.close()
            self._world = None
        task = self.task
        self._world = ImpactWorld(
            robot,
            control_dt_s=self.control_dt_s,
            render_mode=self.render_mode,
            imu=task.imu_spec,
            joint_sensors=task.joint_sensor_spec,
            structure=task.structure_spec,
        )
        self._q0 = {}
        task.build_static(self._world.sim)
        return self._world

    def _start_configuration(self, world: ImpactWorld, start_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """The start configuration, solved once per start position and world."""
        key = np.asarray(start_m, dtype=np.float64).tobytes()
        q0 = self._q0.get(key)
        if q0 is None:
            if len(self._q0) >= 64:  # drawn starts (a positioning error) would grow it without end
                self._q0.clear()
            q0 = self._q0[key] = world.start_configuration(np.asarray(start_m, dtype=np.float64))
        return q0

    def _observe(self, r: WorldStep) -> dict[str, NDArray[np.float32]]:
        obs = sensor_observation(r, flatten_imu=self.flatten_imu)
        for key in self._unobserved:
            del obs[key]
        own = self.task.observe(r)
        if own:
            obs.update(own)
        return obs

    def _info(self, r: WorldStep, success: bool) -> dict[str, Any]:
        episode, truth = self._episode, self.truth
        values = (
            float(self._world.time_s),
            episode.material,
            r.contact_force_n.astype(np.float32),
            bool(r.in_contact),
            float(truth.onset_time_s),
            float(truth.peak_force_n),
        )
        info = dict(zip(INFO_KEYS, values, strict=True))
        info.update(self.task.info(r, truth, success))
        specimen = episode.specimen
        if specimen is not None and specimen.material.body is not None:
            info[ISO_LIMIT_KEY] = float(specimen.material.body.transient_limit_n)
        return info

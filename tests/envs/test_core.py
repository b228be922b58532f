"""envs.core: the base env with a new task (the hooks a new env uses), and every registered env's API."""

from __future__ import annotations

import math
import warnings
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

import envs
from envs.core import EpisodeSetup, GroundTruth, ImpactGymEnv, Target, Task
from envs.model.robots import check_robot
from envs.observations import box
from envs.tasks.scenario import ProtocolPlan
from envs.validate import KwargError, check_number, check_vector


class HoverTask(Task):
    """A new task: the iiwa holds the tool at a height above an empty floor, joint streams only."""

    reset_options = ("seed", "height_m")
    fixed_options = ("rate",)

    def __init__(self, *, control_dt_s: float = 0.002, penalty: float = 1.0) -> None:
        self.robot = check_robot("iiwa")
        self.control_dt_s = control_dt_s
        self.sensor_keys = ("joint_pos", "joint_vel", "joint_torque", "ee_pos")
        self.penalty = penalty
        self.static_builds = 0
        x, y, z = self.robot.locations_m["C3"]
        self.plan = ProtocolPlan(
            start_m=np.array([x, y, z + 0.1]),
            touch_m=np.array([x, y, z]),
            direction=np.array([0.0, 0.0, -1.0]),
            normal=np.array([0.0, 0.0, 1.0]),
            surface_point_m=np.array([x, y, z - 0.025]),
            speed_mps=0.1,
        )

    def observation_spaces(self) -> dict:
        return {"height_error": box(-2.0, 2.0, (1,))}

    def action_space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)  # a vertical speed only

    def command(self, action) -> np.ndarray:
        v = float(np.clip(check_vector("action", action, 1)[0], -1.0, 1.0))
        return np.array([0.0, 0.0, 0.05 * v, 0.0, 0.0, 0.0])

    def build_static(self, sim) -> None:
        self.static_builds += 1

    def reset(self, options, *, seed, rng) -> EpisodeSetup:
        self.height_m = check_number("height_m", options.get("height_m", 0.1), lo=0.05, hi=0.2, unit="m")
        self.seed, self.draw = seed, float(rng.uniform())
        start = self.plan.surface_point_m + [0.0, 0.0, self.height_m]
        return EpisodeSetup(robot=self.robot, start_m=start, duration_s=0.01, material="none", specimen=None)

    def build_scene(self, sim) -> Target:
        return Target(specimen=None, plan=self.plan)

    def observe(self, reading) -> dict:
        error = reading.ee_pos[2] - (self.plan.surface_point_m[2] + self.height_m)
        return {"height_error": np.array([error], np.float32)}

    def is_success(self, reading, truth) -> bool:
        return False

    def reward(self, reading, truth, success) -> float:
        return -self.penalty * abs(float(self.observe(reading)["height_error"][0]))

    def info(self, reading, truth, success) -> dict:
        return {"height_m": self.height_m}


class HoverEnv(ImpactGymEnv):
    def __init__(self, *, penalty: float = 1.0, render_mode: str | None = None) -> None:
        super().__init__(HoverTask(penalty=penalty), render_mode=render_mode)


def test_a_new_task_sets_the_robot_rate_and_observation_keys() -> None:
    with HoverEnv() as env:
        assert env.robot_name == "iiwa" and env.control_dt_s == pytest.approx(0.002)
        assert set(env.observation_space.spaces) == {"joint_pos", "joint_vel", "joint_torque", "ee_pos", "height_error"}
        assert env.action_space.shape == (1,)
        obs, info = env.reset(seed=3, options={"height_m": 0.08})
        assert env.observation_space.contains(obs) and abs(obs["height_error"][0]) < 1e-3
        assert info["height_m"] == 0.08 and info["material"] == "none" and math.isinf(info["onset_time_s"])
        assert set(envs.contract.INFO_KEYS) <= set(info) and "iso_limit_n" not in info
        steps = 0
        truncated = False
        while not truncated:
            obs, reward, terminated, truncated, info = env.step(np.zeros(1, np.float32))
            assert isinstance(reward, float) and reward <= 0.0 and terminated is False
            steps += 1
        assert steps == 5 and info["time_s"] == pytest.approx(0.01)  # 10 ms of 2 ms steps
        assert env.task.static_builds == 1 and env.duration_s == 0.01
        env.reset(seed=4)
        assert env.task.static_builds == 1  # the same world: static bodies are built once


def test_the_episode_seed_is_drawn_from_the_env_seed_and_replays() -> None:
    with HoverEnv() as env:
        env.reset(seed=11)
        seed, draw = env.task.seed, env.task.draw
        env.reset(seed=12)
        env.reset(options={"seed": seed})
        assert env.task.draw == draw
        env.reset(seed=11)
        assert env.task.seed == seed


def test_the_base_refuses_bad_options_kwargs_and_steps() -> None:
    with pytest.raises(KwargError, match=r"'penalt' \(did you mean 'penalty'\?\); valid: penalty, render_mode"):
        HoverEnv(penalt=2.0)
    with pytest.raises(ValueError, match=r"unknown render_mode 'ascii'; allowed: None, human, rgb_array"):
        HoverEnv(render_mode="ascii")
    with pytest.raises(TypeError, match=r"task must be an envs\.core\.Task"):
        ImpactGymEnv(object())
    with HoverEnv() as env:
        with pytest.raises(RuntimeError, match="reset"):
            env.step(np.zeros(1, np.float32))
        with pytest.raises(ValueError, match=r"unknown reset options \['height'\]; allowed: seed, height_m"):
            env.reset(options={"height": 0.1})
        with pytest.raises(ValueError, match="rate cannot change per episode"):
            env.reset(options={"rate": 2})
        with pytest.raises(ValueError, match=r"seed must be an integer >= 0, got -1"):
            env.reset(options={"seed": -1})
        env.reset(seed=0)
        with pytest.raises(ValueError, match=r"height_m must be a number in \[0.05, 0.2\] m, got 0.5"):
            env.reset(options={"height_m": 0.5})
        with pytest.raises(RuntimeError, match="reset"):  # a failed reset leaves no episode to step
            env.step(np.zeros(1, np.float32))
        env.reset(seed=0)
        env.step(np.zeros(1, np.float32))
        with pytest.raises(ValueError, match=r"action must be 1 finite numbers, got"):  # the task's command
            env.step(np.zeros(6, np.float32))


def test_a_new_task_passes_the_checker_without_warnings() -> None:
    with HoverEnv() as env, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    assert [str(w.message) for w in caught] == []


def test_ground_truth_keeps_the_first_onset_and_the_peak() -> None:
    truth = GroundTruth()
    step = lambda first, touching, peak: SimpleNamespace(first_contact_s=first, in_contact=touching, peak_force_n=peak)
    stream = [
        (step(math.nan, False, 0.0), math.inf, 0.0, 0.0),
        (step(0.0123, True, 40.0), 0.0123, 40.0, 40.0),
        (step(math.nan, True, 90.0), 0.0123, 90.0, 90.0),
        (step(math.nan, False, 0.0), 0.0123, 90.0, 0.0),  # released
        (step(0.5, True, 30.0), 0.0123, 90.0, 30.0),  # a second contact: the onset stays the first
    ]
    for reading, onset, peak, step_peak in stream:
        truth.update(reading)
        assert (truth.onset_time_s, truth.peak_force_n, truth.step_peak_force_n) == (onset, peak, step_peak)
    truth.reset()
    assert math.isinf(truth.onset_time_s) and truth.peak_force_n == 0.0


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_every_env_has_its_robot_name_and_closes_twice(env_id: str) -> None:
    env = gym.make(env_id)
    assert isinstance(env.unwrapped, ImpactGymEnv) and env.unwrapped.robot_name == env.unwrapped.task.robot.name
    env.reset(seed=0)
    obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs) and isinstance(reward, float)
    assert terminated is False and truncated is False
    assert env.render() is None  # no render mode
    env.close()
    env.close()
    with pytest.raises(KwargError, match="did you mean"):
        gym.make(env_id, rendr_mode=None)  # every env takes render_mode (not every env observes the IMU)

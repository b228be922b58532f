"""The native vector env against single envs, seed for seed, and against Gymnasium's SyncVectorEnv."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import envs  # noqa: F401  (registers the ids)
from envs.vector import ImpactProtocolVectorEnv, ImpactVectorEnv

ENV_ID = "ImpactGym/ImpactProtocol-v0"
KWARGS = {"robot": "panda", "material": "wood", "episode_s": 0.3}
STEPS = 305  # past one episode's end (300 steps): the autoreset step and a few of the next episode


def _actions(n: int, steps: int) -> np.ndarray:
    rng = np.random.default_rng(7)
    out = rng.uniform(-0.3, 0.3, size=(steps, n, 6)).astype(np.float32)
    out[:, :, 2] = -1.0  # down at full speed: the tool meets the plate (13 cm below) within 0.3 s
    return out


@pytest.fixture(scope="module")
def vec():
    with gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", **KWARGS) as env:
        yield env


def test_make_vec_returns_the_native_vector_env(vec):
    assert isinstance(vec.unwrapped, ImpactProtocolVectorEnv)
    assert vec.num_envs == 3
    assert vec.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    single = gym.make(ENV_ID, **KWARGS)
    try:
        assert vec.single_observation_space == single.observation_space
        assert vec.single_action_space == single.action_space
    finally:
        single.close()


def test_each_scene_equals_the_single_env_for_its_seed(vec):
    actions = _actions(3, 300)
    obs, info = vec.reset(seed=11)
    assert vec.observation_space.contains(obs)
    vec_obs = [obs]
    for a in actions:
        obs, *_ = vec.step(a)
        assert vec.observation_space.contains(obs)
        vec_obs.append(obs)
    contacted = False
    for i in range(3):
        with gym.make(ENV_ID, **KWARGS) as single:
            obs, info = single.reset(seed=11 + i)
            series = [obs]
            for a in actions[:, i]:
                obs, _, _, _, info = single.step(a)
                series.append(obs)
                contacted |= bool(info["in_contact"])
        for t, o in enumerate(series):
            for key, value in o.items():
                np.testing.assert_array_equal(vec_obs[t][key][i], value, err_msg=f"scene {i}, step {t}, {key}")
    assert contacted  # the comparison covers the contact path, not only free flight


def test_matches_sync_vector_env_with_autoreset(vec):
    """Observations, rewards, ends and infos (with masks) equal SyncVectorEnv's over an episode's end."""
    actions = _actions(3, STEPS)
    sync = SyncVectorEnv([lambda: gym.make(ENV_ID, **KWARGS) for _ in range(3)])
    try:
        a, b = vec.reset(seed=[3, 4, 5]), sync.reset(seed=[3, 4, 5])
        assert data_equivalence(a, b, exact=True)
        ended = False
        for act in actions:
            a, b = vec.step(act), sync.step(act)
            assert data_equivalence(a, b, exact=True)
            ended |= bool(a[3].any())
        assert ended
    finally:
        sync.close()


def test_returned_data_is_not_reused(vec):
    obs_a, _ = vec.reset(seed=1)
    obs_b, *_ = vec.step(_actions(3, 1)[0])
    for key in obs_a:
        assert not np.shares_memory(obs_a[key], obs_b[key]), key


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="num_envs"):
        ImpactProtocolVectorEnv(0)
    with pytest.raises(ValueError, match="unknown env id"):
        ImpactVectorEnv("ImpactGym/Nope-v0", 1)
    with pytest.raises(ValueError, match="render_mode"):
        ImpactProtocolVectorEnv(1, render_mode="human")


def test_bad_seed_list_and_actions_are_refused(vec):
    with pytest.raises(ValueError, match="3 seeds"):
        vec.reset(seed=[1, 2])
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="3 rows"):
        vec.step(np.zeros((2, 6), np.float32))

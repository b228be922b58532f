"""ImpactGym/PackItem-v0: the four scenes under PlacingPolicy, a retry, opening the lid, replay, bad input."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs.agents import PlacingPolicy
from envs.contract import MAX_LINEAR_SPEED_MPS
from envs.physics.materials import MATERIALS
from envs.world.impact_world import SurfaceFootprint

ENV_ID = "ImpactGym/PackItem-v0"


def _toward(pos: np.ndarray, target: np.ndarray, speed_mps: float, gain_per_s: float = 8.0) -> np.ndarray:
    """A P move of the sphere centre toward ``target``, at most ``speed_mps``."""
    v = gain_per_s * (np.asarray(target, float) - pos)
    norm = float(np.linalg.norm(v))
    if norm > speed_mps:
        v *= speed_mps / norm
    action = np.zeros(6, np.float32)
    action[:3] = v / MAX_LINEAR_SPEED_MPS
    return action


def _place(env: gym.Env, obs, info, *, max_steps: int, policy: PlacingPolicy | None = None):
    """Run PlacingPolicy until the episode ends or ``max_steps``; return the last step and all infos."""
    policy = policy or PlacingPolicy()
    infos, terminated = [info], False
    for _ in range(max_steps):
        obs, reward, terminated, truncated, info = env.step(policy.act(obs))
        infos.append(info)
        assert isinstance(reward, float) and isinstance(terminated, bool) and isinstance(truncated, bool)
        if terminated or truncated:
            break
    return obs, info, terminated, infos


def test_registered_and_the_checkers_pass_without_warnings() -> None:
    assert ENV_ID in gym.registry and ENV_ID in envs.ENV_IDS
    assert gym.registry[ENV_ID].entry_point == "envs.tasks.pack_item:PackItemEnv"
    with gym.make(ENV_ID) as env:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped, skip_render_check=True)
        assert [str(w.message) for w in caught] == []
        assert env.observation_space["goal_pos"].shape == (3,)
        assert env.observation_space["imu_acc"].shape == (10, 3)
    with gym.make(ENV_ID, flatten_imu=True, scene="closed_box") as env:
        obs, info = env.reset(seed=0)
        assert obs["imu_acc"].shape == (30,) and set(info["lid"]) == {
            "hinge_m",
            "axis",
            "handle_m",
            "angle_rad",
            "open_angle_rad",
        }


def test_footprint_meets_the_insert_but_not_the_slot() -> None:
    insert = SurfaceFootprint(
        center_m=(0.5, 0.0), half_extents_m=(0.1, 0.1), hole_center_m=(0.5, 0.0), hole_half_extents_m=(0.045, 0.045)
    )
    r = 0.025
    assert not insert.meets(0.5 + 0.019, 0.019, r)  # within slot_half - radius on both axes: passes
    assert insert.meets(0.5 + 0.021, 0.0, r) and insert.meets(0.5 + 0.04, 0.0, r)
    assert not insert.meets(0.5 + 0.126, 0.0, r)  # beyond the insert and its radius
    with pytest.raises(ValueError, match="half_extents_m must be positive"):
        SurfaceFootprint(center_m=(0, 0), half_extents_m=(0.0, 0.1))


def test_placing_policy_aligns_above_and_never_moves_sideways_below() -> None:
    policy = PlacingPolicy(max_accel_mps2=1e6)  # the decisions alone (the limit is checked below)
    goal = np.array([0.5, 0.0, 0.16], np.float32)
    still = np.zeros(3, np.float32)
    obs = lambda x, z, v=still: {"ee_pos": np.array([x, 0.0, z], np.float32), "ee_vel": v, "goal_pos": goal}
    above_off = policy.act(obs(0.53, 0.40))
    assert above_off[0] < 0.0 and above_off[2] < 0.0  # aligns, comes down to the approach height
    above_on = policy.act(obs(0.5, 0.40))
    assert above_on[0] == 0.0 and above_on[2] == pytest.approx(-0.2 / MAX_LINEAR_SPEED_MPS)
    shifted = policy.act(obs(0.54, 0.30))  # below the approach height, 40 mm off (after a retry)
    assert shifted[0] == 0.0 and shifted[2] == pytest.approx(-0.2 / MAX_LINEAR_SPEED_MPS)
    beside = policy.act(obs(0.36, 0.25))  # handed back beside the box
    assert beside[0] == 0.0 and beside[2] == pytest.approx(0.2 / MAX_LINEAR_SPEED_MPS)
    assert np.abs(policy.act(obs(0.5, 0.16))).max() == 0.0  # at the place point: stop
    with pytest.raises(ValueError, match="descent_speed_mps must be a positive number"):
        PlacingPolicy(descent_speed_mps=0.0)
    # From rest the command leads the measured velocity by at most 3 m/s^2 x 20 ms.
    smooth = PlacingPolicy().act(obs(0.5, 0.40))
    assert smooth[2] * MAX_LINEAR_SPEED_MPS == pytest.approx(-0.06)
    moving = PlacingPolicy().act(obs(0.5, 0.40, np.array([0.0, 0.0, -0.19], np.float32)))
    assert moving[2] * MAX_LINEAR_SPEED_MPS == pytest.approx(-0.2)
    # A tool pressed into the insert and drifting sideways is not followed: braking is not limited.
    drifting = PlacingPolicy().act(obs(0.5, 0.25, np.array([0.07, 0.0, -0.01], np.float32)))
    assert drifting[0] == 0.0 and drifting[2] < 0.0


def test_a_free_path_places_the_item() -> None:
    with gym.make(ENV_ID, scene="free") as env:
        obs, info = env.reset(seed=0)
        assert info["material"] == "none" and info["success_possible"] and "iso_limit_n" not in info
        np.testing.assert_allclose(obs["goal_pos"], info["goal_m"], atol=1e-6)
        obs, info, terminated, _ = _place(env, obs, info, max_steps=2500)
    assert terminated and info["is_success"] and math.isinf(info["onset_time_s"]) and info["peak_force_n"] == 0.0
    assert np.linalg.norm(obs["ee_pos"] - info["goal_m"]) < 0.015


def test_the_packaging_insert_is_hit_and_blocks_without_a_retry() -> None:
    with gym.make(ENV_ID, scene="packaging", packaging_material="foam") as env:
        obs, info = env.reset(seed=1, options={"positioning_error_m": 0.045})
        assert obs["goal_pos"][0] == pytest.approx(info["goal_m"][0] + 0.045, abs=1e-6)
        obs, info, terminated, infos = _place(env, obs, info, max_steps=1600)
    assert not terminated and not any(i["is_success"] for i in infos)
    assert info["material"] == "foam" and math.isfinite(info["onset_time_s"]) and info["peak_force_n"] > 20.0
    assert info["in_contact"] and obs["ee_pos"][2] > info["goal_m"][2] + 0.05  # held up by the insert


def test_a_retry_gets_past_the_insert_and_places_the_item() -> None:
    with gym.make(ENV_ID, scene="packaging", packaging_material="cardboard") as env:
        obs, info = env.reset(seed=2, options={"positioning_error_m": -0.04})
        policy = PlacingPolicy()
        while not info["in_contact"]:
            obs, _, _, _, info = env.step(policy.act(obs))
        for _ in range(20):  # a detector's delay
            obs, _, _, _, info = env.step(policy.act(obs))
        contact = obs["ee_pos"].copy()
        shift = -math.copysign(0.04, float(obs["goal_pos"][0] - info["goal_m"][0]))  # the sign reducing the error
        for target in (contact + [0.0, 0.0, 0.03], contact + [shift, 0.0, 0.03]):  # back off, shift
            while np.linalg.norm(obs["ee_pos"] - target) > 0.002:
                obs, _, _, _, info = env.step(_toward(obs["ee_pos"], target, 0.15))
        obs, info, terminated, _ = _place(env, obs, info, max_steps=1500, policy=policy)
    assert terminated and info["is_success"] and info["material"] == "cardboard"
    assert info["peak_force_n"] > 5.0


def test_the_closed_lid_is_hit() -> None:
    with gym.make(ENV_ID, scene="closed_box", lid_material="wood") as env:
        obs, info = env.reset(seed=3)
        obs, info, terminated, _ = _place(env, obs, info, max_steps=800)
    assert not terminated and info["material"] == "wood" and info["scene"] == "closed_box"
    assert math.isfinite(info["onset_time_s"]) and info["peak_force_n"] > 200.0  # a hard lid
    assert info["lid"]["angle_rad"] == pytest.approx(0.0, abs=1e-3)
    assert obs["ee_pos"][2] > info["goal_m"][2] + 0.1


def _open_lid(env: gym.Env, obs, info):
    """Get under the handle from the front, then push it up along its arc about the hinge."""
    lid = info["lid"]
    hinge, start, angle0 = lid["hinge_m"], lid["handle_m"].copy(), lid["angle_rad"]
    rel = start - hinge
    assert np.allclose(lid["axis"], [0.0, 1.0, 0.0]) and rel[0] < 0.0  # the handle is in front (-x) of the hinge

    def push_point(angle: float) -> np.ndarray:  # the push point turned with the lid about +y
        c, s = math.cos(angle - angle0), math.sin(angle - angle0)
        return hinge + np.array([rel[0] * c + rel[2] * s, rel[1], -rel[0] * s + rel[2] * c])

    front = start + [-0.03, 0.0, 0.0]
    for target in (front + [0.0, 0.0, 0.07], front - [0.0, 0.0, 0.02], start):
        while np.linalg.norm(obs["ee_pos"] - target) > 0.002:
            obs, _, _, _, info = env.step(_toward(obs["ee_pos"], target, 0.3))
    assert info["lid"]["angle_rad"] < 0.01 and not info["in_contact"]
    while info["lid"]["angle_rad"] < info["lid"]["open_angle_rad"] and info["time_s"] < 6.0:
        obs, _, _, _, info = env.step(_toward(obs["ee_pos"], push_point(info["lid"]["angle_rad"] + 0.2), 0.25))
    return obs, info


def test_pushing_the_handle_opens_the_lid_and_then_the_item_goes_in() -> None:
    with gym.make(ENV_ID, scene="closed_box", lid_material="plastic", episode_s=8.0) as env:
        obs, info = env.reset(seed=4)
        handle_at_rest = info["lid"]["handle_m"].copy()
        obs, info = _open_lid(env, obs, info)
        assert info["lid"]["angle_rad"] > info["lid"]["open_angle_rad"]
        assert info["lid"]["handle_m"][2] > handle_at_rest[2] + 0.2
        assert not env.unwrapped.world.target_enabled
        opened_at = info["time_s"]
        obs, info, terminated, _ = _place(env, obs, info, max_steps=3000)
    assert terminated and info["is_success"] and info["lid"]["angle_rad"] > info["lid"]["open_angle_rad"]
    assert info["peak_force_n"] == 0.0  # the lid top was never struck: only the handle, by PyBullet contact
    assert info["time_s"] > opened_at


@pytest.mark.parametrize(("body", "limit"), [("lower_arm", 320.0), ("hand", 280.0)])
def test_a_human_limb_is_hit_and_success_is_impossible(body: str, limit: float) -> None:
    with gym.make(ENV_ID, scene="human", body=body) as env:
        obs, info = env.reset(seed=5)
        assert not info["success_possible"] and info["iso_limit_n"] == limit
        obs, info, terminated, _ = _place(env, obs, info, max_steps=900)
    assert not terminated and info["material"] == body
    assert math.isfinite(info["onset_time_s"]) and 10.0 < info["body_peak_force_n"] == info["peak_force_n"]
    assert info["body_peak_force_n"] < limit  # 0.2 m/s stays under ISO/TS 15066's transient limit


def _episode(env: gym.Env, seed: int | None, options: dict | None = None, steps: int = 1000):
    obs, info = env.reset(seed=seed, options=options)
    policy = PlacingPolicy()
    out = [(obs, info)]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(policy.act(obs))
        out.append((obs, {**info, "reward": reward}))
        if terminated or truncated:
            break
    return out


def _same(a, b) -> bool:
    if len(a) != len(b):
        return False
    for (obs_a, info_a), (obs_b, info_b) in zip(a, b, strict=True):
        if any(not np.array_equal(obs_a[k], obs_b[k]) for k in obs_a):
            return False
        if not np.array_equal(info_a["contact_force_n"], info_b["contact_force_n"]):
            return False
        if info_a.get("reward") != info_b.get("reward") or info_a["scene"] != info_b["scene"]:
            return False
    return True


def test_seeded_episodes_replay_in_fresh_and_reused_envs() -> None:
    with gym.make(ENV_ID) as env:
        a = _episode(env, seed=3)  # draws the packaging scene
        stored = env.unwrapped.episode.to_dict()
        _episode(env, seed=8, options={"scene": "closed_box"}, steps=300)
        b = _episode(env, seed=3)
        c = _episode(env, seed=None, options=stored)
    with gym.make(ENV_ID) as fresh:
        d = _episode(fresh, seed=3)
    assert stored["scene"] == a[0][1]["scene"] == "packaging" and math.isfinite(a[-1][1]["onset_time_s"])
    assert _same(a, b) and _same(a, c) and _same(a, d)


def test_bad_kwargs_options_and_actions_are_refused() -> None:
    with pytest.raises(ValueError, match=r"robot must be 'panda', got 'iiwa'"):
        gym.make(ENV_ID, robot="iiwa")
    with pytest.raises(ValueError, match=r"unknown scene 'attic'; allowed: random, packaging, closed_box, human, free"):
        gym.make(ENV_ID, scene="attic")
    with gym.make(ENV_ID) as env:
        with pytest.raises(RuntimeError, match="reset"):
            env.unwrapped.step(np.zeros(6, np.float32))
        with pytest.raises(ValueError, match=r"unknown reset options \['lid'\]; allowed: scene, packaging_material"):
            env.reset(options={"lid": "open"})
        with pytest.raises(ValueError, match=r"unknown lid_material 'glass'; allowed: wood, plastic"):
            env.reset(options={"lid_material": "glass"})
        with pytest.raises(ValueError, match=r"unknown packaging_material 'metal'; allowed: foam, cardboard"):
            env.reset(options={"packaging_material": "metal"})
        with pytest.raises(ValueError, match=r"unknown body 'upper_arm'; allowed: lower_arm, hand"):
            env.reset(options={"body": "upper_arm"})
        with pytest.raises(ValueError, match=r"positioning_error_m must be a number in \[-0.07, 0.07\] m, got 0.2"):
            env.reset(options={"positioning_error_m": 0.2})
        env.reset(seed=0)
        with pytest.raises(ValueError, match=r"action must have shape \(6,\), got \(3,\)"):
            env.unwrapped.step(np.zeros(3))
        with pytest.raises(ValueError, match=r"action must be finite, got \[nan, 0.0"):
            env.unwrapped.step(np.array([np.nan, 0, 0, 0, 0, 0]))


@pytest.mark.parametrize(
    ("scene", "options", "material"),
    [
        ("packaging", {"packaging_material": "foam"}, "foam"),
        ("closed_box", {"lid_material": "wood"}, "wood"),
        ("human", {"body": "lower_arm"}, "lower_arm"),
    ],
)
def test_frames_show_the_obstacle(scene: str, options: dict, material: str) -> None:
    with gym.make(ENV_ID, scene=scene, render_mode="rgb_array") as env:
        env.reset(seed=0, options=options)
        frame = env.render().astype(float)
    colour = np.array(MATERIALS[material].rgba[:3]) * 255.0
    assert frame.shape == (360, 480, 3) and (np.linalg.norm(frame - colour, axis=2) < 30.0).sum() > 300


def test_an_episode_does_not_depend_on_the_episodes_before_it() -> None:
    """A seeded episode is the same fresh and after another scene's episode in the same env.

    The bodies of a scene are made again on every reset, and PyBullet gives a removed body's id to
    the next one made: the collision filters of the old body must not carry over to the new one (a
    box that inherited an insert's disabled robot contacts let the arm through its walls).
    """
    options = {"scene": "packaging", "packaging_material": "foam", "positioning_error_m": 0.047}

    def run(env: gym.Env) -> list[np.ndarray]:
        obs, _ = env.reset(options={**options, "seed": 1440154964})
        policy, rows = PlacingPolicy(), []
        for _ in range(1700):  # through the sphere's touch of the box wall (about 1.6 s)
            obs, *_ = env.step(policy.act(obs))
            rows.append(np.concatenate([obs["imu_acc"].ravel(), obs["joint_pos"]]))
        return rows

    with gym.make(ENV_ID, episode_s=3.0) as env:
        fresh = run(env)
        env.reset(options={"scene": "packaging", "packaging_material": "cardboard", "seed": 3})
        env.reset(options={"scene": "human", "body": "hand", "seed": 4})
        again = run(env)
    np.testing.assert_array_equal(np.array(again), np.array(fresh))

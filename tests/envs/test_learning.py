"""envs.agents.learning's wrappers on stub envs, FeaturePolicy, and PackItem's dense reward against its closed form."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import envs  # noqa: F401
from envs.agents.learning import (
    AGENT_SPEED_MPS,
    ApproachGuard,
    FeaturePolicy,
    HoldAction,
    LinearVelocityAction,
    PolicyObservation,
    RetryGoal,
    SceneSchedule,
    SkipOverridden,
    VelocityAgent,
    linear_velocity_command,
    policy_features,
    score_episodes,
)
from envs.contract import MAX_LINEAR_SPEED_MPS, limit_acceleration
from envs.tasks.pack_item import PackGeometry


class StubEnv(gym.Env):
    """No physics: a tool that moves by the commanded twist; a scripted reaction report per step.

    ``reactions[k]`` is ``(strategy, state)`` reported after step k (None: the agent has control);
    the reward of step k is k + 1; ``time_s`` advances 10 ms a step.
    """

    def __init__(
        self, reactions: list[tuple[str, str] | None] | None = None, horizon: int = 50, start_z: float = 0.41
    ) -> None:
        self.observation_space = spaces.Dict(
            {k: spaces.Box(-np.inf, np.inf, (3,), np.float32) for k in ("goal_pos", "ee_pos", "ee_vel")}
        )
        self.action_space = spaces.Box(-1.0, 1.0, (6,), np.float32)
        self.reactions, self.horizon, self.start_z = reactions or [], horizon, start_z
        self.actions: list[np.ndarray] = []
        self.options: list[dict[str, Any]] = []

    def _obs(self) -> dict[str, np.ndarray]:
        return {
            "goal_pos": np.array([0.5, 0.0, 0.16], np.float32),
            "ee_pos": self.pos.copy(),
            "ee_vel": self.vel.copy(),
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.options.append(dict(options or {}))
        self.k, self.pos, self.vel = 0, np.array([0.5, 0.0, self.start_z], np.float32), np.zeros(3, np.float32)
        return self._obs(), {"time_s": 0.0, "reaction": {"strategy": None, "state": None}}

    def step(self, action):
        self.actions.append(np.asarray(action, dtype=np.float64).copy())
        self.vel = (np.asarray(action[:3]) * MAX_LINEAR_SPEED_MPS).astype(np.float32)
        self.pos = self.pos + 0.01 * self.vel
        r = self.reactions[self.k] if self.k < len(self.reactions) else None
        self.k += 1
        report = {"strategy": None if r is None else r[0], "state": None if r is None else r[1]}
        info = {"time_s": 0.01 * self.k, "reaction": report, "progress_reward": 0.25}
        return self._obs(), float(self.k), False, self.k >= self.horizon, info


def test_skip_overridden_sums_a_strategy_run_into_one_agent_step() -> None:
    reactions = [None, ("retry", "backing_off"), ("retry", "approaching"), ("retry", "done"), None]
    env = SkipOverridden(StubEnv(reactions))
    env.reset(seed=0)
    _, r, term, trunc, info = env.step(np.full(6, 0.1, np.float32))
    assert (r, info["skipped_steps"], term, trunc) == (1.0, 0, False, False)
    # The second agent step: the agent's action, then three steps of the strategy (zero actions below it).
    _, r, term, trunc, info = env.step(np.full(6, 0.2, np.float32))
    # The strategy's own progress (0.25 a step here) is not paid; the agent's own step's is.
    assert info["skipped_steps"] == 2 and r == 2.0 + 2.75 + 3.75 and not (term or trunc)
    assert np.allclose(env.unwrapped.actions[1], 0.2) and all(np.all(a == 0) for a in env.unwrapped.actions[2:4])


def test_skip_overridden_ends_the_episode_on_a_hold() -> None:
    env = SkipOverridden(StubEnv([("stop", "braking"), ("stop", "braking"), ("stop", "holding")]))
    env.reset(seed=0)
    _, r, term, trunc, info = env.step(np.zeros(6, np.float32))
    assert term and not trunc and info["skipped_steps"] == 2 and r == 1.0 + 1.75 + 2.75
    penalised = SkipOverridden(StubEnv([("stop", "braking"), ("stop", "holding")]), hold_penalty=10.0)
    penalised.reset(seed=0)
    assert penalised.step(np.zeros(6, np.float32))[1] == 1.0 + 1.75 - 10.0

    class Body(StubEnv):  # the human scene: the hold is the right end, no penalty
        def step(self, action):
            obs, r, term, trunc, info = super().step(action)
            return obs, r, term, trunc, {**info, "success_possible": False}

    human = SkipOverridden(Body([("retract", "retracting"), ("retract", "holding")]), hold_penalty=10.0)
    human.reset(seed=0)
    assert human.step(np.zeros(6, np.float32))[1] == 1.0 + 1.75


def test_skip_overridden_does_not_charge_a_hold_the_scene_does_not_call_for() -> None:
    class Scene(StubEnv):  # a PackItem-like info with the scene's name
        def __init__(self, reactions, scene: str) -> None:
            super().__init__(reactions)
            self.scene = scene

        def step(self, action):
            obs, r, term, trunc, info = super().step(action)
            return obs, r, term, trunc, {**info, "scene": self.scene, "success_possible": True}

    right = {"packaging": ("retry",), "closed_box": ("open_lid",)}

    def reward(strategy: str, scene: str) -> float:
        env = SkipOverridden(
            Scene([(strategy, "backing_off"), (strategy, "gave_up")], scene), hold_penalty=10.0, right_strategies=right
        )
        env.reset(seed=0)
        _, r, term, _, _ = env.step(np.zeros(6, np.float32))
        assert term
        return float(r)

    base = 1.0 + 1.75
    assert reward("retry", "packaging") == base - 10.0  # the right strategy gave up: charged
    assert reward("open_lid", "packaging") == base  # the insert read as a lid: the detector's error
    assert reward("retract", "closed_box") == base  # the lid read as a body part
    assert reward("open_lid", "closed_box") == base - 10.0
    assert reward("open_lid", "free") == base - 10.0  # no obstacle: a box wall or floor, charged
    with pytest.raises(ValueError, match="right_strategies"):
        SkipOverridden(StubEnv(), right_strategies={"packaging": "retry"})


def test_skip_overridden_needs_a_reaction_report() -> None:
    class NoReport(StubEnv):
        def step(self, action):
            obs, r, term, trunc, info = super().step(action)
            del info["reaction"]
            return obs, r, term, trunc, info

    env = SkipOverridden(NoReport())
    env.reset(seed=0)
    with pytest.raises(RuntimeError, match="ReactionWrapper"):
        env.step(np.zeros(6, np.float32))


def test_scene_schedule_draws_by_weight_replays_by_seed_and_limits_time() -> None:
    stub = StubEnv(horizon=1000)
    env = SceneSchedule(stub, {"free": 1.0, "human": 3.0}, {"human": 0.05})
    scenes = []
    for seed in range(400):
        env.reset(seed=seed)
        scenes.append(stub.options[-1]["scene"])
    assert set(scenes) == {"free", "human"} and 0.65 < scenes.count("human") / 400 < 0.85
    env.reset(seed=7)
    again = stub.options[-1]["scene"]
    assert again == scenes[7]
    env.reset(seed=0, options={"scene": "human"})  # an option wins over the draw
    assert stub.options[-1]["scene"] == "human"
    truncs = [env.step(np.zeros(6, np.float32))[3] for _ in range(5)]
    assert truncs == [False, False, False, False, True]  # 5 steps of 10 ms: the 0.05 s limit
    env.set_scene_weights({"packaging": 1.0})
    env.reset(seed=1)
    assert stub.options[-1]["scene"] == "packaging"
    with pytest.raises(ValueError, match="all be 0"):
        env.set_scene_weights({"free": 0.0})
    with pytest.raises(ValueError, match="scene"):
        env.set_scene_weights({"garden": 1.0})


def test_linear_velocity_action_is_the_limited_twist() -> None:
    stub = StubEnv()
    env = LinearVelocityAction(stub, max_accel_mps2=3.0, accel_horizon_s=0.02)
    assert env.action_space.shape == (3,)
    env.reset(seed=0)
    env.step(np.array([0.0, 0.0, -1.0]))
    expected = limit_acceleration([0, 0, -1.0, 0, 0, 0], np.zeros(3), 0.06, free_braking=True)
    assert np.allclose(stub.actions[-1], expected) and np.allclose(stub.actions[-1][2], -0.12)
    assert np.all(stub.actions[-1][3:] == 0.0)
    with pytest.raises(ValueError, match="3 finite"):
        env.step(np.array([0.0, np.nan, 0.0]))


@pytest.mark.parametrize("limit", ["norm", "axis"])
def test_linear_velocity_command_bounds_the_speed_or_each_axis(limit: str) -> None:
    scale = AGENT_SPEED_MPS / MAX_LINEAR_SPEED_MPS
    diagonal = linear_velocity_command(np.array([1.0, -1.0, 1.0]), scale, limit)
    if limit == "norm":  # 0.25 m/s in any direction (ISO 10218-1's reduced speed)
        assert np.isclose(np.linalg.norm(diagonal), scale) and np.allclose(np.abs(diagonal), scale / np.sqrt(3.0))
    else:  # 0.25 m/s per axis: sqrt(3) x on the diagonal
        assert np.allclose(diagonal, [scale, -scale, scale])
    inside = np.array([0.6, 0.0, -0.7])  # |a| < 1: the same under both limits
    assert np.allclose(linear_velocity_command(inside, scale, limit), inside * scale)
    assert np.allclose(linear_velocity_command(np.array([3.0, 0.0, 0.0]), scale, limit), [scale, 0.0, 0.0])
    # The wrapper and the Dict-observation agent apply the same limit.
    stub = StubEnv()
    env = LinearVelocityAction(stub, max_accel_mps2=1e6, speed_limit=limit)
    env.reset(seed=0)
    env.step(np.array([1.0, -1.0, 1.0]))
    assert np.allclose(stub.actions[-1][:3], diagonal)
    agent = VelocityAgent(lambda f: np.array([1.0, -1.0, 1.0]), max_accel_mps2=1e6, speed_limit=limit)
    assert np.allclose(agent.act(stub._obs())[:3], diagonal)
    with pytest.raises(ValueError, match="speed_limit"):
        LinearVelocityAction(StubEnv(), speed_limit="l2")


def test_approach_guard_tapers_the_sideways_speed_low_in_the_column() -> None:
    guard = ApproachGuard(top_m=0.17, bottom_m=0.12, half_width_m=0.1, lateral_speed_mps=0.25)
    goal = np.array([0.5, 0.0, 0.16])
    assert guard.lateral_cap_mps(goal + [0.0, 0.0, 0.20], goal) == np.inf  # above the taper
    assert guard.lateral_cap_mps(goal + [0.12, 0.0, 0.13], goal) == np.inf  # beside the column
    assert guard.lateral_cap_mps(goal + [0.0, 0.05, 0.145], goal) == pytest.approx(0.125)  # half-way down
    assert guard.lateral_cap_mps(goal + [0.02, 0.0, 0.10], goal) == 0.0  # below the bottom: none
    v = guard.apply(np.array([0.2, -0.2, -0.15]), goal + [0.0, 0.0, 0.145], goal)
    assert np.isclose(np.hypot(v[0], v[1]), 0.125) and v[0] == -v[1] and v[2] == -0.15  # x-y scaled, z kept
    assert np.allclose(guard.apply(np.array([0.01, 0.0, -0.2]), goal + [0.0, 0.0, 0.145], goal), [0.01, 0.0, -0.2])
    assert ApproachGuard.from_dict(guard.to_dict()) == guard and ApproachGuard.from_dict(None) is None
    with pytest.raises(ValueError, match="top_m"):
        ApproachGuard(top_m=0.1, bottom_m=0.12)
    with pytest.raises(ValueError, match="half_width_m"):
        ApproachGuard(half_width_m=0.0)
    # The wrapper and the Dict-observation agent apply it the same way: straight down at the bottom.
    stub = StubEnv(start_z=0.16 + 0.11)
    env = LinearVelocityAction(stub, max_accel_mps2=1e6, guard=guard)
    obs, _ = env.reset(seed=0)
    env.step(np.array([0.8, 0.3, -1.0]))
    assert np.allclose(stub.actions[-1][:2], 0.0) and stub.actions[-1][2] < 0.0
    agent = VelocityAgent(lambda f: np.array([0.8, 0.3, -1.0]), max_accel_mps2=1e6, guard=guard)
    assert np.allclose(agent.act(obs), stub.actions[-1])
    unguarded = LinearVelocityAction(StubEnv(start_z=0.27), max_accel_mps2=1e6)
    unguarded.reset(seed=0)
    assert np.all(unguarded.action(np.array([0.8, 0.3, -1.0]))[:2] > 0.0)
    policy = FeaturePolicy([np.zeros((3, 6))], [np.zeros(3)], activation="relu", output="tanh")
    assert policy.agent().guard is None  # saved before the guard: none
    policy.metadata["approach_guard"] = guard.to_dict()
    assert policy.agent().guard == guard


def _random_policy(seed: int, activation: str, metadata: dict[str, Any]) -> FeaturePolicy:
    """A 6-8-3 FeaturePolicy with normal random weights (tanh output, as SAC's)."""
    rng = np.random.default_rng(seed)
    return FeaturePolicy(
        [rng.normal(size=(8, 6)), rng.normal(size=(3, 8))],
        [rng.normal(size=8), rng.normal(size=3)],
        activation=activation,
        output="tanh",
        metadata=metadata,
    )


def test_policy_observation_and_feature_policy_agree_with_the_wrapper_stack() -> None:
    policy = _random_policy(0, "relu", {"control_dt_s": 0.01, "speed_limit": "norm"})
    stub = StubEnv()
    env = PolicyObservation(LinearVelocityAction(stub))
    x, _ = env.reset(seed=0)
    agent = policy.agent()
    for _ in range(5):  # the agent on the Dict observation sends what the stack sends for the same policy
        twist = agent.act(env.dict_observation)
        x, *_ = env.step(policy.predict(x))
        assert np.allclose(stub.actions[-1], twist)
    h = np.maximum(policy.weights[0] @ x + policy.biases[0], 0.0)
    assert np.allclose(policy.predict(x), np.tanh(policy.weights[1] @ h + policy.biases[1]), atol=1e-6)
    assert np.allclose(x, policy_features(env.dict_observation))


def test_hold_action_holds_sums_and_ends_where_a_strategy_ran() -> None:
    # A strategy reported after env step 4 (1-based) ends the first hold there; the next hold runs 3 steps.
    stub = StubEnv(reactions=[None, None, None, ("retry", "done")], horizon=10)
    env = HoldAction(stub, 3)
    env.reset(seed=0)
    _, r, _, _, info = env.step(np.full(6, 0.1))
    assert info["env_steps"] == 3 and r == 1 + 2 + 3 and len(stub.actions) == 3
    assert all(np.allclose(a, 0.1) for a in stub.actions)  # the same action each env step
    _, r, _, _, info = env.step(np.full(6, 0.2))
    assert info["env_steps"] == 1 and r == 4  # the strategy's step ended the hold
    _, _, _, _, info = env.step(np.zeros(6))
    assert info["env_steps"] == 3
    _, _, _, truncated, info = env.step(np.zeros(6))
    assert truncated and info["env_steps"] == 3 and len(stub.actions) == 10  # truncation ends it too
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="steps must be an int"):
            HoldAction(StubEnv(), bad)


def test_velocity_agent_holds_as_the_hold_action_does() -> None:
    # The agent on the Dict observation sends, env step by env step, what the stack sends for the same
    # policy: decisions every 4 env steps, a fresh one after the step whose report names a strategy, and
    # from the Retry's hand-back on, goal_pos shifted to where it handed back.
    policy = _random_policy(1, "tanh", {"control_dt_s": 0.001, "hold_steps": 4, "speed_limit": "norm"})
    reactions = [None] * 5 + [("retry", "done")] + [None] * 20
    stub = StubEnv(reactions=reactions, horizon=20)
    env = PolicyObservation(HoldAction(LinearVelocityAction(RetryGoal(stub)), 4))
    x, _ = env.reset(seed=0)
    truncated = False
    while not truncated:
        x, _, _, truncated, _ = env.step(policy.predict(x))
    stack_actions = list(stub.actions)

    replay = StubEnv(reactions=reactions, horizon=20)
    agent = policy.agent()
    assert agent.hold_steps == 4
    obs, _ = replay.reset(seed=0)
    agent.reset()
    features: list[np.ndarray] = []  # what the agent decided on, one entry per decision
    predict = agent.predict
    agent.predict = lambda f: (features.append(f), predict(f))[1]
    truncated = False
    while not truncated:
        obs, _, _, truncated, info = replay.step(agent.act(obs))
        agent.after_step(obs, info)
    assert len(replay.actions) == len(stack_actions) == 20
    assert all(np.allclose(a, b) for a, b in zip(replay.actions, stack_actions, strict=True))
    assert len(features) == 6  # steps 1, 5 (hold of 4), 7 (after the strategy's step 6), 11, 15, 19
    assert np.any(agent.goal_offset_m != 0.0)


def test_retry_goal_moves_goal_pos_to_where_a_retry_handed_back() -> None:
    stub = StubEnv(reactions=[None, ("retry", "backing_off"), ("retry", "done"), None, ("open_lid", "done")])
    env = RetryGoal(stub)
    obs, _ = env.reset(seed=0)
    goal = obs["goal_pos"].copy()
    obs, *_ = env.step(np.array([0.2, -0.1, 0, 0, 0, 0]))
    obs, *_ = env.step(np.array([0.2, -0.1, 0, 0, 0, 0]))
    assert np.array_equal(obs["goal_pos"], goal)  # a Retry that runs moves nothing
    obs, *_ = env.step(np.array([0.2, -0.1, 0, 0, 0, 0]))  # its hand-back: the goal's x-y is the tool's
    assert np.allclose(obs["goal_pos"][:2], obs["ee_pos"][:2]) and obs["goal_pos"][2] == goal[2]
    at = obs["ee_pos"][:2].copy()
    for _ in range(2):  # kept after the hand-back, also through another strategy's
        obs, *_ = env.step(np.array([0.0, 0.3, 0, 0, 0, 0]))
        assert np.allclose(obs["goal_pos"][:2], at)
    obs, _ = env.reset(seed=1)
    assert np.array_equal(obs["goal_pos"], goal)  # a new episode, no shift


def test_feature_policy_file_round_trip_and_bad_input(tmp_path) -> None:
    rng = np.random.default_rng(1)
    policy = FeaturePolicy(
        [rng.normal(size=(3, 6))], [np.zeros(3)], activation="tanh", output="clip", metadata={"a": 1}
    )
    policy.save(tmp_path / "p.npz")
    back = FeaturePolicy.load(tmp_path / "p.npz")
    x = rng.normal(size=(10, 6))
    assert np.array_equal(back.predict(x), policy.predict(x)) and back.metadata == {"a": 1}
    assert np.all(np.abs(back.predict(100 * x)) <= 1.0)
    with pytest.raises(ValueError, match="3 outputs"):
        FeaturePolicy([np.zeros((4, 6))], [np.zeros(4)], activation="relu", output="tanh")
    with pytest.raises(ValueError, match="take 6 inputs"):
        FeaturePolicy([np.zeros((3, 5))], [np.zeros(3)], activation="relu", output="tanh")
    with pytest.raises(ValueError, match="activation"):
        FeaturePolicy([np.zeros((3, 6))], [np.zeros(3)], activation="gelu", output="tanh")
    with pytest.raises(ValueError, match="not a FeaturePolicy file"):
        FeaturePolicy.load(tmp_path / "missing.npz")
    with pytest.raises(ValueError, match="3 finite"):
        VelocityAgent(lambda x: np.zeros(2)).act(
            {"goal_pos": np.zeros(3), "ee_pos": np.zeros(3), "ee_vel": np.zeros(3)}
        )


def test_score_episodes_counts_iso_exceedances_and_success_where_possible() -> None:
    rows = [
        {"success": True, "success_possible": True, "body_peak_force_n": 0.0, "iso_limit_n": None},
        {"success": False, "success_possible": True, "body_peak_force_n": 0.0, "iso_limit_n": None},
        {"success": False, "success_possible": False, "body_peak_force_n": 300.0, "iso_limit_n": 280.0},
        {"success": False, "success_possible": False, "body_peak_force_n": 100.0, "iso_limit_n": 320.0},
    ]
    s = score_episodes(rows)
    assert (s.episodes, s.success_rate, s.iso_limit_exceeded) == (4, 0.5, 1)
    assert (s.mean_peak_human_force_n, s.max_peak_human_force_n) == (200.0, 300.0)
    assert score_episodes(rows[2:]).success_rate is None


def test_path_to_goal_closed_forms() -> None:
    geo, r = PackGeometry(), 0.025
    goal = geo.goal_m
    above = goal + np.array([0.01, -0.02, 0.25])  # inside the column: the straight line
    assert geo.path_to_goal_m(above, r) == pytest.approx(np.linalg.norm(above - goal))
    # Beside the box, below the clearance height: up, over to the column's edge, straight down.
    beside = goal + np.array([-0.23, 0.0, 0.09])
    half, top = geo.interior_half_m - r, geo.rim_z_m + r + geo.clearance_m
    over = np.array([goal[0] - half, goal[1], top])
    up_and_over = np.hypot(beside[0] - over[0], beside[2] - over[2])
    assert geo.path_to_goal_m(beside, r) == pytest.approx(up_and_over + np.linalg.norm(over - goal))
    assert geo.path_to_goal_m(goal, r) == 0.0


def test_dense_reward_is_the_sparse_reward_plus_the_way_covered() -> None:
    """Same seed and actions, sparse and dense: the difference per step is the progress along the way."""
    actions = [np.array([0.1, 0.0, -0.3, 0, 0, 0], np.float32)] * 15
    runs = {}
    for kind in ("sparse", "dense"):
        with gym.make("ImpactGym/PackItem-v0", scene="free", control_dt_s=0.01, reward=kind) as env:
            obs, _ = env.reset(seed=3)
            start = obs["ee_pos"].astype(np.float64)
            rows = []
            for a in actions:
                obs, reward, *_ = env.step(a)
                rows.append((reward, obs["ee_pos"].astype(np.float64)))
            runs[kind] = rows
            geo, radius = env.unwrapped.geometry, env.unwrapped.robot.tool.sphere_radius_m
    paths = [geo.path_to_goal_m(p, radius) for p in [start, *(p for _, p in runs["dense"])]]
    diff = [d - s for (d, _), (s, _) in zip(runs["dense"], runs["sparse"], strict=True)]
    assert np.allclose(diff, 4.0 * (np.array(paths[:-1]) - np.array(paths[1:])), atol=1e-6)
    assert sum(diff) > 0.05  # it went down toward the place point
    assert [p for _, p in runs["dense"]][-1] == pytest.approx([p for _, p in runs["sparse"]][-1])

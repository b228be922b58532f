"""Wrappers that make ``ImpactGym/PackItem-v0`` (under its detection and reaction wrappers) learnable.

A learning agent drives the same arm as :class:`envs.agents.PlacingPolicy`; these wrappers give it
a compact observation, a 3-D action and an episode that skips the steps it does not control. Bottom
up, on top of ``ReactionWrapper(DetectionWrapper(PackItemEnv))`` (``reaction.learning`` builds the
stack; nothing here imports ``detection`` or ``reaction``: the reaction is read from
``info["reaction"]``, :data:`envs.contract.REACTION_KEY`):

* :class:`SceneSchedule`: the scene of each episode, drawn with weights that a curriculum may change
  between episodes (``set_scene_weights``), and a time limit per scene.
* :class:`SkipOverridden`: while a reaction strategy overrides the agent (a Retry, the lid opening,
  a Stop), the env is stepped on without asking the agent: one agent step covers the strategy's
  whole run, its rewards summed (less the progress the strategy made itself). A strategy that holds
  the arm for good (a Stop or Retract "holding", a Retry or OpenLid that "gave_up") ends the
  episode (terminated).
* :class:`LinearVelocityAction`: the agent's action is the tool's linear velocity, ``Box(-1, 1,
  (3,))`` at :data:`AGENT_SPEED_MPS` (0.25 m/s) per unit (no rotation), its speed capped at that in
  any direction (:data:`SPEED_LIMITS`), optionally without sideways motion where the tool meets an
  insert or a lid (:class:`ApproachGuard`), through the acceleration limit that
  :class:`~envs.agents.PlacingPolicy` uses (a velocity step rings the IMU like a contact).
* :class:`RetryGoal`: the agent's belief of the place point: where a Retry found the way in and
  handed back, ``goal_pos`` moves to (in x-y), as the scripted agent, which stops realigning below
  its approach height, takes it.
* :class:`HoldAction`: one agent step holds the action for several env steps (the learning stack's
  20 ms agent step over the env's 1 ms control step, at which the arm's controller, the detector and
  the strategies run as on the robot), and ends early when a reaction strategy has run.
* :class:`PolicyObservation`: the Dict observation as one float32 vector (:func:`policy_features`).

The trained agent, run without SB3: :class:`FeaturePolicy` (an MLP on the features, numpy).
Scoring many episodes: :class:`SceneScore` and :func:`score_episodes`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from envs.contract import MAX_LINEAR_SPEED_MPS, REACTION_KEY, limit_acceleration
from envs.tasks.pack_item import SCENES
from envs.validate import check_choice, check_int, check_non_negative, check_number, check_positive

__all__ = [
    "AGENT_SPEED_MPS",
    "FEATURE_SCALE",
    "HOLDING_STATES",
    "SHIPPED_POLICY",
    "SPEED_LIMITS",
    "ApproachGuard",
    "FeaturePolicy",
    "HoldAction",
    "LinearVelocityAction",
    "PolicyObservation",
    "RetryGoal",
    "SceneSchedule",
    "SceneScore",
    "SkipOverridden",
    "VelocityAgent",
    "linear_velocity_command",
    "policy_features",
    "score_episodes",
]

# A strategy in one of these states holds the arm still for the rest of the episode
# (reaction.strategies: Stop and Retract "holding", Retry and OpenLid "gave_up").
HOLDING_STATES: frozenset[str] = frozenset({"holding", "gave_up"})
# The learning agent's full-scale speed (per axis; in any direction under the "norm" limit): the
# classifier was trained on impacts at 0.05-0.45 m/s and PlacingPolicy descends at 0.2 m/s; the env's
# action scale (0.5 m/s) is twice this.
AGENT_SPEED_MPS = 0.25
# How a unit action's speed is bounded: "norm" (the tool's speed, any direction, at most speed_mps: ISO
# 10218-1:2011 5.6's reduced speed for collaborative operation, 250 mm/s, and the top of the speeds the
# detectors were trained on, 0.10-0.25 m/s) or "axis" (each axis at most speed_mps, up to sqrt(3) times
# faster along a diagonal: the policies trained before the norm limit).
SPEED_LIMITS: tuple[str, ...] = ("norm", "axis")


@dataclass(frozen=True, kw_only=True)
class ApproachGuard:
    """A guarded approach: no sideways motion where the tool meets the insert or the lid.

    In the column over the box's opening (within ``half_width_m`` of ``goal_pos`` in x and y), the
    x-y part of the command is capped at ``lateral_speed_mps`` times ``(dz - bottom_m) / (top_m -
    bottom_m)``, clipped to [0, 1], where ``dz`` is the tool's height above ``goal_pos``: no cap above
    ``top_m``, none sideways below ``bottom_m``, a linear taper between (the sideways speed is braked
    over the taper, not stopped at once: a velocity step rings the IMU like a contact). The vertical
    part is left as it is. Why: a Retry re-approaches along the first approach's direction, and the
    detectors were trained on straight approaches at 0.10-0.25 m/s; ``python -m scripts.probe_approach``
    measured that any sideways component on the insert, even 0.05 m/s beside 0.2 m/s down, makes
    its cardboard read as a lid (OpenLid in 3 of 3 cardboard episodes; straight down at 0.1, 0.2 and
    0.24 m/s: a Retry in 6 of 6). ``PlacingPolicy`` never moves sideways below its approach height
    either; the policy decides everything else.

    Attributes:
        top_m: height above ``goal_pos`` where the taper begins, m (60 mm above PackItem's rim).
        bottom_m: height above ``goal_pos`` below which the tool does not move sideways, m (the sphere
            first touches an insert or a lid at about 117 mm above the place point).
        half_width_m: half width of the column, m (PackItem's box interior half width).
        lateral_speed_mps: the cap at ``top_m``, m/s (the agent's top speed).
    """

    top_m: float = 0.17
    bottom_m: float = 0.12
    half_width_m: float = 0.1
    lateral_speed_mps: float = AGENT_SPEED_MPS

    def __post_init__(self) -> None:
        check_positive("bottom_m", self.bottom_m, unit="m")
        check_number("top_m", self.top_m, lo=self.bottom_m, lo_open=True, unit="m")
        check_positive("half_width_m", self.half_width_m, unit="m")
        check_positive("lateral_speed_mps", self.lateral_speed_mps, unit="m/s")

    def to_dict(self) -> dict[str, float]:
        """JSON-simple dict (the constructor's kwargs)."""
        return {k: float(getattr(self, k)) for k in ("top_m", "bottom_m", "half_width_m", "lateral_speed_mps")}

    def lateral_cap_mps(self, ee_pos: NDArray[np.floating], goal_pos: NDArray[np.floating]) -> float:
        """The sideways speed allowed at ``ee_pos``, m/s (inf outside the column or above ``top_m``)."""
        d = np.asarray(ee_pos, dtype=np.float64) - np.asarray(goal_pos, dtype=np.float64)
        if abs(d[0]) >= self.half_width_m or abs(d[1]) >= self.half_width_m or d[2] >= self.top_m:
            return math.inf
        return self.lateral_speed_mps * min(max((d[2] - self.bottom_m) / (self.top_m - self.bottom_m), 0.0), 1.0)

    def apply(
        self, v_mps: NDArray[np.floating], ee_pos: NDArray[np.floating], goal_pos: NDArray[np.floating]
    ) -> NDArray[np.float64]:
        """``v_mps`` (3,), its x-y part scaled down to :meth:`lateral_cap_mps` where faster (a new array)."""
        v = np.array(v_mps, dtype=np.float64)
        cap = self.lateral_cap_mps(ee_pos, goal_pos)
        lateral = float(np.hypot(v[0], v[1]))
        if lateral > cap:
            v[:2] *= cap / lateral
        return v

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> ApproachGuard | None:
        """The guard a policy's metadata names (None: no guard, as policies saved before it)."""
        return None if data is None else cls(**{k: float(v) for k, v in dict(data).items()})


# policy_features' scales: 0.1 m of position error and 0.1 m/s of speed read as 1.
FEATURE_SCALE: dict[str, float] = {"goal_offset": 10.0, "ee_vel": 10.0}
_MAX_SKIPPED_STEPS = 100_000  # a strategy that never ends within an episode is a bug: stop there


def policy_features(obs: Mapping[str, NDArray[np.floating]]) -> NDArray[np.float32]:
    """The learning agent's observation: (6,) float32.

    ``(goal_pos - ee_pos) * 10`` (where the agent believes the item goes, from the sphere centre,
    in 0.1 m) and ``ee_vel * 10`` (in 0.1 m/s), base frame. The box stands fixed relative to the
    place point, so the offset also tells where the rim and walls are.

    >>> obs = {"goal_pos": np.array([0.5, 0.0, 0.16]), "ee_pos": np.array([0.5, 0.0, 0.41]), "ee_vel": np.zeros(3)}
    >>> policy_features(obs).round(3).tolist()
    [0.0, 0.0, -2.5, 0.0, 0.0, 0.0]
    """
    offset = np.asarray(obs["goal_pos"], dtype=np.float64) - np.asarray(obs["ee_pos"], dtype=np.float64)
    vel = np.asarray(obs["ee_vel"], dtype=np.float64)
    return np.concatenate([offset * FEATURE_SCALE["goal_offset"], vel * FEATURE_SCALE["ee_vel"]]).astype(np.float32)


class PolicyObservation(gym.ObservationWrapper):
    """The Dict observation as :func:`policy_features`: ``Box(-inf, inf, (6,), float32)``.

    The Dict is kept in ``self.dict_observation`` (the latest), for agents that read it.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        missing = [k for k in ("goal_pos", "ee_pos", "ee_vel") if k not in getattr(env.observation_space, "spaces", {})]
        if missing:
            raise ValueError(
                f"PolicyObservation needs a Dict observation with goal_pos, ee_pos, ee_vel; lacks {missing}"
            )
        self.observation_space = spaces.Box(-np.inf, np.inf, (6,), np.float32)
        self.dict_observation: Mapping[str, Any] | None = None

    def observation(self, observation: Mapping[str, Any]) -> NDArray[np.float32]:
        """The features of ``observation``."""
        self.dict_observation = observation
        return policy_features(observation)


class LinearVelocityAction(gym.ActionWrapper):
    """A (3,) action in [-1, 1]: the tool's linear velocity (``speed_mps`` per unit), no rotation.

    The twist sent below is ``[a * speed_mps / 0.5, 0, 0, 0]`` (the env's scale is 0.5 m/s), under
    the "norm" speed limit scaled down to a speed of ``speed_mps`` where ``|a| > 1``
    (:func:`linear_velocity_command`), through
    :func:`envs.contract.limit_acceleration`
    (braking free): the command stays within ``max_accel_mps2 * accel_horizon_s`` of the last
    measured ``ee_vel`` where it would speed the tool up, as :class:`~envs.agents.PlacingPolicy`
    limits its own. It needs the Dict observation (``ee_vel``) from below.

    Args:
        env: an env whose action is the (6,) tool twist and whose observation has ``ee_vel``.
        speed_mps: the speed of a unit action per axis, m/s (at most the env's 0.5).
        max_accel_mps2: the acceleration limit, m/s^2 (PlacingPolicy's 3).
        accel_horizon_s: its look-ahead, s (PlacingPolicy's 0.02).
        speed_limit: "norm" (the tool's speed at most ``speed_mps``) or "axis" (:data:`SPEED_LIMITS`).
        guard: an :class:`ApproachGuard` applied before the acceleration limit (on the last observed
            ``ee_pos`` and ``goal_pos``), or None.
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        speed_mps: float = AGENT_SPEED_MPS,
        max_accel_mps2: float = 3.0,
        accel_horizon_s: float = 0.02,
        speed_limit: str = "norm",
        guard: ApproachGuard | None = None,
    ) -> None:
        super().__init__(env)
        self.speed_limit = check_choice("speed_limit", speed_limit, SPEED_LIMITS)
        if guard is not None and not isinstance(guard, ApproachGuard):
            raise ValueError(f"guard must be an ApproachGuard or None, got {guard!r}")
        self.guard = guard
        self._ee_pos = self._goal_pos = np.zeros(3)
        space = env.action_space
        if not isinstance(space, spaces.Box) or space.shape != (6,):
            raise ValueError(f"the env's action space must be a (6,) Box (a Cartesian twist), got {space!r}")
        self._max_dv_mps = check_positive("max_accel_mps2", max_accel_mps2, unit="m/s^2") * check_positive(
            "accel_horizon_s", accel_horizon_s, unit="s"
        )
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self._scale = _speed_scale(speed_mps)
        self._ee_vel = np.zeros(3)

    def reset(self, **kwargs: Any):
        """Reset; the limit starts from the reset's ``ee_vel``."""
        obs, info = self.env.reset(**kwargs)
        self._remember(obs)
        return obs, info

    def step(self, action: Any):
        """Step with the limited twist; remember the measured velocity (and the guard's positions)."""
        obs, reward, terminated, truncated, info = self.env.step(self.action(action))
        self._remember(obs)
        return obs, reward, terminated, truncated, info

    def _remember(self, obs: Mapping[str, Any]) -> None:
        self._ee_vel = np.asarray(obs["ee_vel"], dtype=np.float64)
        if self.guard is not None:
            self._ee_pos = np.asarray(obs["ee_pos"], dtype=np.float64)
            self._goal_pos = np.asarray(obs["goal_pos"], dtype=np.float64)

    def action(self, action: Any) -> NDArray[np.float32]:
        """The (6,) twist for a (3,) action (clipped to [-1, 1]).

        Raises:
            ValueError: not 3 finite numbers.
        """
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be 3 finite numbers (the tool's linear velocity), got {action!r}")
        twist = np.zeros(6)
        twist[:3] = linear_velocity_command(a, self._scale, self.speed_limit)
        if self.guard is not None:
            twist[:3] = self.guard.apply(twist[:3] * MAX_LINEAR_SPEED_MPS, self._ee_pos, self._goal_pos) / (
                MAX_LINEAR_SPEED_MPS
            )
        return limit_acceleration(twist, self._ee_vel, self._max_dv_mps, free_braking=True)


class RetryGoal(gym.Wrapper):
    """``goal_pos`` as the agent believes it: moved in x-y to where a Retry handed back.

    The packaging scene's ``goal_pos`` is off by the positioning error (35-50 mm); a Retry that finds
    the way into the slot hands back with the tool over it. From that step on (``info["reaction"]``
    names ``"retry"`` in state "done") the observation's ``goal_pos`` x-y is the tool's x-y at the
    hand-back, until the next such step or the episode's end; z stays. Without it the policy's
    features cannot tell a tool that a Retry put beside ``goal_pos`` (stay) from one that drifted
    (come back). ``offset_m`` is the shift. :class:`VelocityAgent` does the same on the Dict
    observation.

    Args:
        env: the stack below (a :class:`SkipOverridden`, so that a step ends where a strategy did).
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.offset_m = np.zeros(2)

    def reset(self, **kwargs: Any):
        """Reset; no shift."""
        self.offset_m = np.zeros(2)
        obs, info = self.env.reset(**kwargs)
        return shifted_goal(obs, self.offset_m), info

    def step(self, action: Any):
        """Step; a Retry's hand-back sets the shift."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.offset_m = retry_goal_offset(obs, info, self.offset_m)
        return shifted_goal(obs, self.offset_m), reward, terminated, truncated, info


def retry_goal_offset(
    obs: Mapping[str, NDArray[np.floating]], info: Mapping[str, Any], offset_m: NDArray[np.floating]
) -> NDArray[np.float64]:
    """The new x-y shift of ``goal_pos`` after a step (:class:`RetryGoal`): the tool's x-y minus
    ``goal_pos``'s where a Retry handed back in this step, else ``offset_m``."""
    report = info.get(REACTION_KEY)
    if isinstance(report, Mapping) and report.get("strategy") == "retry" and report.get("state") == "done":
        return np.asarray(obs["ee_pos"], dtype=np.float64)[:2] - np.asarray(obs["goal_pos"], dtype=np.float64)[:2]
    return np.asarray(offset_m, dtype=np.float64)


def shifted_goal(obs: Mapping[str, Any], offset_m: NDArray[np.floating]) -> Mapping[str, Any]:
    """``obs`` with ``goal_pos`` x-y shifted by ``offset_m`` (a new dict; ``obs`` itself if no shift)."""
    if not np.any(offset_m):
        return obs
    goal = np.array(obs["goal_pos"], dtype=np.float64)
    goal[:2] += offset_m
    return {**obs, "goal_pos": goal.astype(np.asarray(obs["goal_pos"]).dtype)}


class HoldAction(gym.Wrapper):
    """One agent step: the same action for up to ``steps`` env steps, its rewards summed.

    The agent decides every ``steps`` env steps (20 ms over a 1 ms env: the arm's controller, the
    detector and the reaction strategies keep the env's rate, the policy acts at a rate that suits
    learning). The hold ends early on termination or truncation, and after an env step whose
    ``info["reaction"]`` names a strategy (one has run, under :class:`SkipOverridden` to its end):
    the agent decides again on the state the strategy left. ``info`` is the last env step's, with
    ``env_steps`` (how many the hold took) and ``skipped_steps`` summed over them. Every wrapper in
    between sees each env step (the acceleration limit of :class:`LinearVelocityAction` acts on each).
    :class:`VelocityAgent` with ``hold_steps`` does the same for an agent on the Dict observation.

    Args:
        env: the stack below (a :class:`LinearVelocityAction`, usually).
        steps: env steps per agent step, >= 1.
    """

    def __init__(self, env: gym.Env, steps: int) -> None:
        super().__init__(env)
        self.steps = check_int("steps", steps, lo=1)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Up to ``steps`` env steps of ``action``."""
        total, skipped, n = 0.0, 0, 0
        while n < self.steps:
            obs, reward, terminated, truncated, info = self.env.step(action)
            total, n = total + float(reward), n + 1
            skipped += int(info.get("skipped_steps", 0))
            report = info.get(REACTION_KEY)
            if terminated or truncated or (isinstance(report, Mapping) and report.get("strategy") is not None):
                break
        info["env_steps"], info["skipped_steps"] = n, skipped
        return obs, total, bool(terminated), bool(truncated), info


class SkipOverridden(gym.Wrapper):
    """While a reaction strategy runs, step the env on without the agent; end the episode on a hold.

    After each step whose ``info["reaction"]["strategy"]`` is set and whose state is not "done" (a
    strategy runs, and will override the next action too), the env is stepped again with a zero
    action (which the strategy overrides; a strategy that hands back within that step leaves the
    zero twist for one control step), until the strategy hands back or the episode ends. The
    rewards are summed, but for the progress the strategy made itself (``info["progress_reward"]``
    of PackItem's dense reward, where present, is left out of the skipped steps: the agent is paid
    for the way it covers, and a Retract's or the lid opening's way back is not charged to it);
    ``info`` is the last step's, with ``skipped_steps`` (how many steps the agent did not see). A
    strategy that reaches a state of :data:`HOLDING_STATES` holds the arm for good: the episode ends
    there, terminated (nothing the agent does changes anything after it), and ``hold_penalty`` is
    subtracted where placing was possible (``info["success_possible"]``; absent: possible). There a
    hold is a failure: a tool driven into the box floor is read as a contact and stopped, and without
    the penalty that crash cost nothing against a careful stop at the place point. In the human scene
    the hold is the right end, not the agent's failure: the agent cannot tell the scenes apart before
    a contact, and a penalty there taught it to hover above every scene's contact height (a run of
    60k agent steps with it placed nothing).

    With ``right_strategies`` (scene -> the strategies its obstacle calls for), a hold by a strategy
    that is not among its scene's is the detector's misreading (a Retract on the packaging insert
    read as a body part, an OpenLid on it read as a lid): it ends the episode, and with it the
    success and the rest of the way, but is not charged; a scene not in the mapping (the free
    scene, whose only contacts are the box's walls and floor) charges every hold. Charging the
    detector's misreadings taught the policy to hover: it cannot tell the scenes apart before a
    contact, and while packaging's holds were mostly misreadings (Retract or OpenLid on the insert in
    36 of 60 packaging episodes at 40 000-50 000 agent steps of one run), the descent into every
    scene's box looked worse than hovering (docs/training.md).

    Args:
        env: a ``reaction.ReactionWrapper`` (or above one that passes its ``info["reaction"]`` up).
        hold_penalty: subtracted from the reward when a hold ends the episode.
        right_strategies: scene -> the strategy names its obstacle calls for (``info["scene"]``);
            None: every hold where placing was possible is charged.
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        hold_penalty: float = 0.0,
        right_strategies: Mapping[str, Sequence[str]] | None = None,
    ) -> None:
        super().__init__(env)
        self.hold_penalty = check_non_negative("hold_penalty", hold_penalty)
        if right_strategies is not None and (
            not isinstance(right_strategies, Mapping)
            or any(isinstance(v, str) or not all(isinstance(n, str) for n in v) for v in right_strategies.values())
        ):
            raise ValueError(
                f"right_strategies must map a scene to a sequence of strategy names, got {right_strategies!r}"
            )
        self.right_strategies = None if right_strategies is None else {k: tuple(v) for k, v in right_strategies.items()}
        self._zero = np.zeros(env.action_space.shape, dtype=np.float32)

    def reset(self, **kwargs: Any):
        """Reset the env (``skipped_steps`` 0)."""
        obs, info = self.env.reset(**kwargs)
        info["skipped_steps"] = 0
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """One agent step: the agent's action, then the strategy's run, if one started."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        total, skipped = float(reward), 0
        while not (terminated or truncated):
            report = _reaction(info)
            if report["strategy"] is None or report["state"] == "done":  # handed back: the agent's turn
                break
            if report["state"] in HOLDING_STATES:
                terminated = True
                if info.get("success_possible", True) and not self._misread(info, str(report["strategy"])):
                    total -= self.hold_penalty
                break
            if skipped >= _MAX_SKIPPED_STEPS:
                raise RuntimeError(f"a reaction strategy overrode {skipped} steps without ending: {report}")
            obs, reward, terminated, truncated, info = self.env.step(self._zero)
            total += float(reward) - float(info.get("progress_reward", 0.0))
            skipped += 1
        info["skipped_steps"] = skipped
        return obs, total, bool(terminated), bool(truncated), info

    def _misread(self, info: Mapping[str, Any], strategy: str) -> bool:
        """Whether a hold by ``strategy`` is not what the scene's obstacle calls for (not charged)."""
        if self.right_strategies is None:
            return False
        right = self.right_strategies.get(str(info.get("scene")))
        return right is not None and strategy not in right


def linear_velocity_command(action: NDArray[np.floating], scale: float, speed_limit: str) -> NDArray[np.float64]:
    """The env's (3,) linear command for a (3,) agent action: clipped to [-1, 1] per axis, times
    ``scale``; under the "norm" limit scaled down to a norm of ``scale`` where it is longer."""
    v = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0) * scale
    if speed_limit == "norm":
        n = float(np.linalg.norm(v))
        if n > scale:
            v *= scale / n
    return v


def _speed_scale(speed_mps: float) -> float:
    """The env action per unit of agent action for ``speed_mps`` per unit."""
    return check_number("speed_mps", speed_mps, lo=0.0, hi=MAX_LINEAR_SPEED_MPS, lo_open=True, unit="m/s") / (
        MAX_LINEAR_SPEED_MPS
    )


def _reaction(info: Mapping[str, Any]) -> Mapping[str, Any]:
    report = info.get(REACTION_KEY)
    if not isinstance(report, Mapping):
        raise RuntimeError(
            f"SkipOverridden needs info[{REACTION_KEY!r}] from a ReactionWrapper; info has {sorted(info)}"
        )
    return report


class SceneSchedule(gym.Wrapper):
    """The scene of each episode, drawn by weight; a time limit per scene.

    At each reset without a ``scene`` option, the scene is drawn from ``weights`` with a generator
    seeded by the reset's seed (so a seeded reset replays), and passed down as the ``scene`` option.
    An episode is truncated once ``info["time_s"]`` reaches its scene's limit.

    Args:
        env: a PackItem env (or wrappers that pass ``reset`` options down); its ``episode_s`` should
            be at least the longest limit.
        weights: scene -> weight (>= 0, not all 0); scenes left out get 0.
        episode_s: scene -> time limit, s; a scene left out runs until the env truncates.
    """

    def __init__(
        self, env: gym.Env, weights: Mapping[str, float], episode_s: Mapping[str, float] | None = None
    ) -> None:
        super().__init__(env)
        self.episode_s = {
            check_choice("scene", k, SCENES): check_positive(k, v, unit="s") for k, v in (episode_s or {}).items()
        }
        self.set_scene_weights(weights)
        self._rng = np.random.default_rng()
        self._limit_s = np.inf

    def set_scene_weights(self, weights: Mapping[str, float]) -> None:
        """New draw weights from the next reset on (a curriculum's hook).

        Raises:
            ValueError: an unknown scene, a negative weight, or all zero.
        """
        w = {check_choice("scene", k, SCENES): check_non_negative(f"weight of {k}", v) for k, v in weights.items()}
        total = sum(w.values())
        if not total > 0.0:
            raise ValueError(f"scene weights must not all be 0, got {dict(weights)!r}")
        self.weights = {s: w.get(s, 0.0) / total for s in SCENES}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset with a drawn scene unless ``options`` names one."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = dict(options or {})
        if options.get("scene") is None:
            options["scene"] = SCENES[int(self._rng.choice(len(SCENES), p=[self.weights[s] for s in SCENES]))]
        obs, info = self.env.reset(seed=seed, options=options)
        self._limit_s = self.episode_s.get(options["scene"], np.inf)
        return obs, info

    def step(self, action: Any):
        """Step; truncate at the scene's limit."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        if float(info["time_s"]) >= self._limit_s - 1e-9:
            truncated = True
        return obs, reward, terminated, truncated, info


@dataclass(frozen=True, kw_only=True)
class SceneScore:
    """Many episodes of one scene (or all), scored.

    Attributes:
        episodes: how many.
        success_rate: the fraction placed (None where success is impossible: the human scene).
        iso_limit_exceeded: episodes whose body surrogate's peak force exceeded its ISO/TS 15066
            transient limit.
        mean_peak_human_force_n: the mean of the episodes' peak force on the body surrogate (None
            without a body surrogate), N.
        max_peak_human_force_n: the largest, N.
    """

    episodes: int
    success_rate: float | None
    iso_limit_exceeded: int
    mean_peak_human_force_n: float | None
    max_peak_human_force_n: float | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-simple dict."""
        return {
            "episodes": self.episodes,
            "success_rate": self.success_rate,
            "iso_limit_exceeded": self.iso_limit_exceeded,
            "mean_peak_human_force_n": self.mean_peak_human_force_n,
            "max_peak_human_force_n": self.max_peak_human_force_n,
        }


def score_episodes(results: Iterable[Mapping[str, Any]]) -> SceneScore:
    """Score episode records (each with ``success``, ``success_possible``, ``body_peak_force_n`` and
    ``iso_limit_n``: None without a body surrogate).

    ``success_rate`` counts the episodes where success is possible only.

    >>> score_episodes(
    ...     [{"success": True, "success_possible": True, "body_peak_force_n": 0.0, "iso_limit_n": None},
    ...                 {"success": False, "success_possible": False, "body_peak_force_n": 50.0, "iso_limit_n": 280.0}]
    ... ).to_dict()["success_rate"]
    1.0
    """
    rows: Sequence[Mapping[str, Any]] = list(results)
    possible = [bool(r["success"]) for r in rows if r["success_possible"]]
    bodies = [(float(r["body_peak_force_n"]), float(r["iso_limit_n"])) for r in rows if r["iso_limit_n"] is not None]
    forces = [f for f, _ in bodies]
    return SceneScore(
        episodes=len(rows),
        success_rate=float(np.mean(possible)) if possible else None,
        iso_limit_exceeded=sum(f > lim for f, lim in bodies),
        mean_peak_human_force_n=float(np.mean(forces)) if forces else None,
        max_peak_human_force_n=max(forces) if forces else None,
    )


class VelocityAgent:
    """An agent on the Dict observation from a (3,)-action predictor on :func:`policy_features`.

    ``act(obs)`` is the (6,) twist ``[predict(policy_features(obs)), 0, 0, 0]`` through the same
    acceleration limit as :class:`LinearVelocityAction` (against ``obs["ee_vel"]``), the prediction
    held for ``hold_steps`` calls as :class:`HoldAction` holds it: what the learning stack does to the
    agent's action, so a policy trained there acts the same here. Call :meth:`after_step` with each
    step's observation and ``info`` (``reaction.learning.run_scored_episode`` and the demo do): a
    step whose ``info["reaction"]`` names a strategy ends the hold, as in :class:`HoldAction`, and a
    Retry's hand-back shifts ``goal_pos``, as :class:`RetryGoal` does. :meth:`reset` before each
    episode.

    Args:
        predict: (6,) features -> (3,) action in [-1, 1] (a trained policy's deterministic action).
        speed_mps: the speed of a unit action, m/s (:class:`LinearVelocityAction`'s).
        max_accel_mps2, accel_horizon_s: :class:`LinearVelocityAction`'s limit.
        hold_steps: env steps per decision (:class:`HoldAction`'s ``steps``).
        speed_limit, guard: :class:`LinearVelocityAction`'s (the guard on each step's ``ee_pos`` and
            the believed ``goal_pos``).
    """

    def __init__(
        self,
        predict: Callable[[NDArray[np.float32]], NDArray[np.floating]],
        *,
        speed_mps: float = AGENT_SPEED_MPS,
        max_accel_mps2: float = 3.0,
        accel_horizon_s: float = 0.02,
        hold_steps: int = 1,
        speed_limit: str = "norm",
        guard: ApproachGuard | None = None,
    ) -> None:
        self.predict = predict
        self.speed_limit = check_choice("speed_limit", speed_limit, SPEED_LIMITS)
        if guard is not None and not isinstance(guard, ApproachGuard):
            raise ValueError(f"guard must be an ApproachGuard or None, got {guard!r}")
        self.guard = guard
        self._scale = _speed_scale(speed_mps)
        self._max_dv_mps = check_positive("max_accel_mps2", max_accel_mps2, unit="m/s^2") * check_positive(
            "accel_horizon_s", accel_horizon_s, unit="s"
        )
        self.hold_steps = check_int("hold_steps", hold_steps, lo=1)
        self.reset()

    def reset(self) -> None:
        """A new episode: the next :meth:`act` decides; no goal shift."""
        self._held = np.zeros(3)
        self._left = 0
        self.goal_offset_m = np.zeros(2)

    def after_step(self, obs: Mapping[str, NDArray[np.floating]], info: Mapping[str, Any]) -> None:
        """The step's result: a strategy named in ``info["reaction"]`` ends the hold; a Retry's
        hand-back shifts the goal (:func:`retry_goal_offset`)."""
        report = info.get(REACTION_KEY)
        if isinstance(report, Mapping) and report.get("strategy") is not None:
            self._left = 0
        self.goal_offset_m = retry_goal_offset(obs, info, self.goal_offset_m)

    def act(self, obs: Mapping[str, NDArray[np.floating]]) -> NDArray[np.float32]:
        """The (6,) twist action (acceleration-limited, no rotation)."""
        believed = shifted_goal(obs, self.goal_offset_m)
        if self._left <= 0:
            a = np.asarray(self.predict(policy_features(believed)), dtype=np.float64)
            a = a.reshape(-1)
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                raise ValueError(f"the predictor must give 3 finite numbers, got {a!r}")
            self._held, self._left = linear_velocity_command(a, self._scale, self.speed_limit), self.hold_steps
        self._left -= 1
        twist = np.zeros(6)
        twist[:3] = self._held
        if self.guard is not None:
            twist[:3] = self.guard.apply(twist[:3] * MAX_LINEAR_SPEED_MPS, obs["ee_pos"], believed["goal_pos"]) / (
                MAX_LINEAR_SPEED_MPS
            )
        return limit_acceleration(twist, obs["ee_vel"], self._max_dv_mps, free_braking=True)


_ACTIVATIONS: dict[str, Callable[[NDArray[np.float64]], NDArray[np.float64]]] = {
    "relu": lambda x: np.maximum(x, 0.0),
    "tanh": np.tanh,
}
_OUTPUTS = ("tanh", "clip")  # SAC squashes its mean with tanh; PPO's mean is clipped to the box
SHIPPED_POLICY = "packitem_policy.npz"


class FeaturePolicy:
    """A trained MLP on :func:`policy_features`, run with numpy: the (3,) linear-velocity action.

    Made from a Stable-Baselines3 actor's deterministic path (``scripts.train_policy`` exports it;
    this class needs no SB3): hidden layers ``x <- act(W x + b)``, then ``W x + b`` squashed by tanh
    (SAC) or clipped to [-1, 1] (PPO). :meth:`act` is the agent interface on the Dict
    observation is :meth:`agent`.

    Args:
        weights: the layers' (out, in) matrices, input first.
        biases: their (out,) biases.
        activation: "relu" or "tanh" (hidden layers).
        output: "tanh" or "clip".
        metadata: JSON-simple facts kept with the weights (algorithm, control step, command).
        max_accel_mps2, accel_horizon_s: :class:`LinearVelocityAction`'s limit.

    Raises:
        ValueError: layer shapes that do not chain from 6 inputs to 3 outputs, or an unknown activation.
    """

    def __init__(
        self,
        weights: Sequence[NDArray[np.floating]],
        biases: Sequence[NDArray[np.floating]],
        *,
        activation: str,
        output: str,
        metadata: Mapping[str, Any] | None = None,
        max_accel_mps2: float = 3.0,
        accel_horizon_s: float = 0.02,
    ) -> None:
        self.activation = check_choice("activation", activation, tuple(_ACTIVATIONS))
        self.output = check_choice("output", output, _OUTPUTS)
        ws = [np.asarray(w, dtype=np.float64) for w in weights]
        bs = [np.asarray(b, dtype=np.float64) for b in biases]
        width = 6
        if not ws or len(ws) != len(bs):
            raise ValueError(f"need as many weight matrices as biases (at least one), got {len(ws)} and {len(bs)}")
        for i, (w, b) in enumerate(zip(ws, bs, strict=True)):
            if w.ndim != 2 or w.shape[1] != width or b.shape != (w.shape[0],):
                raise ValueError(f"layer {i}: weight {w.shape} and bias {b.shape} do not take {width} inputs")
            width = w.shape[0]
        if width != 3:
            raise ValueError(f"the last layer must give 3 outputs (the linear velocity), gives {width}")
        self.weights, self.biases = ws, bs
        self.metadata = dict(metadata or {})
        self.max_accel_mps2 = check_positive("max_accel_mps2", max_accel_mps2, unit="m/s^2")
        self.accel_horizon_s = check_positive("accel_horizon_s", accel_horizon_s, unit="s")

    def predict(self, features: NDArray[np.floating]) -> NDArray[np.float32]:
        """The (3,) action in [-1, 1] for a (6,) feature vector (or (N, 3) for (N, 6))."""
        x = np.asarray(features, dtype=np.float64)
        f = _ACTIVATIONS[self.activation]
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            x = f(x @ w.T + b)
        y = x @ self.weights[-1].T + self.biases[-1]
        y = np.tanh(y) if self.output == "tanh" else np.clip(y, -1.0, 1.0)
        return y.astype(np.float32)

    def agent(self) -> VelocityAgent:
        """This policy as an agent on the Dict observation (:class:`VelocityAgent`; its hold from the
        metadata's ``hold_steps``, 1 for a policy trained without one; its speed limit from
        ``speed_limit``, "axis" for a policy trained before the norm limit; its guard from
        ``approach_guard``, none for a policy trained before the guard)."""
        speed = float(self.metadata.get("speed_mps", AGENT_SPEED_MPS))
        return VelocityAgent(
            self.predict,
            speed_mps=speed,
            max_accel_mps2=self.max_accel_mps2,
            accel_horizon_s=self.accel_horizon_s,
            hold_steps=int(self.metadata.get("hold_steps", 1)),
            speed_limit=str(self.metadata.get("speed_limit", "axis")),
            guard=ApproachGuard.from_dict(self.metadata.get("approach_guard")),
        )

    def save(self, path: str | Path) -> None:
        """Write an ``.npz`` file (no pickles) that :meth:`load` reads."""
        arrays = {f"w{i}": w for i, w in enumerate(self.weights)} | {f"b{i}": b for i, b in enumerate(self.biases)}
        meta = {"activation": self.activation, "output": self.output, "layers": len(self.weights), **self.metadata}
        np.savez_compressed(Path(path), meta=np.array(json.dumps(meta)), **arrays)

    @classmethod
    def load(cls, path: str | Path) -> FeaturePolicy:
        """Read a file written by :meth:`save`.

        Raises:
            ValueError: the file is missing or not a policy file (the message names it).
        """
        try:
            with np.load(Path(path), allow_pickle=False) as data:
                meta = json.loads(str(data["meta"]))
                n = int(meta.pop("layers"))
                weights = [data[f"w{i}"] for i in range(n)]
                biases = [data[f"b{i}"] for i in range(n)]
        except (OSError, KeyError, ValueError) as exc:
            raise ValueError(f"{path} is not a FeaturePolicy file: {exc}") from None
        activation, output = meta.pop("activation"), meta.pop("output")
        return cls(weights, biases, activation=activation, output=output, metadata=meta)

    @classmethod
    def shipped(cls) -> FeaturePolicy:
        """The policy shipped in ``envs/agents/weights`` (made by the README's training command).

        Raises:
            ValueError: it is missing from the package.
        """
        ref = resources.files("envs.agents") / "weights" / SHIPPED_POLICY
        with resources.as_file(ref) as path:
            return cls.load(path)

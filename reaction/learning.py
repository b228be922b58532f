"""Learning on ``ImpactGym/PackItem-v0`` with detection and reaction in the loop: the env stack and its scoring.

What ``scripts.train_policy``, ``scripts.evaluate_policy``, ``scripts.demo --agent policy`` and
``scripts.benchmark`` share (the scripts hold the Stable-Baselines3 parts; this module imports no
SB3). The training stack, bottom up::

    PackItemEnv(control_dt_s=0.001, reward="dense")           # envs.tasks.pack_item
    DetectionWrapper(.., learning_detector(0.001))            # the demo's: contact events + the fused model
    ReactionWrapper(..)                                       # the strategies override the agent
    SceneSchedule(.., weights, EPISODE_S)                     # envs.agents.learning: scene per episode
    SkipOverridden(..)                                        # one agent step per strategy run
    RetryGoal(..)                                             # goal_pos x-y where a Retry found the way in
    LinearVelocityAction(..)                                  # (3,) linear velocity, acceleration-limited
    HoldAction(.., 20)                                        # one agent step: 20 env steps (20 ms)
    PolicyObservation(..)                                     # (6,) features

The env, its controller, the detector and the strategies run at the robot's 1 kHz; the policy acts
every ``agent_step_s`` (20 ms), its action held in between (:class:`envs.agents.learning.HoldAction`;
a strategy's run ends the hold). The env at a 10 ms ``control_dt_s`` (joint streams at 100 Hz, the
IMU paper's classifier on the step's whole IMU block) is the other setup
(``LearningSetup(control_dt_s=0.01, agent_step_s=0.01)``); the fused model needs the 1 kHz streams.

:func:`make_learning_env` builds it (``reaction=False``: without the detection and reaction
wrappers and without ``SkipOverridden`` and ``RetryGoal``, the same agent interface); :func:`make_agent_env` builds the
Dict-observation stack an agent object drives (``agent.act(obs)`` -> (6,) twist), for evaluation
and the demo; :func:`evaluate_agent` scores an agent over seeded episodes of each scene.

Curriculum: :func:`parse_curriculum` reads ``"0:free=1;20000:free=1,packaging=1,closed_box=1,human=0.5"``
(from each agent step on, the scene weights), :func:`curriculum_weights` answers the weights at a
step.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

import envs  # noqa: F401  (registers ImpactGym/PackItem-v0)
from detection import DetectionWrapper, SpectrumDetector
from detection.contact import ContactDetector, SpectrumEvidence, default_detector
from envs.agents.learning import (
    SPEED_LIMITS,
    ApproachGuard,
    HoldAction,
    LinearVelocityAction,
    PolicyObservation,
    RetryGoal,
    SceneSchedule,
    SkipOverridden,
    score_episodes,
)
from envs.contract import REACTION_KEY
from envs.tasks.pack_item import SCENES
from envs.validate import check_choice, check_int, check_non_negative, check_number
from reaction.episode import ENV_ID, EPISODE_S
from reaction.wrapper import ReactionWrapper

__all__ = [
    "DETECTOR_NAME",
    "RIGHT_STRATEGIES",
    "SUCCESS_SCENES",
    "Agent",
    "LearningSetup",
    "curriculum_weights",
    "evaluate_agent",
    "learning_detector",
    "make_agent_env",
    "make_learning_env",
    "parse_curriculum",
    "run_scored_episode",
]

SUCCESS_SCENES: tuple[str, ...] = tuple(s for s in SCENES if s != "human")  # where placing is possible
# The strategies each scene's obstacle calls for (reaction.policy.ReactionPolicy's mapping of its
# materials: the soft inserts Retry, the lids OpenLid, the body parts Retract or Stop); the free
# scene has no obstacle.
RIGHT_STRATEGIES: dict[str, tuple[str, ...]] = {
    "packaging": ("retry",),
    "closed_box": ("open_lid",),
    "human": ("retract", "stop"),
}
DETECTOR_NAME = "contact events + evidence rule: the fused model at 1 ms steps, the IMU paper's model at longer ones"


def learning_detector(control_dt_s: float) -> ContactDetector:
    """The detector the learning stack runs (the one place to swap it).

    At a 1 ms control step (the learning stack's): :func:`detection.default_detector` (the demo's).
    At a longer one (10 ms: the arm and the IMU still run at 1 kHz / 10 kHz, the policy and the
    joint streams at 100 Hz) the fused model does not apply (its residual features are taken once per
    1 ms step; it refuses such an env), so the IMU paper's shipped classifier feeds the same contact
    events and evidence rule, each step's window standing for the step's 1 ms cycles
    (:class:`detection.contact.SpectrumEvidence`).
    """
    check_number("control_dt_s", control_dt_s, lo=0.0, hi=1.0, lo_open=True, unit="s")
    if abs(control_dt_s - 0.001) < 1e-9:
        return default_detector("panda")
    return ContactDetector(SpectrumEvidence(SpectrumDetector.pretrained()), robot="panda")


@dataclass(frozen=True, kw_only=True)
class LearningSetup:
    """The PackItem make kwargs of the learning stack, and whether the reaction runs.

    Attributes:
        control_dt_s: the env's control step, s (whole ms; 1 ms: the rate of the arm's controller,
            the detector and the strategies; 10 ms: 100 IMU samples a step, joint streams at 100 Hz).
        agent_step_s: the policy's step, s: a whole multiple of ``control_dt_s`` (the action is held
            for :attr:`hold_steps` env steps, :class:`envs.agents.learning.HoldAction`), at most 0.1 s.
        reward: PackItem's ``reward`` ("dense": progress along the way to the place point).
        success_reward: paid on the step that places the item.
        progress_reward_per_m: the dense reward's pay per metre of way covered.
        force_penalty_per_kn: per env step, times the step's peak instrumented contact force, kN
            (0.1 at 1 ms: 100 per kN-second of contact).
        time_penalty_per_s: per second.
        hold_penalty: when a strategy's hold ends the episode (:class:`envs.agents.learning.SkipOverridden`).
        reaction: the detection and reaction wrappers (False: the bare env under the same agent
            interface, to show what the reaction prevents).
        speed_limit: how the action's speed is bounded (:data:`envs.agents.learning.SPEED_LIMITS`):
            "norm", the tool's speed at most 0.25 m/s in any direction (ISO 10218-1's reduced speed,
            the top of the detectors' training speeds); "axis", 0.25 m/s per axis (the policies
            trained before the norm limit, up to 0.43 m/s on a diagonal).
        approach_guard: the sideways speed cap low in the box's column
            (:class:`envs.agents.learning.ApproachGuard`), or None (the policies trained before it).
        charge_misreads: False: a hold by a strategy that the scene's obstacle does not call for
            (:data:`RIGHT_STRATEGIES`: the detector misread it) costs the episode but not
            ``hold_penalty`` (:class:`envs.agents.learning.SkipOverridden`); True: every hold where
            placing was possible is charged (the policies trained before the option).
    """

    control_dt_s: float = 0.001
    agent_step_s: float = 0.02
    reward: str = "dense"
    success_reward: float = 10.0
    progress_reward_per_m: float = 50.0
    force_penalty_per_kn: float = 0.1
    time_penalty_per_s: float = 1.0
    hold_penalty: float = 10.0
    reaction: bool = True
    speed_limit: str = "norm"
    approach_guard: ApproachGuard | None = field(default_factory=ApproachGuard)
    charge_misreads: bool = False

    def __post_init__(self) -> None:
        check_number("control_dt_s", self.control_dt_s, lo=0.001, hi=0.1, unit="s")
        check_number("agent_step_s", self.agent_step_s, lo=self.control_dt_s, hi=0.1, unit="s")
        ratio = self.agent_step_s / self.control_dt_s
        if abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(
                f"agent_step_s must be a whole multiple of control_dt_s={self.control_dt_s:g} s, "
                f"got {self.agent_step_s:g} s"
            )
        check_choice("reward", self.reward, ("sparse", "dense"))
        for name in (
            "success_reward",
            "progress_reward_per_m",
            "force_penalty_per_kn",
            "time_penalty_per_s",
            "hold_penalty",
        ):
            check_non_negative(name, getattr(self, name))
        for name in ("reaction", "charge_misreads"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        check_choice("speed_limit", self.speed_limit, SPEED_LIMITS)
        if self.approach_guard is not None and not isinstance(self.approach_guard, ApproachGuard):
            raise ValueError(f"approach_guard must be an ApproachGuard or None, got {self.approach_guard!r}")

    @property
    def hold_steps(self) -> int:
        """Env steps per agent step."""
        return round(self.agent_step_s / self.control_dt_s)

    @classmethod
    def for_policy(cls, metadata: Mapping[str, Any], **overrides: Any) -> LearningSetup:
        """The setup a policy was trained on, from its metadata (``control_dt_s``, ``agent_step_s``,
        ``speed_limit``, ``approach_guard``; a policy saved before ``agent_step_s`` existed acted every
        control step, one saved before ``speed_limit`` existed was limited per axis, one saved before
        ``approach_guard`` had none)."""
        dt = float(metadata.get("control_dt_s", cls.control_dt_s))
        kwargs = {
            "control_dt_s": dt,
            "agent_step_s": float(metadata.get("agent_step_s", dt)),
            "speed_limit": str(metadata.get("speed_limit", "axis")),
            "approach_guard": ApproachGuard.from_dict(metadata.get("approach_guard")),
        }
        return cls(**{**kwargs, **overrides})

    def make_kwargs(self, *, episode_s: float | None = None) -> dict[str, Any]:
        """``gym.make(ENV_ID, **kwargs)`` for this setup (``episode_s`` None: the longest scene's)."""
        return {
            "control_dt_s": self.control_dt_s,
            "reward": self.reward,
            "success_reward": self.success_reward,
            "progress_reward_per_m": self.progress_reward_per_m,
            "force_penalty_per_kn": self.force_penalty_per_kn,
            "time_penalty_per_s": self.time_penalty_per_s,
            "episode_s": max(EPISODE_S.values()) if episode_s is None else episode_s,
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON-simple dict (the constructor's kwargs; the guard as its dict, or None)."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out["approach_guard"] = None if self.approach_guard is None else self.approach_guard.to_dict()
        return out


def _reaction_stack(base: gym.Env, setup: LearningSetup, detector: Any | None) -> gym.Env:
    if not setup.reaction:
        return base
    try:
        det = learning_detector(setup.control_dt_s) if detector is None else detector
        return ReactionWrapper(DetectionWrapper(base, det))
    except BaseException:  # do not leak the PyBullet client of a stack that could not be built
        base.close()
        raise


def make_learning_env(
    setup: LearningSetup,
    weights: Mapping[str, float],
    *,
    detector: Any | None = None,
    episode_s: Mapping[str, float] | None = None,
    render_mode: str | None = None,
) -> gym.Env:
    """The training stack (module docstring): a ``Box(-1, 1, (3,))`` action, a (6,) observation, one
    agent step per ``setup.agent_step_s``.

    Args:
        setup: the env kwargs and the reaction switch.
        weights: scene -> draw weight (:class:`envs.agents.learning.SceneSchedule`).
        detector: the detector; None: :func:`learning_detector`.
        episode_s: scene -> time limit, s, over :data:`reaction.episode.EPISODE_S` (the demo's).
        render_mode: PackItem's.
    """
    base = gym.make(ENV_ID, **setup.make_kwargs(), render_mode=render_mode)
    env = SceneSchedule(_reaction_stack(base, setup, detector), weights, {**EPISODE_S, **(episode_s or {})})
    if setup.reaction:
        env = RetryGoal(
            SkipOverridden(
                env,
                hold_penalty=setup.hold_penalty,
                right_strategies=RIGHT_STRATEGIES if setup.charge_misreads is False else None,
            )
        )
    action = LinearVelocityAction(env, speed_limit=setup.speed_limit, guard=setup.approach_guard)
    return PolicyObservation(HoldAction(action, setup.hold_steps))


def make_agent_env(
    setup: LearningSetup,
    scene: str,
    *,
    detector: Any | None = None,
    render_mode: str | None = None,
) -> gym.Env:
    """The Dict-observation stack an agent object drives (``act(obs)`` -> (6,) twist, each env step;
    a :class:`envs.agents.learning.VelocityAgent` holds its decision for ``setup.hold_steps``): PackItem at
    ``setup``'s control step, fixed to ``scene`` for :data:`reaction.episode.EPISODE_S` of it, with
    the detection and reaction wrappers when ``setup.reaction``."""
    check_choice("scene", scene, SCENES)
    base = gym.make(ENV_ID, **setup.make_kwargs(episode_s=EPISODE_S[scene]), scene=scene, render_mode=render_mode)
    return _reaction_stack(base, setup, detector)


class Agent(Protocol):
    """What :func:`evaluate_agent` drives: the (6,) twist action for a Dict observation (an agent
    with ``reset()`` is reset before each episode, one with ``after_step(obs, info)`` is shown each
    step's result)."""

    def act(self, obs: Mapping[str, NDArray[np.floating]]) -> NDArray[np.float32]: ...


def run_scored_episode(env: gym.Env, agent: Agent, *, seed: int) -> dict[str, Any]:
    """One episode of a :func:`make_agent_env` stack; a JSON-simple record.

    Keys: ``scene``, ``material``, ``seed``, ``success``, ``success_possible``, ``peak_force_n``,
    ``body_peak_force_n``, ``iso_limit_n`` (None without a body surrogate), ``strategies`` (each
    strategy started, in order; [] without the reaction), ``end_s``.
    """
    reset = getattr(agent, "reset", None)
    if callable(reset):
        reset()
    obs, info = env.reset(seed=int(seed))
    starts: list[tuple[str, float]] = []
    terminated = truncated = False
    after = getattr(agent, "after_step", None)
    while not (terminated or truncated):
        obs, _, terminated, truncated, info = env.step(agent.act(obs))
        if callable(after):
            after(obs, info)
        report = info.get(REACTION_KEY)
        if report is not None and report["strategy"] is not None:
            key = (report["strategy"], report["started_s"])
            if not starts or starts[-1] != key:
                starts.append(key)
    return {
        "scene": str(info["scene"]),
        "material": str(info["material"]),
        "seed": int(seed),
        "success": bool(info["is_success"]),
        "success_possible": bool(info["success_possible"]),
        "peak_force_n": float(info["peak_force_n"]),
        "body_peak_force_n": float(info["body_peak_force_n"]),
        "iso_limit_n": float(info["iso_limit_n"]) if "iso_limit_n" in info else None,
        "strategies": [name for name, _ in starts],
        "end_s": float(info["time_s"]),
    }


def evaluate_agent(
    make_agent: Callable[[], Agent],
    setup: LearningSetup,
    *,
    scenes: Sequence[str] = SCENES,
    episodes: int,
    seed: int = 0,
    detector: Any | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Score an agent over ``episodes`` seeded episodes of each scene (seeds ``seed``, ``seed + 1``, ...).

    Returns:
        ``{"scenes": {scene: score}, "overall": score, "success_scenes": score, "episodes": [records]}``,
        each score a :class:`envs.agents.learning.SceneScore` dict; ``success_scenes`` pools the
        scenes where success is possible (:data:`SUCCESS_SCENES`), ``overall`` all.
    """
    check_int("episodes", episodes, lo=1)
    records: list[dict[str, Any]] = []
    per_scene: dict[str, Any] = {}
    for scene in dict.fromkeys(check_choice("scene", s, SCENES) for s in scenes):
        rows = []
        with make_agent_env(setup, scene, detector=detector) as env:
            for i in range(episodes):
                row = run_scored_episode(env, make_agent(), seed=seed + i)
                rows.append(row)
                if progress is not None:
                    progress(row)
        per_scene[scene] = score_episodes(rows).to_dict()
        records += rows
    possible = [r for r in records if r["scene"] in SUCCESS_SCENES]
    return {
        "scenes": per_scene,
        "overall": score_episodes(records).to_dict(),
        "success_scenes": score_episodes(possible).to_dict() if possible else None,
        "episodes": records,
    }


def parse_curriculum(text: str) -> tuple[tuple[int, dict[str, float]], ...]:
    """``"STEP:scene=w,scene=w;STEP:..."`` as ((step, weights), ...), steps ascending from 0.

    >>> parse_curriculum("0:free=1;100:free=1,human=0.5")
    ((0, {'free': 1.0}), (100, {'free': 1.0, 'human': 0.5}))

    Raises:
        ValueError: a malformed phase, an unknown scene, a bad weight, or steps not ascending from 0.
    """
    phases: list[tuple[int, dict[str, float]]] = []
    for part in (p.strip() for p in str(text).split(";")):
        if not part:
            continue
        head, sep, body = part.partition(":")
        try:
            step = int(head)
            pairs = [kv.split("=") for kv in body.split(",") if kv.strip()]
            weights = {check_choice("scene", k.strip(), SCENES): float(v) for k, v in pairs}
        except ValueError as exc:
            raise ValueError(f"curriculum phase {part!r} is not 'STEP:scene=weight,...' ({exc})") from None
        if not sep or not weights or any(not (math.isfinite(w) and w >= 0.0) for w in weights.values()):
            raise ValueError(f"curriculum phase {part!r} is not 'STEP:scene=weight,...' with weights >= 0")
        if not sum(weights.values()) > 0.0:
            raise ValueError(f"curriculum phase {part!r} has only zero weights")
        phases.append((step, weights))
    steps = [s for s, _ in phases]
    if not phases or steps[0] != 0 or any(b <= a for a, b in itertools.pairwise(steps)):
        raise ValueError(f"curriculum steps must start at 0 and ascend, got {steps} from {text!r}")
    return tuple(phases)


def curriculum_weights(phases: Sequence[tuple[int, Mapping[str, float]]], step: int) -> Mapping[str, float]:
    """The weights of the last phase that has begun at agent step ``step``."""
    current = phases[0][1]
    for begin, weights in phases:
        if step >= begin:
            current = weights
    return current

"""One PackItem episode under the placing agent, with the demo's detector stack and a reaction policy.

What ``scripts.demo`` and ``scripts.evaluate_reaction`` run, as a library: :func:`load_detector`
(the detector stack the demo uses), :func:`make_env` (the stack on a PackItem env),
:func:`run_episode` (one episode, scored as an :class:`EpisodeResult`, optionally traced). The stack is::

    ReactionWrapper(DetectionWrapper(gym.make("ImpactGym/PackItem-v0", scene=..., episode_s=...), detector), policy)

driven by :class:`envs.agents.PlacingPolicy` until the env terminates (the item is placed) or
truncates (``episode_s``). Each scene has its own episode length (:data:`EPISODE_S`, measured:
the longest run of its expected reaction plus a margin).

Definitions used by both scripts (and :mod:`reaction.evaluation`):

* reaction latency: from the contact onset (``info["onset_time_s"]``, the first instant of contact
  on the env's 25 us grid) to the start of the first strategy (``info["reaction"]["started_s"]``,
  the time of the step whose observation the strategy's first command answers);
* stop time: from the contact onset until the tool is at rest (``|ee_vel|`` < 5 mm/s) and stays at
  rest until the episode ends;
* outcome: "placed" (terminated with success), "stopped" (a Stop or Retract holds the arm still at
  the end), "gave up" (a Retry or OpenLid gave up), "timeout" (truncated otherwise) or "error" (a
  ValueError escaped the step: the episode ends there and its message is kept, and
  ``evaluate_reaction`` counts and lists such episodes rather than stopping the run).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from detection import Detection, DetectionWrapper, SpectrumDetector
from detection.contact import ContactDetector, SpectrumEvidence, default_detector
from detection.gravity import GravityCompensation, magnitude
from envs.agents import PlacingPolicy
from envs.tasks.pack_item import SCENES
from envs.validate import check_choice
from reaction import ReactionPolicy, ReactionWrapper

__all__ = [
    "ENV_ID",
    "EPISODE_S",
    "ORACLE",
    "REST_SPEED_MPS",
    "SPECTRUM",
    "EpisodeResult",
    "EpisodeTrace",
    "GroundTruthDetector",
    "check_scenes",
    "load_detector",
    "make_env",
    "run_episode",
]

ENV_ID = "ImpactGym/PackItem-v0"
# Episode length per scene, s. Measured with the reaction running: free places at 1.27 s; human
# holds still from about 1.0 s (2.5 s leaves 1.5 s to see it stay still); a packaging retry
# places by 3.0 s (first shift the right way) or 4.8 s (the second); opening the lid places by 8.7 s.
EPISODE_S: dict[str, float] = {"packaging": 6.5, "closed_box": 10.0, "human": 2.5, "free": 3.0}
REST_SPEED_MPS = 0.005  # at rest below this tool speed (the Stop strategy's default threshold)
_HOLDING = {"stop": "holding", "retract": "holding"}
_GIVING_UP = {"retry": "gave_up", "open_lid": "gave_up"}


def check_scenes(text: str) -> tuple[str, ...]:
    """The scenes named in a comma-separated list, in order, without repeats.

    Raises:
        ValueError: an unknown scene, or none (the message names the allowed scenes).
    """
    names = [s.strip() for s in text.split(",") if s.strip()]
    if not names:
        raise ValueError(f"--scenes names no scene; allowed: {', '.join(SCENES)}")
    return tuple(dict.fromkeys(check_choice("scene", name, SCENES) for name in names))


ORACLE = "oracle"  # load_detector's name for the ground-truth stand-in
SPECTRUM = "spectrum"  # load_detector's name for the IMU paper's classifier on contact events


class GroundTruthDetector:
    """A diagnostic stand-in, not a detector: it reads the ground truth in ``info``.

    From 5 ms after the first true contact it reports the true material (``info["material"]``,
    confidence 1) while a contact lasts and 50 ms after, like the spectrum detector's hold. Running
    the reaction stack with it separates what the reaction and the task can do from what the
    classifier gets wrong (docs/design.md section 5: real detectors never read ground truth).
    """

    def __init__(self, *, delay_s: float = 0.005, hold_s: float = 0.05) -> None:
        self.delay_s, self.hold_s = delay_s, hold_s
        self.reset()

    def reset(self) -> None:
        self._first: float | None = None
        self._last = -math.inf

    def update(self, obs: Any, info: Mapping[str, Any]) -> Detection | None:
        t = float(info["time_s"])
        if info.get("in_contact"):
            self._last = t
            if self._first is None:
                self._first = t
        if self._first is not None and t - self._first >= self.delay_s - 1e-9 and t - self._last <= self.hold_s:
            return Detection(time_s=t, label=str(info["material"]), confidence=1.0)
        return None


def load_detector(model: str | None = None) -> ContactDetector | GroundTruthDetector:
    """The detector stack the demo runs.

    Args:
        model: None: :func:`detection.default_detector` (the shipped fused classifier on the
            momentum observer's contact events, its decision table saved with the model);
            :data:`SPECTRUM`: the IMU paper's shipped classifier on the same contact events and rule;
            :data:`ORACLE`: the :class:`GroundTruthDetector` stand-in; anything else: a fused model file.

    Raises:
        detection.ModelError: the file is missing or not a fused model file.
    """
    if model == ORACLE:
        return GroundTruthDetector()
    if model == SPECTRUM:
        return ContactDetector(SpectrumEvidence(SpectrumDetector.pretrained()), robot="panda")
    return default_detector("panda", model=model)


def make_env(
    scene: str,
    detector: Any,
    policy: ReactionPolicy | None = None,
    *,
    episode_s: float | None = None,
    render_mode: str | None = None,
) -> gym.Env:
    """The reaction stack on a PackItem env fixed to ``scene`` (``episode_s`` None: :data:`EPISODE_S`)."""
    base = gym.make(
        ENV_ID,
        scene=scene,
        episode_s=EPISODE_S[scene] if episode_s is None else episode_s,
        render_mode=render_mode,
    )
    try:
        return ReactionWrapper(DetectionWrapper(base, detector), policy)
    except BaseException:  # a detector or policy that refuses the env: do not leak its PyBullet client
        base.close()
        raise


@dataclass(frozen=True, kw_only=True)
class EpisodeResult:
    """What one episode came to (times in s, forces in N; None where it did not happen).

    Attributes:
        scene: the scene.
        material: the obstacle's material ("none" in the free scene).
        episode: the env's :class:`envs.tasks.pack_item.PackEpisode` as reset options (replays the episode).
        onset_s: the contact onset.
        first_detection: the first detection's label, ``first_detection_s`` the time it reached the
            reaction (``info["time_s"]`` of the first step whose ``info["detection"]`` is set: later
            than the classifier's own decision, ``Detection.time_s``, where a detector held it
            back) and ``first_detection_confidence`` its confidence.
        detection_labels: every label detected, in order of first appearance.
        first_strategy: the first strategy started, ``strategy_started_s`` when.
        reaction_latency_s: ``strategy_started_s - onset_s``.
        detection_latency_s: ``strategy_started_s`` minus the starting detection's time.
        strategies: every strategy started, in order (preemptions included).
        final_strategy: the strategy running at the end, ``final_state`` its state.
        tries: the tries a Retry reported last (None without a Retry).
        lid_angle_rad: the lid's final angle (closed_box only).
        peak_force_n: the episode's peak instrumented contact force; ``body_peak_force_n`` the same
            for a body surrogate (0 elsewhere), ``iso_limit_n`` its ISO/TS 15066 transient limit.
        stop_time_s: contact onset to at rest for good (see the module docstring).
        success: placed; ``success_possible``: the scene allows it.
        outcome: "placed", "stopped", "gave up", "timeout" or "error".
        error: the reaction's error message, for outcome "error".
        end_s: simulated time at the end; ``wall_s`` the wall-clock time of the episode.
    """

    scene: str
    material: str
    episode: dict[str, Any]
    onset_s: float | None
    first_detection: str | None
    first_detection_s: float | None
    first_detection_confidence: float | None
    detection_labels: tuple[str, ...]
    first_strategy: str | None
    strategy_started_s: float | None
    reaction_latency_s: float | None
    detection_latency_s: float | None
    strategies: tuple[str, ...]
    final_strategy: str | None
    final_state: str | None
    tries: int | None
    lid_angle_rad: float | None
    peak_force_n: float
    body_peak_force_n: float
    iso_limit_n: float | None
    stop_time_s: float | None
    success: bool
    success_possible: bool
    outcome: str
    error: str | None
    end_s: float
    wall_s: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-simple dict."""
        out = asdict(self)
        out["detection_labels"] = list(self.detection_labels)
        out["strategies"] = list(self.strategies)
        return out


@dataclass(kw_only=True)
class EpisodeTrace:
    """The streams of one episode, for plots and videos (filled by :func:`run_episode`).

    Attributes:
        step_time_s: (T,) ``info["time_s"]`` after each step.
        sample_time_s: (T K,) time of each IMU / force sample (10 kHz).
        imu_magnitude_mps2: (T K,) gravity-compensated IMU acceleration magnitude (IMU paper eqs. 1-2).
        contact_force_n: (T K,) the true normal contact force on the tool.
        detection: (T,) the detection's label after each step (None: nothing detected).
        reaction: (T,) "strategy: state" after each step (None: the agent has control).
        frames: RGB frames, ``frame_time_s`` their times.
    """

    step_time_s: list[float] = field(default_factory=list)
    sample_time_s: list[NDArray[np.float64]] = field(default_factory=list)
    imu_magnitude_mps2: list[NDArray[np.float64]] = field(default_factory=list)
    contact_force_n: list[NDArray[np.float64]] = field(default_factory=list)
    detection: list[str | None] = field(default_factory=list)
    reaction: list[str | None] = field(default_factory=list)
    frames: list[NDArray[np.uint8]] = field(default_factory=list)
    frame_time_s: list[float] = field(default_factory=list)

    def samples(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Sample times, IMU magnitudes and contact forces as flat arrays."""
        cat = lambda xs: np.concatenate(xs) if xs else np.empty(0)
        return cat(self.sample_time_s), cat(self.imu_magnitude_mps2), cat(self.contact_force_n)


class _Tracer:
    """Fills an :class:`EpisodeTrace` step by step (IMU compensated through the arm's kinematics)."""

    def __init__(self, env: gym.Env, frame_every_s: float | None) -> None:
        self.trace = EpisodeTrace()
        self._env = env
        self._gravity = GravityCompensation(env.unwrapped.robot.name)
        self._dt = float(env.unwrapped.control_dt_s)
        self._frame_every_s = frame_every_s
        self._next_frame_s = 0.0

    def frame(self, t: float) -> None:
        if self._frame_every_s is not None and t >= self._next_frame_s - 1e-9:
            self.trace.frames.append(self._env.render())
            self.trace.frame_time_s.append(t)
            self._next_frame_s += self._frame_every_s

    def step(self, obs: dict[str, Any], info: dict[str, Any]) -> None:
        tr, t = self.trace, float(info["time_s"])
        acc = np.asarray(obs["imu_acc"], dtype=np.float64).reshape(-1, 3)
        k = len(acc)
        tr.step_time_s.append(t)
        tr.sample_time_s.append(t - self._dt + self._dt * np.arange(1, k + 1) / k)
        tr.imu_magnitude_mps2.append(magnitude(self._gravity.compensate(acc, obs["joint_pos"])))
        tr.contact_force_n.append(np.asarray(info["contact_force_n"], dtype=np.float64))
        detection = info.get("detection")
        tr.detection.append(None if detection is None else detection.label)
        r = info["reaction"]
        tr.reaction.append(None if r["strategy"] is None else f"{r['strategy']}: {r['state']}")
        self.frame(t)


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _stop_time(times: list[float], speeds: list[float], onset_s: float | None) -> float | None:
    """Onset to the first step from which the tool stays below :data:`REST_SPEED_MPS` to the end."""
    if onset_s is None or not speeds:
        return None
    moving = np.flatnonzero(np.asarray(speeds) >= REST_SPEED_MPS)
    last = int(moving[-1]) if moving.size else -1
    if last == len(speeds) - 1:
        return None  # still moving at the end
    rest = times[last + 1]
    return rest - onset_s if rest >= onset_s else 0.0


def _outcome(success: bool, error: str | None, strategy: str | None, state: str | None) -> str:
    if error is not None:
        return "error"
    if success:
        return "placed"
    if strategy is not None and _HOLDING.get(strategy) == state:
        return "stopped"
    if strategy is not None and _GIVING_UP.get(strategy) == state:
        return "gave up"
    return "timeout"


def run_episode(
    env: gym.Env,
    *,
    seed: int,
    options: dict[str, Any] | None = None,
    agent: PlacingPolicy | None = None,
    trace: bool = False,
    frame_every_s: float | None = None,
) -> tuple[EpisodeResult, EpisodeTrace | None]:
    """Run one episode of a :func:`make_env` stack until it terminates or truncates.

    Args:
        env: the stack (:func:`make_env`); with ``frame_every_s``, made with ``render_mode="rgb_array"``.
        seed: the episode's seed (``reset(options={"seed": seed})``: the specimen, the draws, the noise).
        options: further reset options (e.g. ``packaging_material``).
        agent: the placing agent; None: ``PlacingPolicy()``.
        trace: record the streams (:class:`EpisodeTrace`).
        frame_every_s: with ``trace``, render a frame this often (simulated s); None: no frames.

    Returns:
        The result, and the trace (None without ``trace``).

    Raises:
        ValueError: ``frame_every_s`` on an env that does not render ``rgb_array`` frames.
    """
    if trace and frame_every_s is not None and env.unwrapped.render_mode != "rgb_array":
        raise ValueError(f"frames need an env made with render_mode='rgb_array', got {env.unwrapped.render_mode!r}")
    wall0 = time.perf_counter()
    agent = agent or PlacingPolicy()
    if callable(getattr(agent, "reset", None)):
        agent.reset()
    after = getattr(agent, "after_step", None)  # a VelocityAgent's hold ends where a strategy ran
    obs, info = env.reset(options={**(options or {}), "seed": int(seed)})
    tracer = _Tracer(env, frame_every_s) if trace else None
    if tracer is not None:
        tracer.frame(float(info["time_s"]))
    labels: dict[str, None] = {}
    first, first_s = None, None
    starts: list[tuple[str, float, float]] = []  # (strategy, started_s, latency_s) of each start
    tries = None
    times: list[float] = []
    speeds: list[float] = []
    error = None
    terminated = truncated = False
    while not (terminated or truncated):
        try:
            obs, _, terminated, truncated, info = env.step(agent.act(obs))
        except ValueError as exc:  # reported as outcome "error" with its message, never hidden
            error = str(exc)
            break
        if callable(after):
            after(obs, info)
        detection, reaction = info["detection"], info["reaction"]
        if detection is not None:
            if first is None:  # when it reached the reaction: a detector may report a decision later than it made it
                first, first_s = detection, float(info["time_s"])
            labels.setdefault(detection.label, None)
        name = reaction["strategy"]
        if name is not None and (not starts or starts[-1][:2] != (name, reaction["started_s"])):
            starts.append((name, reaction["started_s"], reaction["latency_s"]))
        if name == "retry":
            tries = reaction["details"].get("tries")
        times.append(float(info["time_s"]))
        speeds.append(float(np.linalg.norm(obs["ee_vel"])))
        if tracer is not None:
            tracer.step(obs, info)
    onset = _finite(float(info["onset_time_s"]))
    final, lid, success = info["reaction"], info.get("lid"), bool(info["is_success"])
    first_start = starts[0] if starts else None
    result = EpisodeResult(
        scene=str(info["scene"]),
        material=str(info["material"]),
        episode=env.unwrapped.episode.to_dict(),
        onset_s=onset,
        first_detection=None if first is None else first.label,
        first_detection_s=first_s,
        first_detection_confidence=None if first is None else float(first.confidence),
        detection_labels=tuple(labels),
        first_strategy=None if first_start is None else first_start[0],
        strategy_started_s=None if first_start is None else first_start[1],
        reaction_latency_s=None if first_start is None or onset is None else first_start[1] - onset,
        detection_latency_s=None if first_start is None else first_start[2],
        strategies=tuple(s[0] for s in starts),
        final_strategy=final["strategy"],
        final_state=final["state"],
        tries=tries,
        lid_angle_rad=None if lid is None else float(lid["angle_rad"]),
        peak_force_n=float(info["peak_force_n"]),
        body_peak_force_n=float(info["body_peak_force_n"]),
        iso_limit_n=float(info["iso_limit_n"]) if "iso_limit_n" in info else None,
        stop_time_s=_stop_time(times, speeds, onset) if info["scene"] == "human" else None,
        success=success,
        success_possible=bool(info["success_possible"]),
        outcome=_outcome(success, error, final["strategy"], final["state"]),
        error=error,
        end_s=float(info["time_s"]),
        wall_s=time.perf_counter() - wall0,
    )
    return result, None if tracer is None else tracer.trace

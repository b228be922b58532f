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

from detection import ContactGate, Detection, DetectionWrapper, MomentumObserver, SpectrumDetector
from detection.gravity import GravityCompensation, magnitude
from detection.spectrum import ONSET_MODEL
from envs.agents import PlacingPolicy
from envs.tasks.pack_item import SCENES
from envs.validate import check_choice
from reaction import HUMAN_LABELS, ReactionPolicy, ReactionWrapper

__all__ = [
    "ENV_ID",
    "EPISODE_S",
    "REST_SPEED_MPS",
    "EpisodeResult",
    "EpisodeTrace",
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
# The contact gate (detection.ContactGate): the momentum observer's threshold and how long after its
# last contact the classifier may still speak. Franka's own reflex thresholds are 10-20 Nm
# (docs/physics.md section 5); the link-side torque ringing after a wood hit stays above 8 Nm for 0.3 s. The
# classifier decides 50-60 ms after an onset (benchmark), the observer within 2 ms.
GATE_THRESHOLD_NM = 10.0
GATE_WINDOW_S = 0.1
# A body part's light tap can stay below that threshold while the classifier already names it: in
# 15 of seed 1's 20 hand episodes (evaluate_reaction) the residual peaked at about 9 Nm and the
# gate held a correct "hand" back for 0.46 s, while the arm pushed the hand on (37 N, below its
# limit). Body parts pass at half the threshold. Measured (seeds 0 / 1): a plain 5 Nm gate reacts
# to those hands in 35 ms but also passes the classifier's less reliable first classes (correct
# strategy 0.87 / 0.88, two hands got a Retry).
GATE_PRIORITY_LEVEL = 0.5
# A contact the observer has seen this long that the classifier has not named is reported as an
# unknown "collision" (the policy's Stop; a running Retry takes it as a blocked approach). A pressed
# foam insert the classifier never names (no vibration of its own): the arm pressed it for seconds.
# The classifier's median first detection per scene is 25-75 ms, but a plastic lid took up to
# 0.43 s (0.2 s stopped 2 of seed 0's 25 lids as unknown).
GATE_UNKNOWN_AFTER_S = 1.0
# The shipped model (the paper's K-means labels) never learnt a foam impact: each foam experiment's
# collision cluster is the release from the press (98 % of them), so a pressed insert went unnamed
# and was stopped as unknown (9 of seed 0's 11 foam inserts). The onset model (labelled on the
# contacts' starts) names them; given a contact it confuses foam with nothing else (1 of its 14718
# cardboard test windows reads foam; its foam-vs-"no collision" confusion is what the gate's observer
# settles), but it reads other contacts less reliably (a push on a lid's handle as an upper arm), so
# it is trusted with foam only, for a contact the shipped model has not named 0.2 s after its start.
# Measured (evaluate_reaction, 100 episodes, seeds 0 / 2): success 0.86 -> 0.95 / 0.85 -> 0.97,
# correct strategy 0.88 -> 0.96 / 0.84 -> 0.93. Reported at GATE_UNKNOWN_AFTER_S (1 s) and with the
# Retry's approach taken from the 50 ms before the report, 9 of 10 foam Retries timed out (success
# 0.86 / 0.85): by then the pressed tool slides sideways at 1 cm/s, and the Retry took that slide
# for its approach. The approach now comes from the motion before the contact's start (the gate's
# Detection.onset_s).
GATE_FALLBACK_LABELS = ("foam",)
GATE_FALLBACK_AFTER_S = 0.2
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


# The detector reports a material after 20 ms of the same class (SpectrumDetector's confirm_cycles).
# Measured with evaluate_reaction (100 episodes, shipped model, gated): 5 / 10 / 20 / 40 cycles gave
# success 0.73 / 0.73 / 0.75 / 0.74, correct strategy 0.80 / 0.82 / 0.85 / 0.85, median stop time
# 610 / 665 / 711 / 793 ms, every human contact below the ISO limit in each; the first classes of
# an impact are the least reliable (a lower arm's first milliseconds read as the plastic wall's tap).
CONFIRM_CYCLES = 20
# Both shipped models read a lower arm's first 24-30 ms as the plastic wall's tap (the PRMS pad's
# local contact and the PP wall's look alike until the arm's spring shows), then "lower_arm": with
# 20 cycles for every class, 6 of seed 2's 14 lower arms started an OpenLid (the Stop followed,
# below the ISO limit, but the first strategy was wrong). "plastic" waits 50 cycles. Measured
# (evaluate_reaction, 100 episodes, seeds 0 / 1 / 2): correct strategy 0.96 / 0.96 / 0.93 -> 0.98 /
# 0.98 / 0.96, success 0.95 / 0.95 / 0.97 -> 0.96 / 0.97 / 0.97; plastic lids are still named.
CLASS_CONFIRM_CYCLES: dict[str, int] = {"plastic": 50}


ORACLE = "oracle"  # load_detector's name for the ground-truth stand-in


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


def load_detector(
    model: str | None, *, confirm_cycles: int = CONFIRM_CYCLES, gate: bool = True, fallback: bool = True
) -> SpectrumDetector | ContactGate | GroundTruthDetector:
    """The shipped detector (``model`` None), one from a model file, or ``"oracle"``: the
    :class:`GroundTruthDetector` stand-in.

    ``confirm_cycles`` (:data:`CONFIRM_CYCLES`, 20 ms; :data:`CLASS_CONFIRM_CYCLES` for the classes
    that wait longer) keeps the misclassifications of a contact's first milliseconds from starting a
    strategy: the reaction acts on the first detection.
    With ``gate`` the classifier speaks through a :class:`detection.ContactGate`: only while the
    momentum observer (on the joint torques) has seen contact in the last :data:`GATE_WINDOW_S`; a
    body part already when its residual reached :data:`GATE_PRIORITY_LEVEL` of the threshold; a
    contact it has seen for :data:`GATE_UNKNOWN_AFTER_S` that the classifier has not named, as an
    unknown "collision". With ``fallback`` (and ``gate``), the shipped onset model
    (:data:`detection.spectrum.ONSET_MODEL`, confidence given a collision) names such a contact
    :data:`GATE_FALLBACK_AFTER_S` after its start if it read one of :data:`GATE_FALLBACK_LABELS`.

    Raises:
        detection.ModelError: the file is missing or not a model file.
    """
    if model == ORACLE:
        return GroundTruthDetector()
    per_class = CLASS_CONFIRM_CYCLES
    if model is None:
        spectrum = SpectrumDetector.pretrained(confirm_cycles=confirm_cycles, class_confirm_cycles=per_class)
    else:
        spectrum = SpectrumDetector.from_file(model, confirm_cycles=confirm_cycles, class_confirm_cycles=per_class)
    if not gate:
        return spectrum
    observer = MomentumObserver(spectrum.settings.robot, threshold_nm=GATE_THRESHOLD_NM)
    second = None
    if fallback:
        second = SpectrumDetector.pretrained(
            model=ONSET_MODEL, confirm_cycles=confirm_cycles, confidence="given_collision"
        )
    return ContactGate(
        spectrum,
        observer,
        window_s=GATE_WINDOW_S,
        priority_labels=HUMAN_LABELS,
        priority_level=GATE_PRIORITY_LEVEL,
        unknown_after_s=GATE_UNKNOWN_AFTER_S,
        fallback=second,
        fallback_labels=GATE_FALLBACK_LABELS if second is not None else None,
        fallback_after_s=GATE_FALLBACK_AFTER_S if second is not None else None,
    )


def make_env(
    scene: str,
    detector: SpectrumDetector,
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
            than the classifier's own decision, ``Detection.time_s``, where a ContactGate held it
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
        detection, reaction = info["detection"], info["reaction"]
        if detection is not None:
            if first is None:  # when it reached the reaction: a gate may have held the decision back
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

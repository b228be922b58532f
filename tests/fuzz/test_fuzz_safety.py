"""Safety invariants of the reaction stack, as property tests.

* A strategy never commands a linear speed above its configured limit (its ``speed_mps`` and
  ``approach_speed_mps``; a Stop none at all) unless the arm already moves faster, and then it only
  slows it: ``|v_cmd| <= max(limit, |ee_vel|)`` on every step it overrides, under any sequence of
  detections and agent actions (the point-tool stub env, whose velocity is its last command).
* A detector that raises never silently drops a reaction: through the real ``DetectionWrapper``
  and the ``ReactionWrapper``, the step it raises reports the error in ``info["detection_error"]``
  and the next step runs a Stop (or the Stop or Retract that already runs).
* A forced Stop brings the Panda of ``PackItem-v0`` to rest (``|ee_vel|`` below the Stop's
  ``rest_speed_mps`` for good).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from reaction_stubs import DT_S, SCALE_MPS, PointEnv, ScriptedDetection, StubLid, TimedDetector

import envs  # noqa: F401 - registers the ids
from detection.wrapper import DETECTOR_ERROR, DetectionWrapper
from envs.agents import PlacingPolicy
from envs.contract import CLASSES, COLLISION, Detection
from reaction import ReactionPolicy, ReactionWrapper
from reaction.strategies import Stop

LID = {"hinge_m": (0.0, 0.1, 0.1), "axis": (-1.0, 0.0, 0.0), "handle_m": (0.0, -0.1, 0.1), "open_angle_rad": 1.75}
LABELS = (*CLASSES, COLLISION, DETECTOR_ERROR)
STEPS = 800


def _limits(policy: ReactionPolicy) -> dict[str, float]:
    """The configured linear speed limit of each strategy, m/s (0 for Stop and Continue: they only slow down)."""
    limits = {}
    for name, proto in policy.strategies.items():
        speeds = [getattr(proto, f) for f in ("speed_mps", "approach_speed_mps") if hasattr(proto, f)]
        limits[name] = max(speeds, default=0.0)
    return limits


phases = st.lists(
    st.tuples(
        st.integers(0, STEPS - 1),  # start step
        st.integers(1, 300),  # length, steps
        st.sampled_from(LABELS),
        st.floats(0.0, 1.0),
    ),
    max_size=6,
)


@given(
    phases=phases,
    action_seed=st.integers(0, 2**32 - 1),
    action_scale=st.sampled_from([0.2, 1.0, 1.5]),
)
def test_a_strategy_never_commands_more_than_its_speed_limit(phases, action_seed, action_scale):
    policy = ReactionPolicy()
    limits = _limits(policy)
    timed = TimedDetector([(a * DT_S, (a + n) * DT_S, label, c) for a, n, label, c in phases])
    point = PointEnv(lid=StubLid(**LID))
    rng = np.random.default_rng(action_seed)
    with ReactionWrapper(ScriptedDetection(point, timed), policy) as env:
        obs, _ = env.reset(seed=0)
        for _ in range(STEPS):
            agent = (rng.uniform(-1.0, 1.0, 6) * action_scale).astype(np.float32)
            before = float(np.linalg.norm(obs["ee_vel"]))
            obs, _, _, _, info = env.step(agent)
            applied = point.applied[-1]
            report = info["reaction"]
            assert np.all(np.isfinite(applied))
            if not report["overriding"]:
                assert np.array_equal(applied, np.clip(agent, -1.0, 1.0))  # the agent's own (clipped by the env)
                continue
            limit = 0.0 if report["state"] == "deciding" else limits[report["strategy"]]
            speed = float(np.linalg.norm(applied[:3])) * SCALE_MPS
            assert speed <= max(limit, before) + 1e-6, (report["strategy"], report["state"], speed, limit, before)


class _Raising:
    """A detector that answers ``label`` from ``detect_at_s`` and raises from ``raise_at_s`` on."""

    def __init__(self, raise_at_s: float, detect_at_s: float | None, label: str) -> None:
        self.raise_at_s, self.detect_at_s, self.label = raise_at_s, detect_at_s, label

    def reset(self) -> None:
        pass

    def update(self, obs, info):
        t = info["time_s"]
        if t >= self.raise_at_s - 1e-9:
            raise FloatingPointError(f"model produced NaN at {t:.3f} s")
        if self.detect_at_s is not None and t >= self.detect_at_s - 1e-9:
            return Detection(time_s=self.detect_at_s, label=self.label, confidence=0.9)
        return None


@given(
    raise_step=st.integers(0, 300),
    earlier=st.one_of(st.none(), st.tuples(st.integers(0, 300), st.sampled_from(LABELS[1:-1]))),
)
def test_a_detector_that_raises_is_reported_and_stops_the_arm(raise_step, earlier):
    detect_at = None if earlier is None else earlier[0] * DT_S
    label = "foam" if earlier is None else earlier[1]
    detector = _Raising(raise_step * DT_S, detect_at, label)
    with ReactionWrapper(DetectionWrapper(PointEnv(), detector)) as env:
        _, info = env.reset(seed=0)
        if raise_step == 0:
            assert info["detection_error"] == "FloatingPointError: model produced NaN at 0.000 s"
        for k in range(1, 300 + raise_step + 2):
            _, _, _, _, info = env.step(np.array([0.0, 0.0, -0.4, 0.0, 0.0, 0.0], np.float32))
            if k < raise_step:
                assert info["detection_error"] is None
            elif k >= raise_step:
                assert info["detection_error"].startswith("FloatingPointError: model produced NaN")
                assert info["detection"].label == DETECTOR_ERROR and info["detection"].confidence == 0.0
        report = info["reaction"]
        # the error's Stop, or the Stop / Retract (a preemptive strategy) an earlier detection started;
        # a Retract begun just before the error may still be backing off (3 cm at 0.1 m/s, about 0.3 s): wait
        for _ in range(5000):
            if report["state"] == "holding":
                break
            _, _, _, _, info = env.step(np.array([0.0, 0.0, -0.4, 0.0, 0.0, 0.0], np.float32))
            report = info["reaction"]
        assert report["strategy"] in ("stop", "retract"), report
        assert report["overriding"] and report["state"] == "holding"
        assert np.all(env.unwrapped.applied[-1] == 0.0)


def test_the_error_fallback_can_be_turned_off():
    with DetectionWrapper(PointEnv(), _Raising(0.0, None, "foam"), on_error="raise") as env:
        with pytest.raises(FloatingPointError, match="NaN"):
            env.reset(seed=0)
    with pytest.raises(ValueError, match="on_error"):
        DetectionWrapper(PointEnv(), _Raising(0.0, None, "foam"), on_error="ignore")


# -------------------------------------------------------------------- forced Stop on the real Panda
class _ForcedStop:
    """Reports an unknown contact ("collision": the policy's Stop) from ``at_s`` on."""

    def __init__(self, at_s: float) -> None:
        self.at_s = at_s

    def reset(self) -> None:
        pass

    def update(self, obs, info):
        t = info["time_s"]
        return Detection(time_s=t, label=COLLISION, confidence=1.0) if t >= self.at_s - 1e-9 else None


# Measured here (PackItem-v0, free scene, the placing policy's 0.2 m/s descent, stops at 0.1-0.8 s):
# the tool is below 5 mm/s for good 0.29-0.31 s after the Stop starts; the command's ramp is only
# |v0| / 5 m/s^2 = 0.04 s: the joint impedance then closes its tracking error, and the tool moves
# back by a few millimetres at up to 0.04 m/s. Reaction/strategies.py documents no settling time.
SETTLE_S = 0.4


def _forced_stop_run(stop_at_s: float):
    base = gym.make("ImpactGym/PackItem-v0", scene="free", episode_s=stop_at_s + 0.6)
    with ReactionWrapper(DetectionWrapper(base, _ForcedStop(stop_at_s))) as env:
        obs, info = env.reset(seed=1)
        agent, done = PlacingPolicy(), False
        speeds, v0 = [], None
        while not done:
            prev = obs
            obs, _, terminated, truncated, info = env.step(agent.act(obs))
            report = info["reaction"]
            if report["strategy"] == "stop":
                if v0 is None:
                    v0, t0 = float(np.linalg.norm(prev["ee_vel"])), report["started_s"]
                speeds.append((info["time_s"] - t0, float(np.linalg.norm(obs["ee_vel"]))))
            done = terminated or truncated
        return v0, np.array(speeds), report["details"], t0


@pytest.fixture(scope="module", params=[0.3, 0.6])
def forced_stop(request):
    return _forced_stop_run(request.param)


def test_a_forced_stop_brings_the_panda_to_rest(forced_stop):
    v0, speeds, details, _ = forced_stop
    stop = Stop()
    assert v0 > 0.1  # it stopped a moving arm
    ramp_s = v0 / stop.deceleration_mps2
    moving = speeds[speeds[:, 1] >= stop.rest_speed_mps, 0]
    settled_s = float(moving.max()) if moving.size else 0.0
    assert settled_s <= ramp_s + SETTLE_S, settled_s
    assert speeds[-1, 0] >= settled_s + 0.1  # and it stayed at rest for the rest of the episode
    assert details["at_rest_time_s"] is not None and math.isfinite(details["stopping_distance_m"])


def test_the_stop_reports_rest_only_once_the_tool_stays_at_rest(forced_stop):
    _, speeds, details, t0 = forced_stop
    after = speeds[speeds[:, 0] > details["at_rest_time_s"] - t0 + 1e-9, 1]
    assert np.all(after < Stop().rest_speed_mps), float(after.max())

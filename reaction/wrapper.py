"""The Gymnasium reaction wrapper.

* :class:`ReactionWrapper`: starts the strategy a detection maps to and, while it runs, replaces
  the agent's action by the strategy's; reports it in ``info["reaction"]``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from envs.contract import COLLISION, REACTION_KEY, Detection, limit_acceleration
from envs.validate import check_int, check_positive
from reaction.arbiter import IGNORE, NOTIFY, OFFER, PREEMPT, START, Arbiter, Decision
from reaction.policy import ReactionPolicy
from reaction.strategies import Stop, Strategy, _time_s

__all__ = ["ReactionWrapper"]

# How far back the ee_vel history is kept: a detection that reports its contact's start (``onset_s``:
# a ContactDetector's report, decided once its evidence suffices, of a contact event that began
# before it) hands the strategy the motion before that start, not the pressed tool's slow slide since.
_ONSET_LOOKBACK_S = 2.0


class ReactionWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Overrides the agent's action with a reaction strategy's after a detection.

    It sits on top of a ``detection.DetectionWrapper`` and needs ``info["detection"]`` (a
    :class:`detection.base.Detection` or None) at every step, ``info["time_s"]``, and ``obs["ee_pos"]``,
    ``obs["ee_vel"]``; the env's action is the (6,) Cartesian twist of the tool in [-1, 1].

    Timing: the action of step k is decided from the observation and info that step k - 1 returned
    (the reset's for the first step). A detection reported there is acted on in step k: when no
    strategy runs and the detection is an onset (the previous report was None or another label;
    a detector that holds its class repeats it, and the repeats start nothing), the policy's
    strategy starts and its first action is applied in step k. So ``started_s`` is that info's
    ``time_s``, when the first strategy command begins to act, and ``latency_s = started_s -
    detection.time_s`` (0 when the wrapper reacts at the first step it can; the command then acts
    over the following control step).

    An onset while a strategy runs: if the policy maps it, or its label whatever the confidence
    (:meth:`ReactionPolicy.label_strategy`), to the running strategy's name, the strategy is told
    (:meth:`reaction.strategies.Strategy.notify`: a :class:`Retry` that is approaching starts its
    next try, an :class:`OpenLid` ignores detections of its lid). An unnamed contact (label
    ``"collision"``) is offered to the running strategy first, and one that claims it (a Retry whose
    approach meets the obstacle again, an OpenLid pushing the handle) keeps running. Otherwise, if it
    maps to a preemptive strategy (``policy.preemptive``, by default Stop and Retract) and the running one
    is not preemptive, the new strategy replaces it; otherwise it is ignored. A running Stop or
    Retract is never replaced. A strategy that answers None hands control back in that same step
    (the agent's action is applied).

    ``info[info_key]`` at each step (and after ``reset``, with no strategy), a dict:

    * ``strategy``: the policy's name of the strategy that ran this step (None: the agent has control);
    * ``state``: its state after this step ("done" in the step it hands back), None without a strategy;
    * ``started_s``: when it started (s), ``latency_s``: ``started_s - detection.time_s`` (s),
      ``detection_label``: the label of the detection that started it (all None without a strategy);
    * ``overriding``: whether this step's action came from the strategy;
    * ``details``: the strategy's :meth:`report` (e.g. ``at_rest_time_s`` of a Stop, ``tries`` of a
      Retry), {} without a strategy;
    * ``history``: this episode's events, a tuple of ``(time_s, strategy, event)`` (events "started
      by LABEL", each new state, "notified by LABEL", "ignored LABEL", "preempted by NAME", "handed
      back"), the last ``max_history``.

    Which onset goes to which strategy is :class:`reaction.arbiter.Arbiter`'s decision (pure, tested
    on its own); the wrapper carries it out.

    Args:
        env: the env, wrapped by a detection wrapper.
        policy: the detection -> strategy mapping; None: ``ReactionPolicy()``.
        info_key: the info key of the report.
        history_s: length of the ``ee_vel`` history handed to a starting strategy (its estimate of
            the approach direction), s: the ``history_s`` before the step, or, for a detection that
            says when its contact began (``onset_s``, up to 2 s before), before that.
        max_history: most events kept in ``history``.
        max_accel_mps2: a moving strategy's linear command stays within ``max_accel_mps2 x
            accel_horizon_s`` of the measured velocity (a Stop brakes on its own profile).
        accel_horizon_s: the look-ahead of that limit, s.

    Raises:
        TypeError: ``policy`` is not a :class:`ReactionPolicy`.
        ValueError: a bad ``info_key``, ``history_s`` or ``max_history``, or an action space that is
            not a (6,) Box.
    """

    def __init__(
        self,
        env: gym.Env,
        policy: ReactionPolicy | None = None,
        *,
        info_key: str = REACTION_KEY,
        history_s: float = 0.05,
        max_history: int = 64,
        max_accel_mps2: float = 3.0,
        accel_horizon_s: float = 0.02,
    ) -> None:
        if policy is None:
            policy = ReactionPolicy()
        if not isinstance(policy, ReactionPolicy):
            raise TypeError(f"policy must be a ReactionPolicy or None, got {policy!r}")
        if not isinstance(info_key, str) or not info_key:
            raise ValueError(f"info_key must be a non-empty string, got {info_key!r}")
        history_s = check_positive("history_s", history_s, unit="s")
        check_int("max_history", max_history, lo=1)
        for name, value in (("max_accel_mps2", max_accel_mps2), ("accel_horizon_s", accel_horizon_s)):
            check_positive(name, value)
        space = env.action_space
        if not isinstance(space, spaces.Box) or space.shape != (6,):
            raise ValueError(f"the env's action space must be a (6,) Box (a Cartesian twist), got {space!r}")
        gym.utils.RecordConstructorArgs.__init__(
            self,
            policy=policy,
            info_key=info_key,
            history_s=history_s,
            max_history=max_history,
            max_accel_mps2=max_accel_mps2,
            accel_horizon_s=accel_horizon_s,
        )
        gym.Wrapper.__init__(self, env)
        self.policy = policy
        self.arbiter = Arbiter(policy)
        self.info_key = info_key
        self.history_s = float(history_s)
        self._max_dv_mps = float(max_accel_mps2) * float(accel_horizon_s)
        self._events: deque[tuple[float, str, str]] = deque(maxlen=max_history)
        self._clear()

    # ------------------------------------------------------------------------------- public API
    @property
    def strategy(self) -> Strategy | None:
        """The running strategy, or None while the agent has control."""
        return self._strategy

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset the env and forget any strategy, detection and history; the report has no strategy."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._clear()
        self._remember(obs, info)
        info[self.info_key] = self._report(overriding=False)
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env with the agent's action, or the running strategy's.

        Raises:
            ValueError: the agent's action is not 6 finite numbers (checked even when overridden).
            RuntimeError: ``step`` before ``reset``, or an env that puts no ``info["detection"]``.
            TypeError: ``info["detection"]`` is neither a Detection nor None.
        """
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            a = np.full(1, np.nan)
        if a.shape != (6,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be 6 finite numbers (a Cartesian twist), got {action!r}")
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        obs, info = self._obs, self._info
        t = _time_s(info, "ReactionWrapper needs")
        detection = info.get("detection")
        if detection is not None and not isinstance(detection, Detection):
            raise TypeError(f"info['detection'] must be a detection.base.Detection or None, got {detection!r}")
        label = None if detection is None else detection.label
        decision = self.arbiter.decide(detection, previous_label=self._held_label, running=self._strategy_key)
        if detection is not None:
            self._carry_out(decision, detection, obs, info, t)
        self._held_label = label

        applied, overriding = action, False
        if self._strategy is not None:
            before = self._strategy.state
            command = self._strategy.act(obs, info)
            self._log_state(t, before)
            if command is None:
                self._log(t, "handed back")
            else:
                applied, overriding = self._smooth(command, obs), True

        obs2, reward, terminated, truncated, info2 = self.env.step(applied)
        if "detection" not in info2:
            raise RuntimeError(
                "ReactionWrapper needs info['detection'] from a detection.DetectionWrapper below it; "
                f"the env's info has keys {sorted(info2)}"
            )
        info2[self.info_key] = self._report(overriding)
        if self._strategy is not None and self._strategy.done:
            self._end()
        self._remember(obs2, info2)
        return obs2, reward, terminated, truncated, info2

    # --------------------------------------------------------------------------------- helpers
    def _smooth(self, command: NDArray[np.float32], obs: Mapping[str, Any]) -> NDArray[np.float32]:
        """Keep a moving strategy's linear command within ``max_accel x horizon`` of the measured velocity.

        A velocity step makes the arm jerk and rings the flange IMU (about 10 m/s^2), which the
        detector below can take for a contact; a Stop keeps its own braking profile.
        """
        if isinstance(self._strategy, Stop) or not (isinstance(obs, Mapping) and "ee_vel" in obs):
            return command
        return limit_acceleration(command, obs["ee_vel"], self._max_dv_mps)

    def _clear(self) -> None:
        self._strategy: Strategy | None = None
        self._strategy_key: str | None = None
        self._started_s: float | None = None
        self._latency_s: float | None = None
        self._detection_label: str | None = None
        self._held_label: str | None = None
        self._obs: Mapping[str, Any] | None = None
        self._info: dict[str, Any] | None = None
        self._vel: deque[tuple[float, NDArray[np.float64]]] = deque()
        self._events.clear()
        self._history: tuple[tuple[float, str, str], ...] = ()

    def _end(self) -> None:
        self._strategy = self._strategy_key = None
        self._started_s = self._latency_s = self._detection_label = None

    def _remember(self, obs: Mapping[str, Any], info: dict[str, Any]) -> None:
        if not isinstance(obs, Mapping) or "ee_pos" not in obs or "ee_vel" not in obs:
            keys = sorted(obs) if isinstance(obs, Mapping) else type(obs).__name__
            raise ValueError(f"ReactionWrapper needs a Dict observation with 'ee_pos' and 'ee_vel', got {keys}")
        t = _time_s(info, "ReactionWrapper needs")
        self._obs, self._info = obs, info
        self._vel.append((t, np.asarray(obs["ee_vel"], dtype=np.float64).reshape(3)))
        while self._vel[0][0] < t - max(self.history_s, _ONSET_LOOKBACK_S) - 1e-9:
            self._vel.popleft()

    def _vel_history(self, detection: Detection, t: float) -> NDArray[np.float64]:
        """The ``ee_vel`` samples of the ``history_s`` before the detection's contact began, if it
        says when (``onset_s``, within the kept look-back), else before ``t``: (N, 3)."""
        end = t
        if detection.onset_s is not None and detection.onset_s >= t - _ONSET_LOOKBACK_S:
            end = float(detection.onset_s)
        lo = end - self.history_s - 1e-9
        return np.array([v for s, v in self._vel if lo <= s <= end + 1e-9]).reshape(-1, 3)

    def _carry_out(
        self, decision: Decision, detection: Detection, obs: Mapping[str, Any], info: dict[str, Any], t: float
    ) -> None:
        """Do what the arbiter decided for an onset."""
        running = self._strategy
        if decision.action == OFFER:
            assert running is not None
            if running.notify(detection, obs, info):  # an unnamed contact the running strategy expects
                self._log(t, f"notified by {COLLISION}")
                return
            decision = decision.otherwise  # type: ignore[assignment]
        if decision.action == START:
            self._start(decision.strategy, detection, obs, info, t)
        elif decision.action == NOTIFY:
            assert running is not None
            used = running.notify(detection, obs, info)
            self._log(t, ("notified by " if used else "ignored ") + detection.label)
        elif decision.action == PREEMPT:
            self._log(t, f"preempted by {decision.strategy}")
            self._start(decision.strategy, detection, obs, info, t)
        elif decision.action == IGNORE:
            self._log(t, f"ignored {detection.label}")

    def _start(
        self,
        name: str,
        detection: Detection,
        obs: Mapping[str, Any],
        info: dict[str, Any],
        t: float,
    ) -> None:
        strategy = self.policy.strategies[name].fresh()
        strategy.start(detection, obs, info, ee_vel_history=self._vel_history(detection, t))
        self._strategy, self._strategy_key = strategy, name
        self._started_s, self._latency_s = t, t - float(detection.time_s)
        self._detection_label = detection.label
        self._log(t, f"started by {detection.label}")
        self._log_state(t, None)

    def _log_state(self, t: float, before: str | None) -> None:
        if self._strategy is not None and self._strategy.state != before:
            self._log(t, self._strategy.state)

    def _log(self, t: float, event: str) -> None:
        self._events.append((t, self._strategy_key, event))
        self._history = tuple(self._events)

    def _report(self, overriding: bool) -> dict[str, Any]:
        s = self._strategy
        return {
            "strategy": self._strategy_key,
            "state": None if s is None else s.state,
            "started_s": self._started_s,
            "latency_s": self._latency_s,
            "detection_label": self._detection_label,
            "overriding": bool(overriding),
            "details": {} if s is None else s.report(),
            "history": self._history,
        }

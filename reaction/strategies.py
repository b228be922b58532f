"""Reaction strategies: small state machines that take over the arm after a detection.

Every strategy follows the same protocol (:class:`Strategy`): ``start(detection, obs, info)`` once,
then ``act(obs, info)`` each control step, which answers the env's action (a (6,) float32 twist of
the tool in [-1, 1]) or None once the strategy is finished and control goes back to the agent.

* :class:`Stop`: ISO 10218-1 / IEC 60204-1 stop, category 0 (zero velocity at once) or category 1
  (controlled deceleration to rest); it holds still and never hands back.
* :class:`Retract`: a reflex away from the contact along the estimated contact normal, then holds still.
* :class:`Retry`: back off, shift sideways to the next point of a search pattern, approach again;
  hands back when an approach passes the contact depth, gives up (holding still) after ``max_tries``.
* :class:`OpenLid`: leave the lid, go under its handle from the front, push the handle along its arc
  about the hinge until the lid is open, retreat and hand back.
* :class:`Continue`: hands back at once.

The env's action contract (docs/design.md section 5): ``[vx, vy, vz, wx, wy, wz]`` of the sphere centre in the base
frame, 0.5 m/s and 1 rad/s per unit, clipped to [-1, 1]. Strategies command linear velocity only (the
angular part is zero) and read ``obs["ee_pos"]``, ``obs["ee_vel"]`` (m, m/s, base frame) and
``info["time_s"]``. Waypoints are followed by a proportional controller on position saturated at a
speed limit; it is stable for ``gain_per_s * control_dt_s < 1`` (the default 20 1/s and a 1 ms step
give 0.02).

Strategies are frozen, keyword-only dataclasses of their settings; the run state sits in a private
record that ``reset()`` renews, and :meth:`Strategy.fresh` gives an unstarted copy with the same
settings.
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from envs.contract import MAX_LINEAR_SPEED_MPS, Detection, action_of_velocity, check_speed
from envs.validate import check_fraction, check_int, check_number, check_positive, check_vector, is_number

__all__ = [
    "DEFAULT_RETRY_OFFSETS_M",
    "MAX_LINEAR_SPEED_MPS",
    "Continue",
    "OpenLid",
    "Retract",
    "Retry",
    "Stop",
    "Strategy",
    "approach_direction",
]

DEFAULT_RETRY_OFFSETS_M = (
    (0.04, 0.0),
    (-0.04, 0.0),
    (0.0, 0.04),
    (0.0, -0.04),
    (0.08, 0.0),
    (-0.08, 0.0),
    (0.0, 0.08),
    (0.0, -0.08),
)  # (e1, e2) offsets from the contact point; for a vertical approach e1 = +x, e2 = +y of the base

_UP = np.array([0.0, 0.0, 1.0])
_IDLE = "idle"
_DONE = "done"


# ---------------------------------------------------------------------------------------- helpers
def approach_direction(ee_vel_history: ArrayLike, *, still_speed_mps: float) -> NDArray[np.float64] | None:
    """The unit direction of the tool's mean velocity, or None when the tool was still.

    Args:
        ee_vel_history: (N, 3) measured tool velocities (base frame, m/s), any order.
        still_speed_mps: below this mean speed the direction is not defined, m/s.

    Returns:
        The (3,) unit vector of the mean velocity, or None (no samples, or a mean speed below
        ``still_speed_mps``).

    >>> approach_direction([[0.0, 0.0, -0.1], [0.0, 0.0, -0.3]], still_speed_mps=0.005).tolist()
    [0.0, 0.0, -1.0]
    """
    v = np.asarray(ee_vel_history, dtype=np.float64).reshape(-1, 3)
    if len(v) == 0:
        return None
    mean = v.mean(axis=0)
    speed = float(np.linalg.norm(mean))
    if not speed >= still_speed_mps:
        return None
    return mean / speed


def _action(v_mps: NDArray[np.float64] | None = None) -> NDArray[np.float32]:
    """The env action for a linear velocity (zero angular part), clipped to [-1, 1]."""
    return np.zeros(6, dtype=np.float32) if v_mps is None else action_of_velocity(v_mps)


def _toward(
    pos_m: NDArray[np.float64],
    target_m: NDArray[np.float64],
    gain_per_s: float,
    speed_mps: float,
    feedforward_mps: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """P control on position (plus a feed-forward velocity), saturated at ``speed_mps``, m/s."""
    v = gain_per_s * (target_m - pos_m)
    return _saturate(v if feedforward_mps is None else v + feedforward_mps, speed_mps)


def _saturate(v_mps: NDArray[np.float64], speed_mps: float) -> NDArray[np.float64]:
    """``v_mps`` scaled down to ``speed_mps`` when faster, m/s."""
    speed = float(np.linalg.norm(v_mps))
    return v_mps * (speed_mps / speed) if speed > speed_mps else v_mps


def _time_s(info: Mapping[str, Any], who: str = "strategies need") -> float:
    """``info["time_s"]``; a ValueError, starting with ``who``, when it is missing or not finite."""
    try:
        t = float(info["time_s"])
    except (KeyError, TypeError, ValueError):
        t = math.nan
    if not math.isfinite(t):
        raise ValueError(f"{who} a finite info['time_s'] (s), got {info.get('time_s')!r}")
    return t


def _vec3(obs: Mapping[str, Any], key: str) -> NDArray[np.float64]:
    if key not in obs:
        raise ValueError(f"strategies need obs[{key!r}] (3,), got obs keys {sorted(obs)}")
    v = np.asarray(obs[key], dtype=np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"obs[{key!r}] must be 3 finite numbers, got {v.tolist()}")
    return v


def _history(obs: Mapping[str, Any], ee_vel_history: ArrayLike | None) -> NDArray[np.float64]:
    if ee_vel_history is None:
        return _vec3(obs, "ee_vel")[None, :]
    return np.asarray(ee_vel_history, dtype=np.float64).reshape(-1, 3)


def _lateral_basis(approach: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Unit vectors perpendicular to ``approach``: e1 from base x (y if x is too close), e2 = -approach x e1."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(approach[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = ref - (ref @ approach) * approach
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(-approach, e1)


# ------------------------------------------------------------------------------------------- base
class Strategy(ABC):
    """The protocol of a reaction strategy; subclasses are frozen, keyword-only dataclasses.

    Attributes:
        name: the strategy's name ("stop", "retract", "retry", "open_lid", "continue").
    """

    name: ClassVar[str]
    _run: Any

    def __post_init__(self) -> None:
        self.reset()

    @property
    def state(self) -> str:
        """The current state: "idle" before ``start``, "done" once control is handed back, or the strategy's own."""
        return self._run.state

    @property
    def done(self) -> bool:
        """Whether the strategy has finished and handed control back (``act`` answers None)."""
        return self._run.state == _DONE

    def reset(self) -> None:
        """Forget the run: back to "idle", ready for ``start``."""
        object.__setattr__(self, "_run", self._new_run())

    def fresh(self) -> Strategy:
        """An unstarted copy with the same settings."""
        return dataclasses.replace(self)

    def start(
        self,
        detection: Detection,
        obs: Mapping[str, Any],
        info: Mapping[str, Any],
        ee_vel_history: ArrayLike | None = None,
    ) -> None:
        """Take over after ``detection``.

        Args:
            detection: the detection that started the strategy.
            obs: the observation of the step the strategy starts at (``ee_pos``, ``ee_vel``).
            info: its info (``time_s``; ``lid`` for :class:`OpenLid`).
            ee_vel_history: (N, 3) measured ``ee_vel`` over a short window up to this step, oldest
                first (the wrapper gives its last ``history_s``); None: this step's ``ee_vel`` only.

        Raises:
            RuntimeError: the strategy was started already (``reset()`` it first).
            ValueError: ``obs`` or ``info`` lacks what the strategy needs.
        """
        if self._run.state != _IDLE:
            raise RuntimeError(f"{self.name} was started already (state {self._run.state!r}); reset() it first")
        self._start(detection, obs, info, _history(obs, ee_vel_history))

    def act(self, obs: Mapping[str, Any], info: Mapping[str, Any]) -> NDArray[np.float32] | None:
        """The (6,) float32 action for this step, or None when finished (control back to the agent).

        Raises:
            RuntimeError: ``act`` before ``start``.
        """
        if self._run.state == _IDLE:
            raise RuntimeError(f"start() {self.name} before act()")
        if self._run.state == _DONE:
            return None
        return self._act(obs, info)

    def notify(self, detection: Detection, obs: Mapping[str, Any], info: Mapping[str, Any]) -> bool:
        """Tell a running strategy of a new detection that maps to the same strategy, or of an
        unnamed contact (label ``"collision"``: the wrapper applies the policy to it unless the
        strategy claims it).

        Returns:
            Whether the strategy acted on it or claims it as its own (the base strategy ignores it).
        """
        return False

    def report(self) -> dict[str, Any]:
        """Strategy-specific figures for ``info["reaction"]["details"]`` (JSON-simple values)."""
        return {}

    @abstractmethod
    def _new_run(self) -> Any: ...

    @abstractmethod
    def _start(
        self, detection: Detection, obs: Mapping[str, Any], info: Mapping[str, Any], history: NDArray[np.float64]
    ) -> None: ...

    @abstractmethod
    def _act(self, obs: Mapping[str, Any], info: Mapping[str, Any]) -> NDArray[np.float32] | None: ...


# ------------------------------------------------------------------------------------------- Stop
@dataclass(eq=False)
class _StopRun:
    state: str = _IDLE
    t0_s: float = math.nan
    pos0_m: NDArray[np.float64] | None = None
    vel0_mps: NDArray[np.float64] | None = None
    ramp_end_s: float = math.nan
    at_rest_time_s: float | None = None
    stopping_distance_m: float | None = None
    quiet_since_s: float | None = None  # the start of the current stretch below rest_speed_mps


@dataclass(frozen=True, kw_only=True, eq=False)
class Stop(Strategy):
    """A protective stop (IEC 60204-1 clause 9.2.2 stop categories, as ISO 10218-1 uses them).

    Category 0 commands zero velocity at once. Category 1 ramps the commanded linear velocity from
    the measured ``ee_vel`` at ``start`` down to zero at ``deceleration_mps2`` (same direction,
    speed ``|v0| - a (t - t0)``), then commands zero. The angular command is zero from the start.
    Either way it holds still for ever (``act`` never answers None). States: "braking" until the
    ramp is over and the measured speed has stayed below ``rest_speed_mps`` for ``rest_hold_s``,
    then "holding"; ``at_rest_time_s`` is when that quiet stretch began. (Without the hold, the
    Panda's velocity reversal right after the ramp, about 0.08 s after the start, read as rest,
    while the tool then moved back at up to 0.04 m/s and settled only about 0.3 s after the start.)

    Args:
        category: 0 or 1.
        deceleration_mps2: category 1 deceleration of the commanded speed, m/s^2.
        rest_speed_mps: the arm is at rest below this measured speed, m/s.
        rest_hold_s: how long the speed must stay below ``rest_speed_mps`` to count as rest, s.
    """

    name: ClassVar[str] = "stop"
    category: int = 1
    deceleration_mps2: float = 5.0
    rest_speed_mps: float = 0.005
    rest_hold_s: float = 0.05

    def __post_init__(self) -> None:
        if not (is_number(self.category) and self.category in (0, 1)):
            raise ValueError(f"category must be 0 or 1 (IEC 60204-1 stop categories), got {self.category!r}")
        check_positive("deceleration_mps2", self.deceleration_mps2)
        check_positive("rest_speed_mps", self.rest_speed_mps)
        check_number("rest_hold_s", self.rest_hold_s, lo=0.0, hi=10.0, unit="s")
        super().__post_init__()

    def _new_run(self) -> _StopRun:
        return _StopRun()

    def _start(self, detection, obs, info, history) -> None:
        run = self._run
        run.t0_s = _time_s(info)
        run.pos0_m = _vec3(obs, "ee_pos")
        run.vel0_mps = _vec3(obs, "ee_vel") if self.category == 1 else np.zeros(3)
        run.ramp_end_s = run.t0_s + float(np.linalg.norm(run.vel0_mps)) / self.deceleration_mps2
        run.state = "braking"

    def _act(self, obs, info) -> NDArray[np.float32]:
        run = self._run
        t = _time_s(info)
        if run.at_rest_time_s is None and t >= run.ramp_end_s - 1e-9:
            if float(np.linalg.norm(_vec3(obs, "ee_vel"))) < self.rest_speed_mps:
                if run.quiet_since_s is None:
                    run.quiet_since_s = t
                if t - run.quiet_since_s >= self.rest_hold_s - 1e-9:
                    run.at_rest_time_s = run.quiet_since_s
                    run.stopping_distance_m = float(np.linalg.norm(_vec3(obs, "ee_pos") - run.pos0_m))
                    run.state = "holding"
            else:
                run.quiet_since_s = None
        speed0 = float(np.linalg.norm(run.vel0_mps))
        if speed0 == 0.0 or t >= run.ramp_end_s:
            return _action()
        return _action(run.vel0_mps * ((speed0 - self.deceleration_mps2 * (t - run.t0_s)) / speed0))

    def report(self) -> dict[str, Any]:
        """``category``, ``at_rest_time_s`` (the start of the stretch at rest, s) and ``stopping_distance_m``
        (None until at rest)."""
        run = self._run
        return {
            "category": self.category,
            "at_rest_time_s": run.at_rest_time_s,
            "stopping_distance_m": run.stopping_distance_m,
        }


# ---------------------------------------------------------------------------------------- Retract
@dataclass(eq=False)
class _RetractRun:
    state: str = _IDLE
    normal: NDArray[np.float64] | None = None
    target_m: NDArray[np.float64] | None = None


@dataclass(frozen=True, kw_only=True, eq=False)
class Retract(Strategy):
    """A reflex: move ``distance_m`` away from the contact along the estimated normal, then hold still.

    The contact normal is estimated as minus the direction of the tool's mean velocity over the
    history handed to ``start`` (the motion just before the detection); when the tool was still
    (mean speed below ``still_speed_mps``) it is +z of the base. States: "backing_off" until within
    ``tolerance_m`` of the target, then "holding" (zero command for ever; it never hands back).

    Args:
        distance_m: retraction distance, m.
        speed_mps: speed limit of the retraction, m/s.
        gain_per_s: proportional gain on the position error, 1/s.
        tolerance_m: the target is reached within this distance, m.
        still_speed_mps: mean speed below which the approach direction is unknown, m/s.
    """

    name: ClassVar[str] = "retract"
    distance_m: float = 0.03
    speed_mps: float = 0.1
    gain_per_s: float = 20.0
    tolerance_m: float = 0.001
    still_speed_mps: float = 0.005

    def __post_init__(self) -> None:
        check_positive("distance_m", self.distance_m)
        check_speed("speed_mps", self.speed_mps)
        check_positive("gain_per_s", self.gain_per_s)
        check_positive("tolerance_m", self.tolerance_m)
        check_positive("still_speed_mps", self.still_speed_mps)
        super().__post_init__()

    def _new_run(self) -> _RetractRun:
        return _RetractRun()

    def _start(self, detection, obs, info, history) -> None:
        run = self._run
        approach = approach_direction(history, still_speed_mps=self.still_speed_mps)
        run.normal = _UP.copy() if approach is None else -approach
        run.target_m = _vec3(obs, "ee_pos") + self.distance_m * run.normal
        run.state = "backing_off"

    def _act(self, obs, info) -> NDArray[np.float32]:
        run = self._run
        if run.state == "backing_off":
            pos = _vec3(obs, "ee_pos")
            if np.linalg.norm(run.target_m - pos) < self.tolerance_m:
                run.state = "holding"
            else:
                return _action(_toward(pos, run.target_m, self.gain_per_s, self.speed_mps))
        return _action()

    def report(self) -> dict[str, Any]:
        """``normal`` (the retraction direction, base frame) and ``target_m``; None before ``start``."""
        run = self._run
        return {
            "normal": None if run.normal is None else run.normal.tolist(),
            "target_m": None if run.target_m is None else run.target_m.tolist(),
        }


# ------------------------------------------------------------------------------------------ Retry
@dataclass(eq=False)
class _RetryRun:
    state: str = _IDLE
    contact_m: NDArray[np.float64] | None = None
    approach: NDArray[np.float64] | None = None
    e1: NDArray[np.float64] | None = None
    e2: NDArray[np.float64] | None = None
    target_m: NDArray[np.float64] | None = None
    tries: int = 0
    giving_up: bool = False
    checkpoint: tuple[float, float] | None = None  # (time, depth along the approach) of the stall check
    stalls: int = 0


@dataclass(frozen=True, kw_only=True, eq=False)
class Retry(Strategy):
    """Back off, shift to the next point of a search pattern, and approach again.

    At ``start`` the contact point is the tool's position and the approach direction ``u`` the
    direction of its mean velocity over the history (``-z`` when it was still); the contact normal is
    ``-u``. A try: back off ``backoff_m`` along ``-u`` from where the tool is ("backing_off"); move in
    the plane perpendicular to ``u`` to ``contact + o[0] e1 + o[1] e2`` for the try's offset ``o``
    ("shifting"; e1 is base x projected on that plane, base y if x is too close to ``u``, and
    ``e2 = -u x e1``, so a vertical approach searches along base x and y); then approach along ``u``
    at ``approach_speed_mps`` ("approaching"). An approach that gets ``pass_depth_m`` beyond the
    contact point along ``u`` with no new detection ends the strategy ("done": control back to the
    agent). A try fails on a new detection during its approach (:meth:`notify`), or when the approach
    is blocked: over ``stall_s`` the tool advanced less than ``stall_fraction`` of the commanded
    ``approach_speed_mps * stall_s`` (it presses on something the detector did not name, e.g. a
    soft insert whose press has no vibration of its own). After ``max_tries`` failed tries it backs
    off once more and holds still ("gave_up"; it never hands back).

    Args:
        backoff_m: back-off distance along the contact normal, m.
        offsets_m: the search pattern, (e1, e2) offsets from the contact point, m; one per try.
        max_tries: tries before giving up, at most ``len(offsets_m)``.
        approach_speed_mps: speed of the re-approach, m/s.
        pass_depth_m: depth beyond the contact point that counts as passed, m.
        speed_mps: speed limit of the back-off and shift, m/s.
        gain_per_s: proportional gain on the position error, 1/s.
        tolerance_m: a waypoint is reached within this distance, m.
        still_speed_mps: mean speed below which the approach direction is unknown, m/s.
        stall_s: the interval over which an approach's progress is checked, s.
        stall_fraction: the share of the commanded progress below which an approach is blocked, in (0, 1).
    """

    name: ClassVar[str] = "retry"
    backoff_m: float = 0.03
    offsets_m: tuple[tuple[float, float], ...] = DEFAULT_RETRY_OFFSETS_M
    max_tries: int = 4
    approach_speed_mps: float = 0.05
    pass_depth_m: float = 0.01
    speed_mps: float = 0.1
    gain_per_s: float = 20.0
    tolerance_m: float = 0.001
    still_speed_mps: float = 0.005
    stall_s: float = 0.2
    stall_fraction: float = 0.25

    def __post_init__(self) -> None:
        check_positive("backoff_m", self.backoff_m)
        try:
            offsets = np.asarray(self.offsets_m, dtype=np.float64)
        except (TypeError, ValueError):
            offsets = np.full((0,), np.nan)
        if offsets.ndim != 2 or offsets.shape[0] == 0 or offsets.shape[1] != 2 or not np.all(np.isfinite(offsets)):
            raise ValueError(f"offsets_m must be non-empty finite (e1, e2) pairs in m, got {self.offsets_m!r}")
        object.__setattr__(self, "offsets_m", tuple((float(a), float(b)) for a, b in offsets))
        n = len(offsets)
        check_int("max_tries", self.max_tries, lo=1, hi=n)  # at most len(offsets_m)
        check_speed("approach_speed_mps", self.approach_speed_mps)
        check_positive("pass_depth_m", self.pass_depth_m)
        check_speed("speed_mps", self.speed_mps)
        check_positive("gain_per_s", self.gain_per_s)
        check_positive("tolerance_m", self.tolerance_m)
        check_positive("still_speed_mps", self.still_speed_mps)
        check_positive("stall_s", self.stall_s)
        check_fraction("stall_fraction", self.stall_fraction, open_interval=True)
        super().__post_init__()

    @property
    def tries(self) -> int:
        """Tries begun so far (0 while backing off from the first contact)."""
        return self._run.tries

    def _new_run(self) -> _RetryRun:
        return _RetryRun()

    def _start(self, detection, obs, info, history) -> None:
        run = self._run
        approach = approach_direction(history, still_speed_mps=self.still_speed_mps)
        run.approach = -_UP if approach is None else approach
        run.e1, run.e2 = _lateral_basis(run.approach)
        run.contact_m = _vec3(obs, "ee_pos")
        self._back_off(run.contact_m)

    def _back_off(self, pos_m: NDArray[np.float64]) -> None:
        run = self._run
        run.target_m = pos_m - self.backoff_m * run.approach
        run.state = "backing_off"

    def notify(self, detection, obs, info) -> bool:
        """A new detection fails the try when approaching (True); otherwise it is ignored (False)."""
        if self._run.state != "approaching":
            return False
        self._fail_try(_vec3(obs, "ee_pos"))
        return True

    def _fail_try(self, pos_m: NDArray[np.float64]) -> None:
        run = self._run
        run.giving_up = run.tries >= self.max_tries
        run.checkpoint = None
        self._back_off(pos_m)

    def _blocked(self, depth_m: float, t: float) -> bool:
        """Whether the approach advanced less than its share over the last ``stall_s`` (checked at intervals)."""
        run = self._run
        if run.checkpoint is None:
            run.checkpoint = (t, depth_m)
            return False
        t0, d0 = run.checkpoint
        if t - t0 < self.stall_s - 1e-9:
            return False
        run.checkpoint = (t, depth_m)
        return depth_m - d0 < self.stall_fraction * self.approach_speed_mps * (t - t0)

    def _act(self, obs, info) -> NDArray[np.float32] | None:
        run = self._run
        pos = _vec3(obs, "ee_pos")
        if run.state == "backing_off" and np.linalg.norm(run.target_m - pos) < self.tolerance_m:
            if run.giving_up:
                run.state = "gave_up"
            else:
                off = self.offsets_m[run.tries]
                run.tries += 1
                height = (run.target_m - run.contact_m) @ run.approach
                run.target_m = run.contact_m + off[0] * run.e1 + off[1] * run.e2 + height * run.approach
                run.state = "shifting"
        if run.state == "shifting" and np.linalg.norm(run.target_m - pos) < self.tolerance_m:
            run.state = "approaching"
        if run.state == "approaching":
            depth = float((pos - run.contact_m) @ run.approach)
            if depth >= self.pass_depth_m:
                run.state = _DONE
                return None
            if self._blocked(depth, _time_s(info)):
                run.stalls += 1
                self._fail_try(pos)
                return _action(_toward(pos, run.target_m, self.gain_per_s, self.speed_mps))
            off_line = (pos - run.target_m) - ((pos - run.target_m) @ run.approach) * run.approach
            v = self.approach_speed_mps * run.approach - self.gain_per_s * off_line
            return _action(_saturate(v, max(self.speed_mps, self.approach_speed_mps)))
        if run.state == "gave_up":
            return _action()
        return _action(_toward(pos, run.target_m, self.gain_per_s, self.speed_mps))

    def report(self) -> dict[str, Any]:
        """``tries`` (begun), ``max_tries``, ``blocked`` (tries failed by a blocked approach), and
        ``approach`` (unit, base frame; None before ``start``)."""
        run = self._run
        return {
            "tries": run.tries,
            "max_tries": self.max_tries,
            "blocked": run.stalls,
            "approach": None if run.approach is None else run.approach.tolist(),
        }


# ---------------------------------------------------------------------------------------- OpenLid
@dataclass(frozen=True)
class _Lid:
    """A lid's hinge circle: the handle's arc about the hinge, from the start angle.

    ``out`` is the unit vector from the circle's centre to the handle, ``up = axis x out`` the
    opening direction at the handle; the handle turned by ``phi`` is ``centre + R (cos phi out + sin
    phi up)``.
    """

    hinge_m: NDArray[np.float64]
    axis: NDArray[np.float64]
    handle_m: NDArray[np.float64]
    open_angle_rad: float
    start_angle_rad: float
    centre_m: NDArray[np.float64]
    radius_m: float
    out: NDArray[np.float64]
    up: NDArray[np.float64]

    @staticmethod
    def build(hinge_m: Any, axis: Any, handle_m: Any, open_angle_rad: Any, start_angle_rad: Any, where: str) -> _Lid:
        hinge = check_vector(f"{where} hinge_m", hinge_m, 3)
        a = check_vector(f"{where} axis", axis, 3)
        handle = check_vector(f"{where} handle_m", handle_m, 3)
        if not np.linalg.norm(a) > 1e-9:
            raise ValueError(f"{where} axis must be a non-zero vector, got {axis!r}")
        a = a / np.linalg.norm(a)
        centre = hinge + ((handle - hinge) @ a) * a
        radius = float(np.linalg.norm(handle - centre))
        if not radius > 1e-3:
            raise ValueError(
                f"{where} handle_m must lie at least 1 mm off the hinge axis, got {radius:.2e} m "
                f"(hinge_m {hinge.tolist()}, axis {a.tolist()}, handle_m {handle.tolist()})"
            )
        angles = []
        for key, value in (("open_angle_rad", open_angle_rad), ("angle_rad", start_angle_rad)):
            try:
                angles.append(float(value))
            except (TypeError, ValueError):
                angles.append(math.nan)
            if not math.isfinite(angles[-1]):
                raise ValueError(f"{where} {key} must be a finite angle in rad, got {value!r}")
        out = (handle - centre) / radius
        return _Lid(
            hinge_m=hinge,
            axis=a,
            handle_m=handle,
            open_angle_rad=angles[0],
            start_angle_rad=angles[1],
            centre_m=centre,
            radius_m=radius,
            out=out,
            up=np.cross(a, out),
        )

    def point(self, phi_rad: float) -> NDArray[np.float64]:
        """The handle's position after turning ``phi_rad`` about the axis from the start, m."""
        return self.centre_m + self.radius_m * (math.cos(phi_rad) * self.out + math.sin(phi_rad) * self.up)

    def velocity(self, phi_rad: float, rate_radps: float) -> NDArray[np.float64]:
        """The handle's velocity at ``phi_rad`` turning at ``rate_radps``, m/s."""
        return (rate_radps * self.radius_m) * (math.cos(phi_rad) * self.up - math.sin(phi_rad) * self.out)

    def opening_direction(self, pos_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """The unit tangent of the opening sense at the point of the circle nearest ``pos_m``."""
        r = pos_m - self.centre_m
        x, y = float(r @ self.out), float(r @ self.up)
        n = math.hypot(x, y)
        return (x * self.up - y * self.out) / n if n > 1e-9 else self.up.copy()


@dataclass(eq=False)
class _OpenLidRun:
    state: str = _IDLE
    lid: _Lid | None = None
    waypoints: list[tuple[str, NDArray[np.float64]]] | None = None
    target_m: NDArray[np.float64] | None = None
    rate_radps: float = 0.0
    opening_t0_s: float = math.nan
    commanded_rad: float = 0.0
    angle_rad: float | None = None
    reason: str | None = None


_LID_KEYS = ("hinge_m", "axis", "handle_m", "open_angle_rad")
_OPEN_LID_CONTACT_STATES = ("to_handle", "opening")  # the states in which OpenLid touches the lid on purpose


@dataclass(frozen=True, kw_only=True, eq=False)
class OpenLid(Strategy):
    """Open a hinged lid by pushing its handle along the arc about the hinge (a sphere tool, no gripper).

    Geometry (base frame): ``hinge_m`` a point on the hinge axis, ``axis`` the hinge axis, ``handle_m``
    the point the tool centre pushes at (under the handle), ``open_angle_rad`` the open angle. The
    lid angle is the right-hand rotation about ``axis`` from closed, positive when opening (so for a
    horizontal lid, ``axis x (handle - hinge)`` points up). Give all four as arguments, or none: then
    ``start`` reads them from ``info["lid"]`` (the same keys, plus ``angle_rad``, the current angle);
    when that is absent (a lid material detected where there is no lid) it gives up at once and holds
    still ("gave_up", with the reason in :meth:`report`): stopping is the safe answer to a contact it
    cannot resolve.

    Waypoints, each followed by P control saturated at ``speed_mps``: "backing_off" ``backoff_m`` up
    (+z) from the contact; "approaching" to in front of the handle (``pregrasp_out_m`` away from the
    hinge, radially) at the back-off height, at least ``clearance_m`` above the handle; "descending"
    to the pre-grasp point ``pregrasp_below_m`` below the handle (against the opening direction);
    "to_handle" into contact at ``handle_m``. Then "opening": the target moves along the handle's arc
    (radius ``|handle - hinge|`` perpendicular to the axis) at ``angular_rate_radps`` (lowered to
    ``speed_mps / radius`` when the arc would be faster than the speed limit), with its velocity fed
    forward, until ``info["lid"]["angle_rad"]`` (the commanded arc when the env reports no angle)
    reaches ``open_angle_rad``; then "retreating" ``retreat_m`` against the opening direction, and
    "done" (control back to the agent). If the commanded arc reaches ``open_angle_rad +
    overshoot_rad`` and the lid is still not open, it holds still ("gave_up"). The angular part of
    the twist stays zero. Detections of its lid (which map to OpenLid) change nothing; :meth:`notify`
    claims a contact while it goes to or pushes the handle ("to_handle", "opening"), its own.

    Args:
        hinge_m: a point on the hinge axis, m; None: from ``info["lid"]``.
        axis: the hinge axis (any length); None: from ``info["lid"]``.
        handle_m: the tool-centre position touching the handle from below (sphere radius included)
            when the strategy starts, m; None: from ``info["lid"]``.
        open_angle_rad: the lid angle that counts as open, rad; None: from ``info["lid"]``.
        backoff_m: back-off distance up from the contact, m.
        pregrasp_out_m: pre-grasp distance in front of the handle (away from the hinge), m.
        pregrasp_below_m: pre-grasp distance below the handle, m.
        clearance_m: least height above the handle while moving out in front, m.
        angular_rate_radps: opening rate of the commanded arc, rad/s.
        overshoot_rad: commanded arc beyond the open angle before giving up, rad.
        retreat_m: retreat distance after opening, m.
        speed_mps: speed limit, m/s.
        gain_per_s: proportional gain on the position error, 1/s.
        tolerance_m: a waypoint is reached within this distance, m.
    """

    name: ClassVar[str] = "open_lid"
    hinge_m: tuple[float, float, float] | None = None
    axis: tuple[float, float, float] | None = None
    handle_m: tuple[float, float, float] | None = None
    open_angle_rad: float | None = None
    backoff_m: float = 0.03
    pregrasp_out_m: float = 0.03
    pregrasp_below_m: float = 0.02
    clearance_m: float = 0.02
    angular_rate_radps: float = 0.5
    overshoot_rad: float = 0.2
    retreat_m: float = 0.05
    speed_mps: float = 0.15
    gain_per_s: float = 20.0
    tolerance_m: float = 0.001

    def __post_init__(self) -> None:
        given = [k for k in _LID_KEYS if getattr(self, k) is not None]
        if given and len(given) != len(_LID_KEYS):
            missing = [k for k in _LID_KEYS if k not in given]
            raise ValueError(f"give all of {list(_LID_KEYS)} or none (then info['lid'] is read), missing {missing}")
        if given:
            lid = _Lid.build(self.hinge_m, self.axis, self.handle_m, self.open_angle_rad, 0.0, "OpenLid")
            if not lid.open_angle_rad > 0.0:
                raise ValueError(f"open_angle_rad must be positive, got {self.open_angle_rad!r}")
            for key in ("hinge_m", "axis", "handle_m"):
                object.__setattr__(self, key, tuple(float(x) for x in getattr(lid, key)))
            object.__setattr__(self, "open_angle_rad", lid.open_angle_rad)
        for key in ("backoff_m", "pregrasp_out_m", "pregrasp_below_m", "clearance_m"):
            check_positive(key, getattr(self, key))
        check_positive("angular_rate_radps", self.angular_rate_radps)
        check_positive("overshoot_rad", self.overshoot_rad)
        check_positive("retreat_m", self.retreat_m)
        check_speed("speed_mps", self.speed_mps)
        check_positive("gain_per_s", self.gain_per_s)
        check_positive("tolerance_m", self.tolerance_m)
        super().__post_init__()

    def _new_run(self) -> _OpenLidRun:
        return _OpenLidRun()

    def notify(self, detection, obs, info) -> bool:
        """A contact while it goes to or pushes the handle is its own (True: nothing changes); else False."""
        return self._run.state in _OPEN_LID_CONTACT_STATES

    def _lid(self, info: Mapping[str, Any]) -> _Lid:
        reported = info.get("lid")
        angle = 0.0 if not isinstance(reported, Mapping) else reported.get("angle_rad", 0.0)
        if self.hinge_m is not None:
            return _Lid.build(self.hinge_m, self.axis, self.handle_m, self.open_angle_rad, angle, "OpenLid")
        if not isinstance(reported, Mapping) or any(k not in reported for k in _LID_KEYS):
            raise ValueError(
                f"OpenLid needs the lid geometry: give hinge_m, axis, handle_m and open_angle_rad, or use an env "
                f"that puts info['lid'] with keys {list(_LID_KEYS)} (and angle_rad); got info['lid'] = {reported!r}. "
                f"On an env with no lid, map the lid materials to another strategy in the ReactionPolicy table."
            )
        return _Lid.build(*(reported[k] for k in _LID_KEYS), angle, "info['lid']")

    def _start(self, detection, obs, info, history) -> None:
        run = self._run
        try:
            lid = run.lid = self._lid(info)
        except ValueError as exc:  # nothing to open (a lid material detected where there is no lid): hold still
            run.state, run.reason = "gave_up", str(exc)
            return
        run.angle_rad = lid.start_angle_rad
        if lid.start_angle_rad >= lid.open_angle_rad:
            run.state = _DONE
            return
        up = _vec3(obs, "ee_pos") + self.backoff_m * _UP
        # The height of the move out in front, along the opening direction at the handle. The push
        # point lies below the lid's plane, so that direction leans outwards (7 deg for the PackItem
        # lid) and the back-off point, far along the lid, projects lower on it than it stands: the
        # straight move would sink towards the lid on its way (it grazed the lid top by 1 mm and
        # pressed on past its edge). At least the back-off point's height above the handle in the
        # base's vertical keeps the move level for a horizontal lid.
        lift = (up - lid.handle_m) @ _UP
        height = max(float((up - lid.handle_m) @ lid.up), float(lift), self.clearance_m)
        front = lid.handle_m + self.pregrasp_out_m * lid.out
        run.waypoints = [
            ("backing_off", up),
            ("approaching", front + height * lid.up),
            ("descending", front - self.pregrasp_below_m * lid.up),
            ("to_handle", lid.handle_m.copy()),
        ]
        run.rate_radps = min(self.angular_rate_radps, self.speed_mps / lid.radius_m)
        self._next_waypoint()

    def _next_waypoint(self) -> None:
        run = self._run
        run.state, run.target_m = run.waypoints.pop(0)

    def _measured_angle(self, info: Mapping[str, Any]) -> float:
        run = self._run
        reported = info.get("lid")
        if isinstance(reported, Mapping) and "angle_rad" in reported:
            return float(reported["angle_rad"])
        return run.lid.start_angle_rad + run.commanded_rad

    def _act(self, obs, info) -> NDArray[np.float32] | None:
        run = self._run
        lid = run.lid
        if lid is None:  # gave up at the start: no lid geometry
            return _action()
        pos = _vec3(obs, "ee_pos")
        t = _time_s(info)
        while run.waypoints is not None and np.linalg.norm(run.target_m - pos) < self.tolerance_m:
            if run.waypoints:
                self._next_waypoint()
            else:
                run.waypoints = None
                run.state = "opening"
                run.opening_t0_s = t
        if run.state == "opening":
            phi_max = lid.open_angle_rad - lid.start_angle_rad + self.overshoot_rad
            run.commanded_rad = min(run.rate_radps * (t - run.opening_t0_s), phi_max)
            run.angle_rad = self._measured_angle(info)
            if run.angle_rad >= lid.open_angle_rad:
                run.target_m = pos - self.retreat_m * lid.opening_direction(pos)
                run.state = "retreating"
            elif run.commanded_rad >= phi_max:
                if np.linalg.norm(lid.point(phi_max) - pos) < self.tolerance_m:
                    run.state = "gave_up"
                    return _action()
                return _action(_toward(pos, lid.point(phi_max), self.gain_per_s, self.speed_mps))
            else:
                phi = run.commanded_rad
                ff = lid.velocity(phi, run.rate_radps)
                return _action(_toward(pos, lid.point(phi), self.gain_per_s, self.speed_mps, feedforward_mps=ff))
        if run.state == "retreating" and np.linalg.norm(run.target_m - pos) < self.tolerance_m:
            run.state = _DONE
            return None
        if run.state == "gave_up":
            return _action()
        return _action(_toward(pos, run.target_m, self.gain_per_s, self.speed_mps))

    def report(self) -> dict[str, Any]:
        """``lid_angle_rad`` (last measured, or commanded), ``commanded_angle_rad``, ``open_angle_rad``,
        and ``reason`` (why it gave up at the start, else None)."""
        run = self._run
        lid = run.lid
        return {
            "lid_angle_rad": run.angle_rad,
            "commanded_angle_rad": None if lid is None else lid.start_angle_rad + run.commanded_rad,
            "open_angle_rad": None if lid is None else lid.open_angle_rad,
            "reason": run.reason,
        }


# --------------------------------------------------------------------------------------- Continue
@dataclass(eq=False)
class _ContinueRun:
    state: str = _IDLE


@dataclass(frozen=True, kw_only=True, eq=False)
class Continue(Strategy):
    """No reaction: ``start`` finishes at once and ``act`` answers None (the agent keeps control)."""

    name: ClassVar[str] = "continue"

    def _new_run(self) -> _ContinueRun:
        return _ContinueRun()

    def _start(self, detection, obs, info, history) -> None:
        self._run.state = _DONE

    def _act(self, obs, info) -> None:
        return None

"""The model-based momentum observer, and a gate that lets a classifier speak only during contact.

The generalised-momentum observer (De Luca et al. 2006, PHYSICS.md 5; the fuzzy/time-series paper's baseline)
estimates the external joint torque from the measured joint positions, velocities and link-side
torques and the arm's model (Pinocchio, on the same instrumented URDF the simulator loads)::

    p = M(q) dq,   r(t) = K_O (p(t) - p(0) - integral_0^t (tau + C(q, dq)^T dq - g(q) + r) ds)

so that ``dr/dt = K_O (tau_ext - r)``: the residual ``r`` follows the external torque through a
first-order filter of bandwidth ``K_O``, without joint accelerations. A collision is declared while
any joint's ``|r|`` exceeds its threshold.

The observer answers *whether* the arm touches something; the IMU classifier answers *with what*.
:class:`ContactGate` combines them: it passes the classifier's detections only while the observer
has seen contact within the last ``window_s``. The spectrum classifier decides on a 0.41 s window
and was trained on the IMU paper's protocol motions only, so once an impact leaves its window a
motion it never saw (a reaction's back-off and approach) can look like a material to it; the gate
keeps such a window from starting a strategy when nothing touches the arm.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from detection.base import COLLISION, Detection, Detector
from envs.model.robots import check_robot, urdf_path

__all__ = ["ContactGate", "MomentumObserver"]


class MomentumObserver:
    """Generalised-momentum observer on the measured joint streams (a :class:`Detector`).

    Args:
        robot: robot name (``envs.model.robots.ROBOTS``).
        gain_per_s: observer gain ``K_O`` (the residual's bandwidth), 1/s.
        threshold_nm: per-joint detection threshold on ``|r|``, Nm (one number or one per joint).

    ``update`` returns ``Detection(label="collision", confidence=...)`` while any joint's residual
    exceeds its threshold (the confidence grows from 0.5 at the threshold towards 1 at twice it), else
    None; ``residual`` holds the latest ``r`` (Nm) and ``level`` the latest ``max |r| / threshold``
    (a detection above 1). The time step is taken from ``info["time_s"]``.

    Raises:
        ValueError: a bad gain or threshold, or joint streams of the wrong size or not finite.
    """

    def __init__(self, robot: str = "panda", *, gain_per_s: float = 50.0, threshold_nm: float | Any = 2.0) -> None:
        spec = check_robot(robot)
        if not (isinstance(gain_per_s, int | float) and math.isfinite(gain_per_s) and gain_per_s > 0.0):
            raise ValueError(f"gain_per_s must be a positive number, got {gain_per_s!r}")
        thr = np.broadcast_to(np.asarray(threshold_nm, dtype=np.float64), (spec.dof,)).copy()
        if not np.all(np.isfinite(thr) & (thr > 0.0)):
            raise ValueError(f"threshold_nm must be positive, one value or {spec.dof}, got {threshold_nm!r}")
        text, _ = urdf_path(spec)
        self.robot = spec.name
        self.dof = spec.dof
        self.gain_per_s = float(gain_per_s)
        self.threshold_nm = thr
        self.model = pin.buildModelFromXML(text)
        self.data = self.model.createData()
        if self.model.nv != self.dof:
            raise ValueError(f"the {robot} model has {self.model.nv} joints, the robot spec {self.dof}")
        self.reset()

    def reset(self) -> None:
        """Forget the episode: the next update starts the integral."""
        self.residual = np.zeros(self.dof)
        self.level = 0.0
        self._p0: NDArray[np.float64] | None = None
        self._integral = np.zeros(self.dof)
        self._last_t: float | None = None
        self._last_rate = np.zeros(self.dof)

    def _momentum_and_rate(
        self, q: NDArray[np.float64], dq: NDArray[np.float64], tau: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``p = M dq`` and the integrand without ``r``: ``tau + C^T dq - g``."""
        model, data = self.model, self.data
        m = pin.crba(model, data, q)
        m = np.triu(m) + np.triu(m, 1).T  # Pinocchio fills the upper triangle
        c = pin.computeCoriolisMatrix(model, data, q, dq)
        g = pin.computeGeneralizedGravity(model, data, q)
        return m @ dq, tau + c.T @ dq - g

    def update(self, obs: Mapping[str, NDArray[np.floating]], info: Mapping[str, Any]) -> Detection | None:
        """Advance the residual to this step's measurements; a Detection while it exceeds the threshold."""
        q, dq, tau = (np.asarray(obs[k], dtype=np.float64) for k in ("joint_pos", "joint_vel", "joint_torque"))
        for name, x in (("joint_pos", q), ("joint_vel", dq), ("joint_torque", tau)):
            if x.shape != (self.dof,):
                raise ValueError(f"{name} must have shape ({self.dof},) for {self.robot}, got {x.shape}")
            if not np.all(np.isfinite(x)):
                raise ValueError(f"{name} must be finite, got {x.tolist()}")
        t = float(info["time_s"])
        p, rate = self._momentum_and_rate(q, dq, tau)
        if self._p0 is None or self._last_t is None:
            self._p0 = p
        else:
            dt = t - self._last_t
            if not dt > 0.0:
                raise ValueError(f"time_s must increase between updates, got {self._last_t} then {t}")
            # Trapezoidal integral of the model part; r enters at its last value (explicit, stable for K dt < 2).
            self._integral += 0.5 * (rate + self._last_rate) * dt + self.residual * dt
            self.residual = self.gain_per_s * (p - self._p0 - self._integral)
        self._last_t, self._last_rate = t, rate
        excess = self.level = float(np.max(np.abs(self.residual) / self.threshold_nm))
        if excess <= 1.0:
            return None
        return Detection(time_s=t, label=COLLISION, confidence=min(1.0, 0.5 * excess))

    def check_env(self, env: Any) -> None:
        """Refuse an env with another robot (its joint streams would not fit the model)."""
        base = getattr(env, "unwrapped", env)
        space = getattr(base, "observation_space", None)
        if space is not None and "joint_pos" in getattr(space, "spaces", {}):
            n = int(np.prod(space["joint_pos"].shape))
            if n != self.dof:
                raise ValueError(f"the observer models the {self.robot} ({self.dof} joints); this env has {n}")


class ContactGate:
    """A classifier's detections, passed on only while the momentum observer sees contact (a :class:`Detector`).

    Args:
        classifier: the detector that names the material (for example :class:`SpectrumDetector`).
        observer: the detector that decides whether anything touches (a :class:`MomentumObserver`).
        window_s: how long after the observer's last collision the classifier's detections still
            pass (its decision lags the contact by its confirmation and its window), s.
        priority_labels: labels that need less evidence of contact (the body parts, whose light
            taps can stay below the observer's threshold while the classifier already names them):
            they pass within ``window_s`` of the observer's ``level`` (``max |r| / threshold``, a
            :class:`MomentumObserver` attribute) reaching ``priority_level``.
        priority_level: that level, in (0, 1].
        unknown_after_s: None (default), or report a contact the observer has seen for this long
            that the classifier has not named (no detection passed since the contact began) as
            ``"collision"``, with the observer's confidence (and the contact's start as its
            ``onset_s``): a contact the classifier
            cannot name is an unknown one (a soft insert pressed and held, for example, which has
            no vibration of its own). It is held while the contact lasts or until the classifier
            names it. A contact begins at an observer detection more than ``window_s`` after its
            previous one.
        fallback: None (default), or a second classifier for the contacts ``classifier`` cannot
            name: with ``unknown_after_s``, an unnamed contact is reported as the fallback's first
            detection during it (passed as the classifier's would be, and one of
            ``fallback_labels``), with that detection's label and confidence, instead of
            ``"collision"``; if it named none, as ``"collision"``.
        fallback_labels: the labels the fallback is trusted with (None: all).
        fallback_after_s: how long the contact must have gone unnamed before the fallback's label
            is reported (None: ``unknown_after_s``); at most ``unknown_after_s``.

    Both run on every step (so their windows and integrals stay current). ``last_contact_s`` is the
    time of the observer's latest collision, ``last_near_s`` of its latest level at or above
    ``priority_level``; ``suppressed`` counts the classifier's detections the gate held back in this
    episode.

    Raises:
        ValueError: a bad ``window_s``, ``priority_level`` or ``unknown_after_s``, or
            ``priority_labels`` with an observer that has no ``level``.
    """

    def __init__(
        self,
        classifier: Detector,
        observer: Detector,
        *,
        window_s: float = 0.15,
        priority_labels: Collection[str] = (),
        priority_level: float = 0.5,
        unknown_after_s: float | None = None,
        fallback: Detector | None = None,
        fallback_labels: Collection[str] | None = None,
        fallback_after_s: float | None = None,
    ) -> None:
        if not (isinstance(window_s, int | float) and math.isfinite(window_s) and window_s >= 0.0):
            raise ValueError(f"window_s must be a non-negative number of seconds, got {window_s!r}")
        if isinstance(priority_labels, str):
            raise ValueError(f"priority_labels must be a collection of labels, got the string {priority_labels!r}")
        lvl = priority_level
        if isinstance(lvl, bool) or not isinstance(lvl, int | float) or not 0.0 < lvl <= 1.0:
            raise ValueError(f"priority_level must be a number in (0, 1], got {priority_level!r}")
        if priority_labels and not hasattr(observer, "level"):
            raise ValueError(
                f"priority_labels need an observer with a 'level' (such as MomentumObserver); got {observer!r}"
            )
        u = unknown_after_s
        bad_u = isinstance(u, bool) or not isinstance(u, int | float) or not (math.isfinite(u) and u >= 0.0)
        if u is not None and bad_u:
            raise ValueError(f"unknown_after_s must be None or a non-negative number of seconds, got {u!r}")
        if fallback is not None and u is None:
            raise ValueError("a fallback classifier needs unknown_after_s (it names the unknown contacts)")
        fa = u if fallback_after_s is None else fallback_after_s
        bad_fa = isinstance(fa, bool) or not isinstance(fa, int | float) or not math.isfinite(fa) or fa < 0.0
        if fallback is not None and (bad_fa or fa > u):
            raise ValueError(
                "fallback_after_s must be None or a number of seconds in [0, unknown_after_s], "
                f"got {fallback_after_s!r}"
            )
        if isinstance(fallback_labels, str):
            raise ValueError(f"fallback_labels must be a collection of labels, got the string {fallback_labels!r}")
        self.classifier = classifier
        self.observer = observer
        self.fallback = fallback
        self.fallback_labels = None if fallback_labels is None else frozenset(fallback_labels)
        self.fallback_after_s = None if fallback is None else float(fa)
        self.window_s = float(window_s)
        self.unknown_after_s = None if u is None else float(u)
        self.priority_labels = frozenset(priority_labels)
        self.priority_level = float(lvl)
        self.reset()

    def reset(self) -> None:
        self.classifier.reset()
        self.observer.reset()
        if self.fallback is not None:
            self.fallback.reset()
        self._fallback_seen: Detection | None = None  # the fallback's first passed detection in this contact
        self.last_contact_s = -math.inf
        self.last_near_s = -math.inf
        self.suppressed = 0
        self.contact_since_s = -math.inf  # start of the observer's current contact
        self._named = False  # a classifier detection passed since then
        self._unknown: Detection | None = None

    def update(self, obs: Mapping[str, NDArray[np.floating]], info: Mapping[str, Any]) -> Detection | None:
        contact = self.observer.update(obs, info)
        detection = self.classifier.update(obs, info)
        second = None if self.fallback is None else self.fallback.update(obs, info)
        t = float(info["time_s"])
        if contact is not None:
            if t - self.last_contact_s > self.window_s + 1e-9:  # a new contact
                self.contact_since_s, self._named, self._unknown = t, False, None
                self._fallback_seen = None
            self.last_contact_s = t
        if (
            second is not None
            and self._fallback_seen is None
            and (self.fallback_labels is None or second.label in self.fallback_labels)
            and t - self.last_contact_s <= self.window_s + 1e-9
        ):
            self._fallback_seen = second
        if self.priority_labels and (contact is not None or self.observer.level >= self.priority_level):
            self.last_near_s = t
        passed = None
        if detection is not None:
            last = self.last_near_s if detection.label in self.priority_labels else self.last_contact_s
            if t - last <= self.window_s + 1e-9:
                passed = detection
            else:
                self.suppressed += 1
        if passed is not None:
            self._named, self._unknown = True, None
            return passed
        return self._unknown_contact(contact, t)

    def _unknown_contact(self, contact: Detection | None, t: float) -> Detection | None:
        """The held "collision" of a contact the classifier has not named (``unknown_after_s``), or None."""
        if self.unknown_after_s is None or self._named or t - self.last_contact_s > self.window_s + 1e-9:
            self._unknown = None
            return None
        if self._unknown is not None:
            return self._unknown
        since, seen = self.contact_since_s, self._fallback_seen
        if seen is not None and t - since >= self.fallback_after_s - 1e-9:
            self._unknown = Detection(time_s=t, label=seen.label, confidence=seen.confidence, onset_s=since)
        elif contact is not None and t - since >= self.unknown_after_s - 1e-9:
            self._unknown = Detection(time_s=t, label=COLLISION, confidence=contact.confidence, onset_s=since)
        return self._unknown

    def check_env(self, env: Any) -> None:
        """Each detector's own checks."""
        for part in (self.classifier, self.observer, self.fallback):
            check = getattr(part, "check_env", None)
            if check is not None:
                check(env)

    def __getattr__(self, name: str) -> Any:
        # The classifier's own attributes (its model, settings) stay reachable through the gate.
        if name in ("classifier", "observer", "fallback"):
            raise AttributeError(name)
        return getattr(self.classifier, name)

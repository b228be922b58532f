"""The recommended detector stack: a classifier's evidence on the momentum observer's contact events.

Per control step :class:`ContactDetector`

1. runs the momentum observer (:class:`detection.MomentumObserver`) on the joint streams: its
   residual ``r`` (Nm per joint);
2. feeds ``r`` to :class:`detection.events.ContactEvents`, which marks each contact's start and end;
3. runs the classifier: the fused one (:class:`detection.fused.FusedClassifier`, IMU spectrum plus
   the residual) or the IMU paper's (:class:`detection.SpectrumDetector`, its probabilities);
4. lets :class:`detection.decision.EvidenceRule` add up the classifier's log-probabilities since
   the contact's start and report a material once its lead reaches its row of the threshold table,
   or "collision" (unknown) if none has after ``unknown_after_s``.

Outside a contact nothing is reported, so a window the classifier misreads while nothing touches
starts no reaction. :func:`default_detector` builds it with the shipped fused model.

Example:
    >>> det = default_detector("panda")  # doctest: +SKIP
    >>> env = DetectionWrapper(gym.make("ImpactGym/ImpactProtocol-v0"), det)  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from detection.decision import DecisionSettings, EvidenceRule
from detection.events import ENDED, STARTED, ContactEvents, ContactEventSettings
from detection.fused import FusedClassifier, load_fused_model
from detection.model import ModelError
from detection.observer import MomentumObserver, default_observer
from detection.streams import step_time
from envs.contract import Detection
from envs.model.robots import check_robot

__all__ = [
    "DEFAULT_MODELS",
    "ContactDetector",
    "EvidenceSource",
    "SpectrumEvidence",
    "default_detector",
]

# The shipped fused models by robot (detection/weights, made by scripts/train_fused.py).
DEFAULT_MODELS: dict[str, str] = {"panda": "fused_panda.pt"}


class EvidenceSource(Protocol):
    """What :class:`ContactDetector` reads: class probabilities once per step."""

    classes: tuple[str, ...]
    log_probabilities: NDArray[np.float64]

    def reset(self) -> None: ...

    def step(self, obs: Mapping[str, NDArray[np.floating]], residual: NDArray[np.floating]) -> bool: ...


class SpectrumEvidence:
    """The IMU paper's :class:`detection.SpectrumDetector` as an evidence source (its network's
    probabilities each cycle; its own hold and confirmation are not used).

    At a control step longer than its 1 ms hop (10 ms: 100 IMU samples a step) only the step's last
    window is classified; :attr:`cycle_weight` (the windows that ended in the step) tells the rule
    how many cycles that one stands for, so that evidence grows at the same rate per second.

    Args:
        detector: the spectrum detector.
    """

    def __init__(self, detector: Any) -> None:
        self.detector = detector
        self.classes = tuple(detector.model.classes)
        self.log_probabilities = np.zeros(len(self.classes))
        self._hop = detector.settings.hop_samples
        self._size = detector.settings.window_samples
        self.reset()

    def reset(self) -> None:
        self.detector.reset()
        self._windows = 0

    def step(self, obs: Mapping[str, NDArray[np.floating]], residual: NDArray[np.floating]) -> bool:
        self.detector.update(obs, {})
        seen = int(self.detector.spectrum.samples_seen)
        windows = 0 if seen < self._size else (seen - self._size) // self._hop + 1
        new, self.cycle_weight, self._windows = windows > self._windows, float(max(1, windows - self._windows)), windows
        if new:
            self.log_probabilities[:] = np.log(np.maximum(self.detector.probabilities, 1e-300))
        return new

    def check_env(self, env: Any) -> None:
        self.detector.check_env(env)


class ContactDetector:
    """A classifier's evidence on contact events (a :class:`detection.Detector`; see the module docstring).

    Args:
        classifier: an evidence source (:class:`detection.fused.FusedClassifier`, or a
            :class:`SpectrumEvidence`).
        robot: the robot (the observer's model).
        events: contact-event thresholds (default :class:`ContactEventSettings`: 2 Nm start, half of it
            to end, tested on the residual's mean over 0.08 s for a 0.2 s gap; the default detector's are
            the model's, 1 Nm start).
        decision: the threshold table (default :class:`DecisionSettings`).
        observer: the momentum observer (default: :func:`detection.observer.default_observer`, gain 50 /s,
            with the robot's link-side joint friction). Its own
            threshold is not used; the events' are.

    ``update`` returns the rule's report: a material or "collision" during a contact (``onset_s``
    its start) and ``hold_s`` after its end, else None. :attr:`events` and :attr:`rule` expose
    the contact and its evidence.
    """

    def __init__(
        self,
        classifier: EvidenceSource,
        *,
        robot: str = "panda",
        events: ContactEventSettings | None = None,
        decision: DecisionSettings | None = None,
        observer: MomentumObserver | None = None,
    ) -> None:
        spec = check_robot(robot)
        self.robot = spec.name
        self.classifier = classifier
        self.observer = observer if observer is not None else default_observer(spec.name)
        if getattr(self.observer, "robot", spec.name) != spec.name:
            raise ValueError(f"the observer models the {self.observer.robot}; the detector is for the {spec.name}")
        self.events = ContactEvents(events, dof=spec.dof)
        self.decision = decision or DecisionSettings()
        self.rule = EvidenceRule(self.decision, classes=tuple(classifier.classes))
        self.reset()

    def reset(self) -> None:
        """Forget the episode."""
        self.observer.reset()
        self.events.reset()
        self.classifier.reset()
        self.rule.reset()

    def update(self, obs: Mapping[str, NDArray[np.floating]], info: Mapping[str, Any]) -> Detection | None:
        """One control step (observation keys: imu_acc, joint_pos, joint_vel, joint_torque; info: time_s)."""
        t = step_time(info)
        observer, events, rule, classifier = self.observer, self.events, self.rule, self.classifier
        observer.advance(obs, info)  # its residual only: no Detection of its own
        residual = observer.residual
        said = events.update(t, residual)
        if said == STARTED:
            if rule.in_contact:  # the previous contact ended inside this step
                rule.end(t, t)
            rule.start(t, events.contact.start_s)
        if classifier.step(obs, residual):
            report = rule.update(t, classifier.log_probabilities, getattr(classifier, "cycle_weight", 1.0))
        else:
            report = rule.update(t, None)
        if said == ENDED:
            rule.end(t, events.contact.end_s)
            report = rule.report(t)
        return report

    def check_env(self, env: Any) -> None:
        """The observer's and the classifier's checks (robot, IMU rate)."""
        self.observer.check_env(env)
        check = getattr(self.classifier, "check_env", None)
        if callable(check):
            check(env)


class _CheckedFused(FusedClassifier):
    """A fused classifier that refuses an env of another robot or IMU rate."""

    def check_env(self, env: Any) -> None:
        base = getattr(env, "unwrapped", env)
        s = self.settings.spectrum
        imu = getattr(base, "imu_spec", None)
        if imu is not None and abs(float(imu.sample_rate_hz) - s.sample_rate_hz) > 1e-6:
            raise ModelError(
                f"the model was trained on a {s.sample_rate_hz:g} Hz IMU; "
                f"this env's IMU runs at {imu.sample_rate_hz:g} Hz"
            )
        name = getattr(base, "robot_name", None)
        if name is not None and name != s.robot:
            raise ModelError(f"the model was trained on the {s.robot} arm; this env runs the {name}")
        dt, hop_s = getattr(base, "control_dt_s", None), s.hop_samples / s.sample_rate_hz
        if isinstance(dt, float | int) and abs(float(dt) - hop_s) > 1e-9:
            raise ModelError(
                f"the fused model's residual features are taken once per {1e3 * hop_s:g} ms step; this env "
                f"steps every {1e3 * float(dt):g} ms (use a {1e3 * hop_s:g} ms control step, or the "
                "IMU-only SpectrumEvidence, which handles longer steps)"
            )


def fused_classifier(path: str | Path) -> FusedClassifier:
    """A fused classifier from a model file (it checks the env's robot and IMU rate)."""
    return _CheckedFused(load_fused_model(path))


def default_detector(
    robot: str = "panda",
    *,
    model: str | Path | None = None,
    decision: DecisionSettings | None = None,
    events: ContactEventSettings | None = None,
) -> ContactDetector:
    """The recommended detector: the shipped fused classifier on contact events.

    Args:
        robot: the arm (a shipped model exists for: see :data:`DEFAULT_MODELS`).
        model: a fused model file instead of the shipped one.
        decision: the threshold table (default: the one saved with the model, else
            :class:`DecisionSettings`).
        events: the contact-event thresholds (default: the ones saved with the model, else
            :class:`ContactEventSettings`).

    Raises:
        ValueError: an unknown robot, or one no model is shipped for.
        ModelError: the model file is missing or for another robot.
    """
    spec = check_robot(robot)
    if model is None:
        if spec.name not in DEFAULT_MODELS:
            raise ValueError(f"no fused model is shipped for the {spec.name}; shipped for: {', '.join(DEFAULT_MODELS)}")
        ref = resources.files("detection") / "weights" / DEFAULT_MODELS[spec.name]
        with resources.as_file(ref) as path:
            if not Path(path).is_file():
                raise ModelError(
                    f"the shipped model {DEFAULT_MODELS[spec.name]} is missing; "
                    "make it with `python -m scripts.train_fused`"
                )
            classifier = fused_classifier(path)
    else:
        classifier = fused_classifier(model)
    if classifier.settings.robot != spec.name:
        raise ModelError(f"the model is for the {classifier.settings.robot}; asked for the {spec.name}")
    if decision is None:
        saved = classifier.model.metadata.get("decision")
        decision = DecisionSettings(**saved) if isinstance(saved, dict) else DecisionSettings()
    if events is None:
        saved = classifier.model.metadata.get("events")
        events = ContactEventSettings(**saved) if isinstance(saved, dict) else ContactEventSettings()
    return ContactDetector(classifier, robot=spec.name, events=events, decision=decision)

"""``DetectionWrapper``: runs a :class:`detection.base.Detector` on every observation of an env.

The detector sees each observation (the reset's too) with the env's ``info``; its answer, the
latest :class:`detection.base.Detection` or None, goes into ``info["detection"]`` (the key is a
keyword argument). The wrapper changes neither observations, actions nor rewards.

A detector that raises in ``update`` does not drop a reaction silently: by default
(``on_error="stop"``) the wrapper reports a :data:`DETECTOR_ERROR` detection of confidence 0 for
that step, which :class:`reaction.ReactionPolicy` maps to Stop (an unknown label, and a confidence
below any ``min_confidence``), and puts the error (``"ValueError: ..."``) into
``info["detection_error"]`` (None on the steps where the detector answered).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym

from detection.base import Detection, Detector

__all__ = ["DETECTOR_ERROR", "DetectionWrapper"]

DETECTOR_ERROR = "detector_error"  # the label of the detection reported for a detector that raised
_ON_ERROR = ("stop", "raise")


class DetectionWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Put a detector's output into ``info[info_key]`` at every reset and step.

    Args:
        env: any ImpactGym env (observations with ``imu_acc`` and ``joint_pos`` for the spectrum
            detector).
        detector: an object with ``reset()`` and ``update(obs, info)``; a ``check_env(env)`` method,
            where it has one, is called here and after every reset of the env (a reset option
            may change the robot) and may refuse the env with a ValueError.
        info_key: the info key to write.
        error_key: the info key of the detector's error this step (``"TypeName: message"``, or None).
        on_error: what an exception (any ``Exception``) from the detector's ``update`` does: "stop"
            reports ``Detection(label=DETECTOR_ERROR, confidence=0.0)`` at that step's ``time_s``
            (the reaction policy's Stop) and the error in ``info[error_key]``; "raise" lets it through.

    Raises:
        TypeError: ``detector`` lacks ``reset`` or ``update``.
        ValueError: ``info_key`` or ``error_key`` is empty, the two are equal, or ``on_error`` is not
            "stop" or "raise".
    """

    def __init__(
        self,
        env: gym.Env,
        detector: Detector,
        *,
        info_key: str = "detection",
        error_key: str = "detection_error",
        on_error: str = "stop",
    ) -> None:
        if not (callable(getattr(detector, "reset", None)) and callable(getattr(detector, "update", None))):
            raise TypeError(f"detector must have reset() and update(obs, info); got {type(detector).__name__}")
        for name, key in (("info_key", info_key), ("error_key", error_key)):
            if not isinstance(key, str) or not key:
                raise ValueError(f"{name} must be a non-empty string, got {key!r}")
        if error_key == info_key:
            raise ValueError(f"error_key must differ from info_key, both are {info_key!r}")
        if on_error not in _ON_ERROR:
            raise ValueError(f"on_error must be one of {list(_ON_ERROR)}, got {on_error!r}")
        gym.utils.RecordConstructorArgs.__init__(
            self, detector=detector, info_key=info_key, error_key=error_key, on_error=on_error
        )
        gym.Wrapper.__init__(self, env)
        self.detector = detector
        self.info_key = info_key
        self.error_key = error_key
        self.on_error = on_error
        self._check_env()

    def _check_env(self) -> None:
        check = getattr(self.detector, "check_env", None)
        if callable(check):
            check(self.env)

    def _update(self, obs: Any, info: dict[str, Any]) -> None:
        """``info[info_key]`` and ``info[error_key]`` from the detector's answer (or its exception)."""
        try:
            info[self.info_key], info[self.error_key] = self.detector.update(obs, info), None
        except Exception as exc:
            if self.on_error == "raise":
                raise
            try:
                t = float(info["time_s"])
            except (KeyError, TypeError, ValueError):
                t = math.nan
            t = t if math.isfinite(t) else 0.0  # a Detection's time must be finite
            info[self.info_key] = Detection(time_s=t, label=DETECTOR_ERROR, confidence=0.0)
            info[self.error_key] = f"{type(exc).__name__}: {exc}"

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._check_env()
        self.detector.reset()
        self._update(obs, info)
        return obs, info

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._update(obs, info)
        return obs, reward, terminated, truncated, info

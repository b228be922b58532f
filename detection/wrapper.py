"""``DetectionWrapper``: runs a :class:`detection.base.Detector` on every observation of an env.

The detector sees each observation (the reset's too) with the env's ``info``; its answer, the
latest :class:`detection.base.Detection` or None, goes into ``info["detection"]`` (the key is a
keyword argument). The wrapper changes neither observations, actions nor rewards.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from detection.base import Detector

__all__ = ["DetectionWrapper"]


class DetectionWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Put a detector's output into ``info[info_key]`` at every reset and step.

    Args:
        env: any ImpactGym env (observations with ``imu_acc`` and ``joint_pos`` for the spectrum
            detector).
        detector: an object with ``reset()`` and ``update(obs, info)``; a ``check_env(env)`` method,
            where it has one, is called here and after every reset of the env (a reset option
            may change the robot) and may refuse the env with a ValueError.
        info_key: the info key to write.

    Raises:
        TypeError: ``detector`` lacks ``reset`` or ``update``.
        ValueError: ``info_key`` is empty.
    """

    def __init__(self, env: gym.Env, detector: Detector, *, info_key: str = "detection") -> None:
        if not (callable(getattr(detector, "reset", None)) and callable(getattr(detector, "update", None))):
            raise TypeError(f"detector must have reset() and update(obs, info); got {type(detector).__name__}")
        if not isinstance(info_key, str) or not info_key:
            raise ValueError(f"info_key must be a non-empty string, got {info_key!r}")
        gym.utils.RecordConstructorArgs.__init__(self, detector=detector, info_key=info_key)
        gym.Wrapper.__init__(self, env)
        self.detector = detector
        self.info_key = info_key
        self._check_env()

    def _check_env(self) -> None:
        check = getattr(self.detector, "check_env", None)
        if callable(check):
            check(self.env)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._check_env()
        self.detector.reset()
        info[self.info_key] = self.detector.update(obs, info)
        return obs, info

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info[self.info_key] = self.detector.update(obs, info)
        return obs, reward, terminated, truncated, info

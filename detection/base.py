"""The detector contract of DESIGN.md: the :class:`Detection` result and the :class:`Detector` protocol.

A detector sees one control step's observation at a time (for the IMU, a K x 3 block at 10 kHz)
and answers a :class:`Detection` or None. Detectors read observations only; ground truth in
``info`` is for labels and scores, never for deciding.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["COLLISION", "NO_COLLISION", "Detection", "Detector"]

NO_COLLISION = "no_collision"  # the spectrum classifier's class for "nothing is touching"
COLLISION = "collision"  # the label of a detector that knows no material (DESIGN.md): an unnamed contact


@dataclass(frozen=True)
class Detection:
    """One decision of a detector.

    Attributes:
        time_s: when the detector decided (the env's ``info["time_s"]`` of that step), s.
        label: "collision", or a material name (``envs.physics.materials.MATERIALS``).
        confidence: the detector's confidence in ``label``, in [0, 1].
        link: the link the contact is on, where the detector isolates it.
        direction: the contact direction, where the detector identifies it.
        onset_s: when the contact this detection is about began, where the detector knows it (a
            :class:`detection.ContactGate`'s late reports), s; None: unknown (about ``time_s``).
    """

    time_s: float
    label: str
    confidence: float
    link: str | None = None
    direction: str | None = None
    onset_s: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.label, str) or not self.label:
            raise ValueError(f"label must be a non-empty string, got {self.label!r}")
        if not (isinstance(self.time_s, int | float | np.floating) and math.isfinite(self.time_s)):
            raise ValueError(f"time_s must be a finite number of seconds, got {self.time_s!r}")
        if not (isinstance(self.confidence, int | float | np.floating) and 0.0 <= self.confidence <= 1.0):
            raise ValueError(f"confidence must be in [0, 1], got {self.confidence!r}")
        o = self.onset_s
        if o is not None and not (isinstance(o, int | float | np.floating) and math.isfinite(o) and o <= self.time_s):
            raise ValueError(f"onset_s must be None or a finite time no later than time_s, got {o!r}")


@runtime_checkable
class Detector(Protocol):
    """What :class:`detection.DetectionWrapper` drives: one ``update`` per control step."""

    def reset(self) -> None:
        """Forget the stream (a new episode begins)."""

    def update(self, obs: Mapping[str, np.ndarray], info: Mapping[str, Any]) -> Detection | None:
        """Take one step's observation; the current detection, or None while nothing is detected."""

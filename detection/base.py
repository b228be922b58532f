"""The detector contract of docs/design.md section 5: the :class:`Detection` result and the :class:`Detector` protocol.

:class:`Detection`, :data:`COLLISION` and :data:`NO_COLLISION` live in :mod:`envs.contract` (the
contract every layer shares) and are re-exported here.

A detector sees one control step's observation at a time (for the IMU, a K x 3 block at 10 kHz)
and answers a :class:`Detection` or None. Detectors read observations only; ground truth in
``info`` is for labels and scores, never for deciding.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from envs.contract import COLLISION, NO_COLLISION, Detection

__all__ = ["COLLISION", "NO_COLLISION", "Detection", "Detector"]


@runtime_checkable
class Detector(Protocol):
    """What :class:`detection.DetectionWrapper` drives: one ``update`` per control step."""

    def reset(self) -> None:
        """Forget the stream (a new episode begins)."""

    def update(self, obs: Mapping[str, np.ndarray], info: Mapping[str, Any]) -> Detection | None:
        """Take one step's observation; the current detection, or None while nothing is detected."""

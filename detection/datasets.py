"""Impact datasets for detectors: the reader of the files that ``impactgym-dataset`` writes.

The format and the reader live in :mod:`envs.datasets` (``envs.datasets.format``,
``envs.datasets.reader``), beside the generator that writes them; this module re-exports what a
detector reads with, so ``from detection.datasets import ImpactDataset`` and ``from envs.datasets
import ImpactDataset`` are the same class. Neither loads PyBullet. An example is in
:mod:`envs.datasets.reader`; writing files is :mod:`envs.datasets.format`'s.
"""

from __future__ import annotations

from envs.datasets.format import IMU_STREAMS, JOINT_STREAMS, STREAMS, DatasetError
from envs.datasets.reader import Experiment, ExperimentInfo, ImpactDataset, Windows, sliding_windows

__all__ = [
    "IMU_STREAMS",
    "JOINT_STREAMS",
    "STREAMS",
    "DatasetError",
    "Experiment",
    "ExperimentInfo",
    "ImpactDataset",
    "Windows",
    "sliding_windows",
]

"""Impact datasets for detectors: the reader of the files that ``impactgym-dataset`` writes.

The format and the reader live in :mod:`envs.datasets` (``envs.datasets.format``,
``envs.datasets.reader``), beside the generator that writes them; this module re-exports what a
detector needs, so ``from detection.datasets import ImpactDataset`` and ``from envs.datasets import
ImpactDataset`` are the same class. Neither loads PyBullet. An example is in :mod:`envs.datasets.reader`.
"""

from __future__ import annotations

from envs.datasets.format import (
    FORMAT,
    FORMAT_VERSION,
    IMU_STREAMS,
    JOINT_STREAMS,
    STREAMS,
    DatasetError,
    ExperimentRecord,
    check_experiment_group,
    create_dataset_file,
    read_header,
    write_experiment,
)
from envs.datasets.reader import Experiment, ExperimentInfo, ImpactDataset, Windows, sliding_windows

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "IMU_STREAMS",
    "JOINT_STREAMS",
    "STREAMS",
    "DatasetError",
    "Experiment",
    "ExperimentInfo",
    "ExperimentRecord",
    "ImpactDataset",
    "Windows",
    "check_experiment_group",
    "create_dataset_file",
    "read_header",
    "sliding_windows",
    "write_experiment",
]

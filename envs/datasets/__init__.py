"""Impact datasets: the grid, the runner and its backends, the HDF5 format, and the reader.

``impactgym-dataset`` (``scripts/generate_dataset.py``) is a command line over this package:

* :mod:`envs.datasets.grid`: :class:`GridSpec` (Table I of the IMU paper by default, plus
  collision-free runs), :func:`build_tasks`, :func:`experiment_seed`;
* :mod:`envs.datasets.experiment`: :func:`run_experiment`, one recorded protocol run;
* :mod:`envs.datasets.backends`: worker processes or Ray tasks;
* :mod:`envs.datasets.writer`: create, resume and verify a file (:class:`DatasetWriter`);
* :mod:`envs.datasets.runner`: :func:`generate` (grid + backend + writer) and its :class:`Summary`;
* :mod:`envs.datasets.format`: the file format (streams, time base, attributes) and its writer;
* :mod:`envs.datasets.reader`: :class:`ImpactDataset` (also ``detection.datasets``).

Importing the package loads no PyBullet (the envs are made inside the workers).
"""

from __future__ import annotations

from envs.datasets.backends import BACKENDS
from envs.datasets.experiment import ENV_ID, run_experiment
from envs.datasets.format import (
    FORMAT,
    FORMAT_VERSION,
    IMU_STREAMS,
    JOINT_STREAMS,
    STREAMS,
    DatasetError,
    ExperimentKey,
    ExperimentRecord,
)
from envs.datasets.grid import ExperimentTask, GridSpec, build_tasks, experiment_seed
from envs.datasets.reader import Experiment, ExperimentInfo, ImpactDataset, Windows, sliding_windows
from envs.datasets.runner import RunOptions, Summary, generate
from envs.datasets.writer import DatasetWriter

__all__ = [
    "BACKENDS",
    "ENV_ID",
    "FORMAT",
    "FORMAT_VERSION",
    "IMU_STREAMS",
    "JOINT_STREAMS",
    "STREAMS",
    "DatasetError",
    "DatasetWriter",
    "Experiment",
    "ExperimentInfo",
    "ExperimentKey",
    "ExperimentRecord",
    "ExperimentTask",
    "GridSpec",
    "ImpactDataset",
    "RunOptions",
    "Summary",
    "Windows",
    "build_tasks",
    "experiment_seed",
    "generate",
    "run_experiment",
    "sliding_windows",
]

"""impactgym detection: detectors, their features and models, and the impact dataset reader.

``detection.datasets`` reads the HDF5 files that ``impactgym-dataset`` writes: filter experiments
by scenario, load aligned streams, cut sliding windows. Detectors arrive with their issues.
"""

from __future__ import annotations

from detection.datasets import DatasetError, Experiment, ExperimentInfo, ImpactDataset, Windows, sliding_windows

__all__ = ["DatasetError", "Experiment", "ExperimentInfo", "ImpactDataset", "Windows", "sliding_windows"]

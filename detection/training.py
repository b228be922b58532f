"""From an impact dataset to the classifier's labelled training set (IMU paper Sec. III-B/C).

For each experiment: gravity compensation (eq. 1, Pinocchio) and magnitude (eq. 2), the features of
every window, K-means labelling, and the experiment's split by repetition (Sec. III-C.1: of 20
repetitions of a scenario, 14 train, 3 validate, 3 test). The result is saved as an ``.npz`` of
plain arrays (read back with ``allow_pickle=False``).
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection.datasets import DatasetError, Experiment, ImpactDataset
from detection.features import SpectrumSettings, amplitude_spectra
from detection.gravity import GravityCompensation, magnitude
from detection.labelling import LABELLINGS, label_by_contact, label_by_onset, label_experiment
from detection.model import CLASSES, _umask
from envs.validate import check_choice, check_int

__all__ = ["SPLITS", "TrainingSet", "build_training_set", "experiment_features", "provenance", "split_of"]

SPLITS: tuple[str, ...] = ("train", "val", "test")


def split_of(repetition: int, *, repetitions: int = 20, train: int = 14, val: int = 3) -> str:
    """The split of a repetition: the first ``train`` of every ``repetitions``, then ``val``, then test."""
    r = int(repetition) % repetitions
    return "train" if r < train else "val" if r < train + val else "test"


def experiment_features(
    exp: Experiment, settings: SpectrumSettings, compensation: GravityCompensation
) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray[np.float64]]:
    """``(features, mean_magnitude, time_s)`` of every whole window of one experiment.

    ``time_s`` is the time of each window's last sample (when a streaming detector has it).
    """
    if abs(exp.imu_rate_hz - settings.sample_rate_hz) > 1e-6:
        raise DatasetError(
            f"experiment {exp.info.name} has a {exp.imu_rate_hz:g} Hz IMU; the features are set for "
            f"{settings.sample_rate_hz:g} Hz"
        )
    comp = compensation.compensate_record(exp["imu_acc"], exp["joint_pos"], exp.samples_per_step)
    mag = magnitude(comp)
    feats, ends = amplitude_spectra(mag, settings)
    csum = np.concatenate(([0.0], np.cumsum(mag)))
    size = settings.window_samples
    mean_mag = (csum[ends + 1] - csum[ends + 1 - size]) / size
    times = exp.imu_t0_s + ends / exp.imu_rate_hz
    return feats, mean_mag, times


@dataclass(frozen=True, eq=False)
class TrainingSet:
    """Labelled windows of a dataset.

    Attributes:
        features: (N, F) float32 amplitude spectra.
        labels: (N,) class index into ``classes``.
        split: (N,) 0 train, 1 validation, 2 test.
        experiment: (N,) index of the source experiment in ``experiments``.
        time_s: (N,) time of the window's last sample in its experiment, s.
        experiments: names of the source experiments.
        classes: class names.
        settings: feature settings.
        labelling: how the windows were labelled ("kmeans" or "contact").
        provenance: what made them: dataset file, clusters, split and seed (see :func:`provenance`).
    """

    features: NDArray[np.float32]
    labels: NDArray[np.int64]
    split: NDArray[np.int8]
    experiment: NDArray[np.int64]
    time_s: NDArray[np.float64]
    experiments: tuple[str, ...]
    classes: tuple[str, ...]
    settings: SpectrumSettings
    labelling: str = "kmeans"
    provenance: dict[str, Any] = field(default_factory=dict)

    def part(self, split: str) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
        """``(features, labels)`` of one split ("train", "val" or "test")."""
        check_choice("split", split, SPLITS)
        mask = self.split == SPLITS.index(split)
        return self.features[mask], self.labels[mask]

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write atomically as ``.npz`` (plain arrays only)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp.npz")
        os.close(fd)
        try:
            np.savez(
                tmp,
                features=self.features,
                labels=self.labels,
                split=self.split,
                experiment=self.experiment,
                time_s=self.time_s,
                experiments=np.array(self.experiments, dtype=str),
                classes=np.array(self.classes, dtype=str),
                settings=np.array(json.dumps(self.settings.to_dict())),
                labelling=np.array(self.labelling),
                provenance=np.array(json.dumps(self.provenance)),
            )
            os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it 0600
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TrainingSet:
        """Read a set written by :meth:`save`.

        Raises:
            DatasetError: not such a file.
        """
        try:
            with np.load(path, allow_pickle=False) as z:
                settings = SpectrumSettings.from_dict(json.loads(str(z["settings"])))
                return cls(
                    features=z["features"],
                    labels=z["labels"],
                    split=z["split"],
                    experiment=z["experiment"],
                    time_s=z["time_s"],
                    experiments=tuple(str(s) for s in z["experiments"]),
                    classes=tuple(str(s) for s in z["classes"]),
                    settings=settings,
                    labelling=str(z["labelling"]) if "labelling" in z.files else "kmeans",
                    provenance=json.loads(str(z["provenance"])) if "provenance" in z.files else {},
                )
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise DatasetError(f"{path} is not a training set written by TrainingSet.save: {exc}") from exc


def _label_one(args: tuple[str, str, SpectrumSettings, int, int, tuple[int, int, int], str]) -> dict[str, Any]:
    path, name, settings, seed, n_clusters, split, labelling = args
    compensation = _compensation(settings.robot)
    exp = _dataset(path).load(name)
    feats, mean_mag, times = experiment_features(exp, settings, compensation)
    info = exp.info
    rng = np.random.default_rng([seed, info.index])
    ends = np.round((times - exp.imu_t0_s) * exp.imu_rate_hz).astype(np.int64)
    if labelling in ("contact", "onset") and info.collision:
        contact = np.asarray(exp["contact_force_n"]) > 0.0
        by = label_by_contact if labelling == "contact" else label_by_onset
        chosen = by(ends, contact, window_samples=settings.window_samples, rng=rng)
    else:
        chosen = label_experiment(
            feats,
            mean_mag,
            collision=info.collision,
            rng=rng,
            n_clusters=n_clusters,
            ends=ends,
            window_samples=settings.window_samples,
            rank_by="spectrum" if labelling == "kmeans_spectrum" else "magnitude",
        )
    idx, labels = chosen.labels(info.label)
    return {
        "name": name,
        "features": feats[idx],
        "labels": np.array([CLASSES.index(c) for c in labels], dtype=np.int64),
        "time_s": times[idx],
        "split": SPLITS.index(split_of(info.repetition, repetitions=sum(split), train=split[0], val=split[1])),
    }


_COMPENSATION: dict[str, GravityCompensation] = {}
_OPEN: dict[str, ImpactDataset] = {}  # per process: opening a dataset reads every experiment's attributes


def _dataset(path: str) -> ImpactDataset:
    if path not in _OPEN:
        _OPEN[path] = ImpactDataset(path)
    return _OPEN[path]


def _compensation(robot: str) -> GravityCompensation:
    if robot not in _COMPENSATION:
        _COMPENSATION[robot] = GravityCompensation(robot)
    return _COMPENSATION[robot]


def provenance(
    dataset: str | os.PathLike[str], *, n_clusters: int, split: tuple[int, int, int], seed: int, labelling: str
) -> dict[str, Any]:
    """What a labelled set depends on besides the feature settings (a cache is reused only if equal)."""
    return {
        "dataset": str(Path(dataset).resolve()),
        "n_clusters": int(n_clusters),
        "split": [int(n) for n in split],
        "seed": int(seed),
        "labelling": labelling,
    }


def build_training_set(
    dataset: str | os.PathLike[str],
    settings: SpectrumSettings | None = None,
    *,
    names: Sequence[str] | None = None,
    seed: int = 0,
    n_clusters: int = 24,
    split: tuple[int, int, int] = (14, 3, 3),
    labelling: str = "kmeans",
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> TrainingSet:
    """Label the windows of every experiment (or of ``names``) of an impact dataset.

    Args:
        dataset: the HDF5 file written by ``impactgym-dataset``.
        settings: feature settings (default: the paper's).
        names: experiments to use (default: all).
        seed: labelling seed.
        n_clusters: K-means clusters per experiment (24).
        split: repetitions of each scenario for training, validation and test, in that order of
            repetition index (Sec. III-C.1: 14, 3, 3 of 20; indices wrap modulo their sum).
        labelling: "kmeans" (the paper's, Sec. III-C.1: the collision cluster has the highest mean
            acceleration magnitude), "kmeans_spectrum" (the same clusters, ranked by the mean
            amplitude of their spectra), "contact" (the simulator's true contact force: every window
            holding 1 ms of contact; see :func:`detection.labelling.label_by_contact`) or "onset"
            (the windows holding the true contact's start; :func:`detection.labelling.label_by_onset`).
        workers: processes.
        progress: called with (done, total) after each experiment.

    Raises:
        DatasetError: the file is not a dataset, or its materials are not classes of the model.
    """
    settings = settings or SpectrumSettings()
    path = str(dataset)
    with ImpactDataset(path) as ds:
        chosen = list(names) if names is not None else list(ds.names)
        for name in chosen:
            info = ds.info(name)
            if info.label not in CLASSES:
                raise DatasetError(f"experiment {name} is of {info.label!r}, not a class of {list(CLASSES)}")
            if info.robot != settings.robot:
                raise DatasetError(f"experiment {name} ran the {info.robot}; the settings are for the {settings.robot}")
    if len(split) != 3 or any(not isinstance(n, int) or n < 0 for n in split) or split[0] < 1:
        raise ValueError(f"split must be 3 counts (train >= 1, val, test), got {split!r}")
    check_int("n_clusters", n_clusters, lo=1)
    check_choice("labelling", labelling, LABELLINGS)
    tasks = [(path, name, settings, seed, n_clusters, tuple(split), labelling) for name in chosen]
    results: list[dict[str, Any]] = []
    if workers <= 1:
        try:
            for i, task in enumerate(tasks):
                results.append(_label_one(task))
                if progress:
                    progress(i + 1, len(tasks))
        finally:
            opened = _OPEN.pop(path, None)
            if opened is not None:
                opened.close()
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for i, res in enumerate(pool.map(_label_one, tasks, chunksize=4)):
                results.append(res)
                if progress:
                    progress(i + 1, len(tasks))
    if not results:
        raise DatasetError(f"{path}: no experiments to label")
    return TrainingSet(
        features=np.concatenate([r["features"] for r in results]),
        labels=np.concatenate([r["labels"] for r in results]),
        split=np.concatenate([np.full(r["labels"].size, r["split"], dtype=np.int8) for r in results]),
        experiment=np.concatenate([np.full(r["labels"].size, i, dtype=np.int64) for i, r in enumerate(results)]),
        time_s=np.concatenate([r["time_s"] for r in results]),
        experiments=tuple(r["name"] for r in results),
        classes=CLASSES,
        settings=settings,
        labelling=labelling,
        provenance=provenance(path, n_clusters=n_clusters, split=split, seed=seed, labelling=labelling),
    )

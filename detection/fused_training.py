"""Training the fused classifier: from an impact dataset to a :class:`detection.fused.FusedModel`.

The same grid and split as the IMU paper's model (``impactgym-dataset``; Sec. III-C.1's split by
repetition, :func:`detection.training.split_of`), and per experiment:

1. the paper's spectrum features of every window (:func:`detection.training.experiment_features`);
2. the momentum observer's residual over the recorded joint streams (:func:`experiment_residual`,
   the same :class:`detection.MomentumObserver` the streaming detector runs) and its features at
   each window's end (:func:`detection.fused.residual_features`);
3. labels from the simulator's ground truth, transitions included: labelling "onset" gives the
   material to every window that holds the contact's start (its first windows, which the paper
   left out and where its misclassifications were), "contact" to every window that holds 1 ms of
   contact (:mod:`detection.labelling`); as many contact-free windows become "no collision", and a
   collision-free run gives ``free_windows`` of its windows.

:func:`train_fused` trains the network by the paper's recipe (Adam, early stopping on the
validation loss; :func:`detection.model.train_classifier`) and records the dataset, labelling,
settings and the test split's per-class precision in the model's metadata.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection.datasets import DatasetError, Experiment, ImpactDataset
from detection.fused import FusedModel, FusedSettings, residual_features
from detection.gravity import GravityCompensation
from detection.labelling import label_by_contact, label_by_onset
from detection.model import CLASSES, TrainingSettings, train_classifier
from detection.observer import MomentumObserver, default_observer
from detection.training import SPLITS, TrainingSet, experiment_features, split_of
from envs.validate import check_choice, check_int

__all__ = [
    "FUSED_LABELLINGS",
    "FUSED_TRAINING",
    "SHIPPED_DECISION",
    "SHIPPED_EVENTS",
    "build_fused_training_set",
    "class_precision",
    "class_precision_given_contact",
    "experiment_fused_features",
    "experiment_residual",
    "train_fused",
    "train_fused_model",
]

FUSED_LABELLINGS: tuple[str, ...] = ("onset", "contact")

# The decision table and contact-event start saved with the shipped model (scripts/train_fused.py's
# defaults), chosen on validation scenes, never on the scored ones (evaluate_detector's seeds 7001
# and 7002, evaluate_reaction's 0-4):
# * off-grid protocol scenes with reset seeds 7101 and 7102 (48 impacts, 4 free runs, Fig. 12's
#   hands). With the 2 Nm start a pressed foam layer's residual took 90-470 ms to start a contact
#   (the classifier named it 1 ms later), and one never did; 1 Nm is twice the free-motion
#   residual's largest value with the simulated friction in the model (0.50 Nm, Panda; README).
#   At 1 Nm a 10-nat default margin read 1 of 48 first reports wrong (an upper arm as a lower arm),
#   20 nats none, at 1-2 ms more delay; metal at 5 nats kept its median delay at 5.4 ms (10 nats:
#   6.2) without a wrong first report (lower margins on wood read metal as wood: 2 of 48 at 5-7.5).
# * PackItem episodes (evaluate_reaction seeds 100, 200, 300): OpenLid's push on a wooden lid's
#   handle, a contact of its own, was read as an upper arm within 0.2 s (a Retract stopped the
#   opening), and a hand's or a cardboard insert's first milliseconds as the plastic wall's tap. An
#   upper arm at 60 nats and plastic at 40 (seed 300, 60 episodes: success 0.973 -> 0.973, correct
#   strategy 0.950 -> 0.967 against upper arm 60 alone; seed 200: the lid failure gone) cost the
#   protocol scenes 4.5 ms of median delay on the upper arm (16.9 -> 21.4) and 2.3 ms on plastic,
#   with every first report still right.
SHIPPED_EVENTS: dict[str, Any] = {"start_nm": 1.0}
SHIPPED_DECISION: dict[str, Any] = {
    "default_margin_nats": 20.0,
    "margins_nats": {"metal": 5.0, "plastic": 40.0, "upper_arm": 60.0},
}


def experiment_residual(exp: Experiment, observer: MomentumObserver) -> NDArray[np.float64]:
    """The observer's residual after each joint row of a recorded experiment, (T, dof) Nm.

    Row k is what the streaming observer holds after the step that delivered joint row k (the
    reset's reading is row 0), fed exactly as :class:`detection.contact.ContactDetector` feeds it.
    """
    q, dq, tau = (np.asarray(exp[k], dtype=np.float64) for k in ("joint_pos", "joint_vel", "joint_torque"))
    times = exp.time_s("joint_pos")
    observer.reset()
    out = np.empty_like(q)
    for k in range(q.shape[0]):  # Pinocchio takes one configuration at a time
        observer.update({"joint_pos": q[k], "joint_vel": dq[k], "joint_torque": tau[k]}, {"time_s": float(times[k])})
        out[k] = observer.residual
    return out


def experiment_fused_features(
    exp: Experiment, settings: FusedSettings, compensation: GravityCompensation, observer: MomentumObserver
) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray[np.int64]]:
    """``(features, time_s, ends)`` of every whole window: the spectrum inputs, then the residual features.

    ``ends`` is each window's last IMU row; its joint step is ``ends // samples_per_step``.
    """
    spec, _, times = experiment_features(exp, settings.spectrum, compensation)
    ends = np.round((times - exp.imu_t0_s) * exp.imu_rate_hz).astype(np.int64)
    steps = ends // exp.samples_per_step
    res = residual_features(experiment_residual(exp, observer), steps, settings.residual_lags_ms)
    return np.concatenate((settings.spectrum_inputs(spec), res), axis=1), times, ends


_STATE: dict[str, Any] = {}


def _label_one(args: tuple[str, str, FusedSettings, int, tuple[int, int, int], str, int]) -> dict[str, Any]:
    path, name, settings, seed, split, labelling, free_windows = args
    robot = settings.robot
    if _STATE.get("robot") != robot:
        _STATE.update(
            robot=robot,
            compensation=GravityCompensation(robot),
            observer=default_observer(robot, gain_per_s=settings.observer_gain_per_s),
        )
    if _STATE.get("path") != path:
        if _STATE.get("dataset") is not None:
            _STATE["dataset"].close()
        _STATE.update(path=path, dataset=ImpactDataset(path))
    exp = _STATE["dataset"].load(name)
    feats, times, ends = experiment_fused_features(exp, settings, _STATE["compensation"], _STATE["observer"])
    info = exp.info
    rng = np.random.default_rng([seed, info.index])
    if info.collision:
        contact = np.asarray(exp["contact_force_n"]) > 0.0
        by = label_by_onset if labelling == "onset" else label_by_contact
        chosen = by(ends, contact, window_samples=settings.spectrum.window_samples, rng=rng)
        idx, labels = chosen.labels(info.label)
        y = np.array([CLASSES.index(c) for c in labels], dtype=np.int64)
    else:
        idx = np.sort(rng.choice(feats.shape[0], size=min(free_windows, feats.shape[0]), replace=False))
        y = np.zeros(idx.size, dtype=np.int64)
    return {
        "name": name,
        "features": feats[idx],
        "labels": y,
        "time_s": times[idx],
        "split": SPLITS.index(split_of(info.repetition, repetitions=sum(split), train=split[0], val=split[1])),
    }


def build_fused_training_set(
    dataset: str | os.PathLike[str],
    settings: FusedSettings | None = None,
    *,
    names: Sequence[str] | None = None,
    seed: int = 0,
    split: tuple[int, int, int] = (14, 3, 3),
    labelling: str = "onset",
    free_windows: int = 400,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> TrainingSet:
    """Labelled fused windows of every experiment (or of ``names``) of an impact dataset.

    Args:
        dataset: the HDF5 file written by ``impactgym-dataset``.
        settings: the inputs (default :class:`FusedSettings`).
        names: experiments to use (default all).
        seed: draws the "no collision" windows.
        split: repetitions per scenario for training, validation and test (Sec. III-C.1: 14, 3, 3).
        labelling: "onset" (the windows that hold the contact's start) or "contact" (every window
            with 1 ms of contact).
        free_windows: "no collision" windows drawn from each collision-free run.
        workers: processes.
        progress: called with (done, total) after each experiment.

    Returns:
        A :class:`detection.training.TrainingSet` whose ``features`` are the fused inputs (its
        ``settings`` the spectrum part; ``provenance["fused_settings"]`` the whole).

    Raises:
        DatasetError: not a dataset, an experiment of another robot or of a material that is no class.
        ValueError: a bad split, labelling or count.
    """
    settings = settings or FusedSettings()
    path = str(Path(dataset).resolve())
    check_choice("labelling", labelling, FUSED_LABELLINGS)
    check_int("free_windows", free_windows, lo=1)
    if len(split) != 3 or any(not isinstance(n, int) or n < 0 for n in split) or split[0] < 1:
        raise ValueError(f"split must be 3 counts (train >= 1, val, test), got {split!r}")
    with ImpactDataset(path) as ds:
        chosen = list(names) if names is not None else list(ds.names)
        for name in chosen:
            info = ds.info(name)
            if info.label not in CLASSES:
                raise DatasetError(f"experiment {name} is of {info.label!r}, not a class of {list(CLASSES)}")
            if info.robot != settings.robot:
                raise DatasetError(f"experiment {name} ran the {info.robot}; the settings are for the {settings.robot}")
    tasks = [(path, name, settings, seed, tuple(split), labelling, free_windows) for name in chosen]
    results: list[dict[str, Any]] = []
    if workers <= 1:
        for i, task in enumerate(tasks):
            results.append(_label_one(task))
            if progress:
                progress(i + 1, len(tasks))
        if _STATE.get("dataset") is not None:
            _STATE.pop("dataset").close()
            _STATE.pop("path", None)
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for i, res in enumerate(pool.map(_label_one, tasks, chunksize=2)):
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
        settings=settings.spectrum,
        labelling=labelling,
        provenance={
            "dataset": path,
            "split": [int(n) for n in split],
            "seed": int(seed),
            "labelling": labelling,
            "free_windows": int(free_windows),
            "fused_settings": settings.to_dict(),
        },
    )


def class_precision(
    predicted: NDArray[np.integer], labels: NDArray[np.integer], classes: tuple[str, ...]
) -> dict[str, float | None]:
    """Per class, the fraction of windows predicted as it that are it (None: never predicted)."""
    p = np.asarray(predicted)
    y = np.asarray(labels)
    out: dict[str, float | None] = {}
    for c, name in enumerate(classes):
        n = int(np.sum(p == c))
        out[name] = None if n == 0 else float(np.sum((p == c) & (y == c)) / n)
    return out


def class_precision_given_contact(
    probabilities: NDArray[np.floating], labels: NDArray[np.integer], classes: tuple[str, ...]
) -> dict[str, float | None]:
    """Per material, the precision of the most probable material on the windows that hold contact.

    What :func:`detection.default_detector` reports: its contact events decide whether anything
    touches, and the rule reads the materials' probabilities given a collision (``p_c / (1 - p_0)``),
    so a "no collision" window read as a material outside a contact reports nothing. Windows whose
    true label is ``classes[0]`` ("no collision") are left out; None: a material never predicted.
    """
    p = np.asarray(probabilities, dtype=np.float64)
    y = np.asarray(labels)
    keep = y != 0
    pred = 1 + np.argmax(p[keep, 1:], axis=1)
    return {name: v for name, v in class_precision(pred, y[keep], classes).items() if name != classes[0]}


def train_fused(
    data: TrainingSet,
    *,
    training: TrainingSettings | None = None,
    decision: dict[str, Any] | None = None,
    events: dict[str, Any] | None = None,
    log: Callable[[str], None] | None = None,
) -> FusedModel:
    """Train the fused network on ``data`` (from :func:`build_fused_training_set`).

    The metadata records the dataset, labelling and settings (``data.provenance``), the training
    summary, the test split's per-class precision (of every window, and of the materials on the
    windows that hold contact: :func:`class_precision_given_contact`) and confusion, ``decision``
    (the threshold table :func:`detection.default_detector` uses with the model) and ``events``
    (its contact-event settings); both JSON-simple.

    Raises:
        ValueError: ``data`` holds no fused settings, or a split is empty.
    """
    fused = data.provenance.get("fused_settings")
    if not isinstance(fused, dict):
        raise ValueError("the training set holds no fused settings; make it with build_fused_training_set")
    settings = FusedSettings.from_dict(fused)
    x_tr, y_tr = data.part("train")
    x_va, y_va = data.part("val")
    if x_va.shape[0] == 0:
        x_va, y_va = x_tr, y_tr
    base = train_classifier(
        x_tr,
        y_tr,
        x_va,
        y_va,
        settings=settings.spectrum,
        training=training,
        classes=data.classes,
        log=log,
        n_features=settings.n_features,
    )
    model = FusedModel(settings=settings, classes=tuple(data.classes), net=base.net, metadata=dict(base.metadata))
    x_te, y_te = data.part("test")
    meta = model.metadata
    meta["dataset"] = data.provenance.get("dataset")
    meta["labelling"] = data.labelling
    meta["provenance"] = dict(data.provenance)
    meta["settings"] = settings.to_dict()
    if x_te.shape[0]:
        proba = model.predict_proba(x_te)
        pred = np.argmax(proba, axis=1)
        meta["test_precision"] = class_precision(pred, y_te, model.classes)
        meta["test_precision_given_contact"] = class_precision_given_contact(proba, y_te, model.classes)
        meta["test_accuracy"] = float(np.mean(pred == y_te))
        k = len(model.classes)
        meta["test_confusion"] = np.bincount(y_te * k + pred, minlength=k * k).reshape(k, k).tolist()
        meta["n_test"] = int(x_te.shape[0])
    if decision is not None:
        meta["decision"] = dict(decision)
    if events is not None:
        meta["events"] = dict(events)
    return model


# The fused network's training: the paper's Adam and early stopping, at a 10x higher learning rate
# and 4x larger batches than its spectrum model (a 1e-4 rate had not converged in 8 epochs on the
# small grid; at 1e-3 the validation loss bottoms out within 10), and patience counted in evaluations.
FUSED_TRAINING = TrainingSettings(learning_rate=1e-3, batch_size=1024, eval_every_batches=100, patience=20)


def train_fused_model(
    dataset: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    settings: FusedSettings | None = None,
    split: tuple[int, int, int] = (14, 3, 3),
    labelling: str = "onset",
    training: TrainingSettings | None = None,
    decision: dict[str, Any] | None = None,
    events: dict[str, Any] | None = None,
    cache: str | os.PathLike[str] | None = None,
    workers: int = 1,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Dataset -> labelled fused windows (cached in ``cache`` if given) -> trained model saved at ``out``.

    Returns:
        A JSON-simple summary: the output path, the windows per split, the test precision per
        class and its lowest value, the training summary and the seconds each stage took.
    """
    import time

    import torch

    from detection.fused import save_fused_model

    torch.set_num_threads(1)  # a 25-unit network: more threads only contend (8x slower on 2 shared cores)
    t0 = time.perf_counter()
    settings = settings or FusedSettings()
    data = None
    if cache is not None and Path(cache).is_file():
        data = TrainingSet.load(cache)
        want = {
            "dataset": str(Path(dataset).resolve()),
            "split": list(split),
            "labelling": labelling,
            "fused_settings": settings.to_dict(),
        }
        if any(data.provenance.get(k) != v for k, v in want.items()):
            data = None  # another dataset, split, labelling or settings: rebuild
    if data is None:
        data = build_fused_training_set(dataset, settings, split=split, labelling=labelling, workers=workers)
        if cache is not None:
            data.save(cache)
    t1 = time.perf_counter()
    model = train_fused(data, training=training or FUSED_TRAINING, decision=decision, events=events, log=log)
    path = save_fused_model(model, out)
    t2 = time.perf_counter()
    precision = model.metadata.get("test_precision", {})
    materials = {k: v for k, v in precision.items() if v is not None}
    given = {k: v for k, v in model.metadata.get("test_precision_given_contact", {}).items() if v is not None}
    return {
        "out": str(path),
        "windows": {s: int(np.sum(data.split == i)) for i, s in enumerate(SPLITS)},
        "test_precision": precision,
        "lowest_test_precision": min(materials.values()) if materials else None,
        "test_precision_given_contact": model.metadata.get("test_precision_given_contact"),
        "lowest_test_precision_given_contact": min(given.values()) if given else None,
        "test_accuracy": model.metadata.get("test_accuracy"),
        "decision": model.metadata.get("decision"),
        "events": model.metadata.get("events"),
        "training": model.metadata.get("training"),
        "seconds": {"label": round(t1 - t0, 1), "train": round(t2 - t1, 1)},
    }

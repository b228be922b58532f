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
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection.datasets import DatasetError, Experiment, ImpactDataset
from detection.features import window_ends
from detection.fused import FusedModel, FusedSettings, residual_features
from detection.gravity import GravityCompensation
from detection.labelling import label_by_contact, label_by_onset
from detection.model import CLASSES, TrainingSettings, train_classifier
from detection.observer import MomentumObserver, default_observer
from detection.training import SPLITS, TrainingSet, experiment_features, split_of
from envs.contract import COLLISION
from envs.validate import check_choice, check_int

__all__ = [
    "FUSED_LABELLINGS",
    "FUSED_TRAINING",
    "SHIPPED_DECISION",
    "SHIPPED_EVENTS",
    "build_fused_training_set",
    "class_precision",
    "class_precision_given_contact",
    "deployed_summary",
    "deployed_test_precision",
    "experiment_fused_features",
    "experiment_labelled_steps",
    "experiment_residual",
    "stream_experiment",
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
#   With the gears' kinematic error of docs/physics.md section 7.3 the free-motion residual reaches
#   2.2 Nm on joint 2 and 1.3 Nm on joint 4 (validation free runs), and no start holds both the
#   free runs and foam's delay (docs/contact_detection.md, "The mesh error ...").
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
# * The contact's end (ContactEventSettings.ring_period_s 0.08 s, min_gap_s 0.2 s, their defaults; the
#   shipped model saves only the start, so it takes them) was chosen on the validation split's
#   labelled windows (deployed_test_precision(part="val")): the residual's mean over the arm's 12 Hz
#   ringing ends a contact 0.08 s (median) after its force, where the raw residual took 0.30 s
#   (up to 0.82 s); docs/contact_detection.md, "The contact's end". Measured on the earlier grid (the
#   first version's joint readings, which showed the observer the ringing); kept on the regenerated one,
#   where the link side's readings take most of the ringing out and the 0.2 s gap still lifts "no
#   collision" (0.895 with the raw rule, 0.939 with it).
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


def _chosen_windows(
    exp: Experiment, ends: NDArray[np.int64], settings: FusedSettings, *, seed: int, labelling: str, free_windows: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``(indices, labels)``: the labelled windows of one experiment (indices into its windows ``ends``).

    The draw depends on ``seed``, the experiment's grid index and the window ends only, so the
    same windows are chosen with or without their features (:func:`experiment_labelled_steps`).
    """
    info = exp.info
    rng = np.random.default_rng([seed, info.index])
    if info.collision:
        contact = np.asarray(exp["contact_force_n"]) > 0.0
        by = label_by_onset if labelling == "onset" else label_by_contact
        chosen = by(ends, contact, window_samples=settings.spectrum.window_samples, rng=rng)
        idx, labels = chosen.labels(info.label)
        return idx, np.array([CLASSES.index(c) for c in labels], dtype=np.int64)
    idx = np.sort(rng.choice(ends.size, size=min(free_windows, ends.size), replace=False))
    return idx, np.zeros(idx.size, dtype=np.int64)


def experiment_labelled_steps(
    exp: Experiment, settings: FusedSettings, *, seed: int = 0, labelling: str = "onset", free_windows: int = 400
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``(steps, labels)``: the joint step at which each labelled window of ``exp`` ends, and its class index.

    The same windows and labels :func:`build_fused_training_set` gives the experiment (same
    ``seed``, ``labelling`` and ``free_windows``), found without computing any feature: window
    ``w`` ends with IMU row ``ends[w]``, delivered with joint row ``ends[w] // samples_per_step``.
    """
    check_choice("labelling", labelling, FUSED_LABELLINGS)
    ends = window_ends(len(exp["imu_acc"]), settings.spectrum)
    idx, y = _chosen_windows(exp, ends, settings, seed=seed, labelling=labelling, free_windows=free_windows)
    return ends[idx] // exp.samples_per_step, y


_STATE: dict[str, Any] = {}


def _map_tasks(
    fn: Callable[[Any], dict[str, Any]], tasks: list[Any], workers: int, progress: Callable[[int, int], None] | None
) -> list[dict[str, Any]]:
    """``fn`` over ``tasks``, in order: in this process (``workers`` <= 1) or in a process pool.

    In this process the per-process state is dropped afterwards: the open dataset is closed, and the
    cached detector forgotten, so that a model retrained to the same path is loaded afresh.
    """
    results: list[dict[str, Any]] = []
    if workers <= 1:
        for i, task in enumerate(tasks):
            results.append(fn(task))
            if progress:
                progress(i + 1, len(tasks))
        if _STATE.get("dataset") is not None:
            _STATE.pop("dataset").close()
        for key in ("path", "deploy_key", "detector"):
            _STATE.pop(key, None)
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for i, res in enumerate(pool.map(fn, tasks, chunksize=2)):
                results.append(res)
                if progress:
                    progress(i + 1, len(tasks))
    return results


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
    idx, y = _chosen_windows(exp, ends, settings, seed=seed, labelling=labelling, free_windows=free_windows)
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
    results = _map_tasks(_label_one, tasks, workers, progress)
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


def stream_experiment(detector: Any, exp: Experiment) -> list[Any]:
    """A streaming detector's report after every joint row of a recorded experiment (reset first).

    Fed as :class:`detection.DetectionWrapper` feeds a live episode: the reset's reading is row 0,
    then one control step per joint row with the IMU block delivered with it (``imu_acc`` rows
    ``k * samples_per_step`` to ``(k + 1) * samples_per_step - 1``) and the step's time.
    """
    k = exp.samples_per_step
    acc = np.ascontiguousarray(exp["imu_acc"], dtype=np.float64)
    q, dq, tau = (np.ascontiguousarray(exp[s], dtype=np.float64) for s in ("joint_pos", "joint_vel", "joint_torque"))
    times = exp.time_s("joint_pos")
    detector.reset()
    out = []
    for i in range(q.shape[0]):
        obs = {"imu_acc": acc[k * i : k * i + k], "joint_pos": q[i], "joint_vel": dq[i], "joint_torque": tau[i]}
        out.append(detector.update(obs, {"time_s": float(times[i])}))
    return out


def _deploy_one(args: tuple[str, str, str, Any, Any, int, str, int]) -> dict[str, Any]:
    path, name, model, decision, events, seed, labelling, free_windows = args
    from detection.contact import default_detector
    from detection.fused import load_fused_model

    key = (model, decision, events)
    if _STATE.get("deploy_key") != key:
        robot = load_fused_model(model).settings.robot
        _STATE.update(deploy_key=key, detector=default_detector(robot, model=model, decision=decision, events=events))
    det = _STATE["detector"]
    if _STATE.get("path") != path:
        if _STATE.get("dataset") is not None:
            _STATE["dataset"].close()
        _STATE.update(path=path, dataset=ImpactDataset(path))
    exp = _STATE["dataset"].load(name)
    steps, y = experiment_labelled_steps(
        exp, det.classifier.settings, seed=seed, labelling=labelling, free_windows=free_windows
    )
    reports = stream_experiment(det, exp)
    classes = tuple(det.classifier.classes)
    code = {c: i for i, c in enumerate(classes)}
    unknown = len(classes)  # the "collision" (unknown) report, and any label that is no class
    reported = np.array([0 if reports[s] is None else code.get(reports[s].label, unknown) for s in steps], np.int64)
    return {
        "name": name,
        "labels": y,
        "reported": reported,
        "free_run_reports": None if exp.info.collision else int(sum(r is not None for r in reports)),
    }


def deployed_test_precision(
    dataset: str | os.PathLike[str],
    model: str | os.PathLike[str],
    *,
    decision: Any = None,
    events: Any = None,
    names: Sequence[str] | None = None,
    part: str = "test",
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Per-class precision of :func:`detection.default_detector` as deployed, on the test split's windows.

    Every test experiment of ``dataset`` (the repetitions the model's split holds out) is streamed
    through ``default_detector(model=model)`` step by step (:func:`stream_experiment`), and at the
    step where each labelled test window ends (the same windows and labels as the model's test
    split: its saved seed, split, labelling and ``free_windows``; :func:`experiment_labelled_steps`)
    what the detector reports is compared with the window's label: no report reads as "no
    collision", a material as that material, the unknown "collision" as a column of its own (it is
    never a window's label, so it counts against recall, not against any class's precision).

    Args:
        dataset: the model's training dataset (HDF5).
        model: the fused model file.
        decision: a :class:`detection.decision.DecisionSettings` instead of the model's.
        events: a :class:`detection.events.ContactEventSettings` instead of the model's.
        names: only these of the test experiments (default all).
        part: the split scored: "test" (the figure), or "val" (to choose a setting on).
        workers: processes.
        progress: called with (done, total) after each experiment.

    Returns:
        JSON-simple: ``precision`` and ``recall`` per class (None: never reported / never the
        label), ``lowest_precision``, ``confusion`` (rows: true classes; columns: the classes, then
        "collision"), ``unknown_reports`` per true class, ``free_run_reports`` (steps with a report
        in the collision-free test runs), ``n_windows``, ``n_experiments`` and what was scored.

    Raises:
        DatasetError: no experiment of ``part`` in ``dataset``.
        ValueError: a ``part`` that is no split.
    """
    import time

    check_choice("part", part, SPLITS)
    from detection.fused import load_fused_model

    t0 = time.perf_counter()
    model_path = str(Path(model).resolve())
    loaded = load_fused_model(model_path)
    prov = loaded.metadata.get("provenance") or {}
    split = tuple(int(n) for n in prov.get("split", (14, 3, 3)))
    seed = int(prov.get("seed", 0))
    labelling = str(prov.get("labelling", loaded.metadata.get("labelling", "onset")))
    free_windows = int(prov.get("free_windows", 400))
    path = str(Path(dataset).resolve())
    with ImpactDataset(path) as ds:
        pool_names = list(names) if names is not None else list(ds.names)
        test = [
            n
            for n in pool_names
            if split_of(ds.info(n).repetition, repetitions=sum(split), train=split[0], val=split[1]) == part
        ]
    if not test:
        raise DatasetError(f"{path}: no experiment of the {part} split (split {list(split)})")
    tasks = [(path, n, model_path, decision, events, seed, labelling, free_windows) for n in test]
    results = _map_tasks(_deploy_one, tasks, workers, progress)
    classes = tuple(loaded.classes)
    y = np.concatenate([r["labels"] for r in results])
    p = np.concatenate([r["reported"] for r in results])
    k = len(classes)
    confusion = np.bincount(y * (k + 1) + p, minlength=k * (k + 1)).reshape(k, k + 1)
    precision = class_precision(p, y, classes)
    recall = {c: None if not np.any(y == i) else float(np.mean(p[y == i] == i)) for i, c in enumerate(classes)}
    given = [v for v in precision.values() if v is not None]
    return {
        "precision": precision,
        "lowest_precision": min(given) if given else None,
        "recall": recall,
        "confusion": confusion.tolist(),
        "confusion_columns": [*classes, COLLISION],
        "unknown_reports": {c: int(confusion[i, k]) for i, c in enumerate(classes)},
        "free_run_reports": int(sum(r["free_run_reports"] or 0 for r in results)),
        "n_windows": int(y.size),
        "n_experiments": len(results),
        "dataset": path,
        "model": model_path,
        "windows": {
            "part": part,
            "split": list(split),
            "seed": seed,
            "labelling": labelling,
            "free_windows": free_windows,
        },
        "decision": None if decision is None else decision.to_dict(),
        "events": None if events is None else asdict(events),
        "seconds": round(time.perf_counter() - t0, 1),
    }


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
    deployed: bool = True,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Dataset -> labelled fused windows (cached in ``cache`` if given) -> trained model saved at ``out``.

    With ``deployed`` the saved model is then streamed as :func:`detection.default_detector` over
    the test experiments (:func:`deployed_test_precision`) and the result is saved in its
    metadata (``deployed_test_precision``) too.

    Returns:
        A JSON-simple summary: the output path, the windows per split, the bare network's test
        precision per class over the labelled windows (``test_precision``, each window's most
        probable class; and ``test_precision_given_contact``) with their lowest values, the
        deployed detector's (``deployed_test_precision``, what it reports at each of the same
        windows; with ``deployed``), the training summary and the seconds each stage took.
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
    if deployed:
        model.metadata["deployed_test_precision"] = deployed_test_precision(dataset, path, workers=workers)
        path = save_fused_model(model, out)
    t3 = time.perf_counter()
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
        **deployed_summary(model.metadata.get("deployed_test_precision")),
        "decision": model.metadata.get("decision"),
        "events": model.metadata.get("events"),
        "training": model.metadata.get("training"),
        "seconds": {"label": round(t1 - t0, 1), "train": round(t2 - t1, 1), "deployed": round(t3 - t2, 1)},
    }


def deployed_summary(deployed: dict[str, Any] | None) -> dict[str, Any]:
    """The JSON keys of the deployed detector's test figures (none without them)."""
    if not deployed:
        return {}
    return {
        "deployed_test_precision": deployed["precision"],
        "lowest_deployed_test_precision": deployed["lowest_precision"],
        "deployed_test_recall": deployed["recall"],
        "deployed_unknown_reports": deployed["unknown_reports"],
        "deployed_test_windows": deployed["n_windows"],
    }

"""Evaluating the spectrum material classifier as the IMU paper does (Sec. V, Figs. 7-12).

Offline, on labelled windows (:class:`detection.training.TrainingSet`): per-class precision per
split (Fig. 8) and the confusion matrix (Fig. 7), :func:`split_scores`. Online, with the streaming
detector on ImpactProtocol episodes that were not in training (Figs. 11-12), :func:`live_suite`:
impacts along another axis (the path heading along the base y axis, 30 deg to the surface, the
location shifted 80 mm in y), and speeds from 0.05 to 0.45 m/s. Each episode (:func:`live_run`) is
scored by its first detection after the contact onset, the delay to the first correct class, and
detections before the onset (false alarms).

``scripts.evaluate_spectrum`` prints these figures; the benchmark times :func:`live_run`'s delays.
Importing this module loads no PyBullet; the episodes need it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

import envs  # registers the ids; envs.ProtocolController is loaded on first use
from detection.gravity import GravityCompensation, magnitude
from detection.model import SpectrumModel
from detection.spectrum import SpectrumDetector
from detection.training import SPLITS, TrainingSet
from envs.contract import MATERIAL_NAMES

__all__ = [
    "EXTRAPOLATION_SPEEDS_MPS",
    "OTHER_AXIS",
    "LiveRun",
    "confusion",
    "live_run",
    "live_suite",
    "precisions",
    "split_scores",
    "summarize_runs",
]

EXTRAPOLATION_SPEEDS_MPS = (0.05, 0.1, 0.2, 0.3, 0.45)  # Fig. 12: below and up to ~2x the training range
OTHER_AXIS = {"azimuth_deg": 90.0, "direction_deg": 30.0, "location_offset_m": (0.0, 0.08, 0.0), "speed_mps": 0.2}


def confusion(y_true: NDArray[np.int64], y_pred: NDArray[np.int64], n_classes: int) -> NDArray[np.int64]:
    """Counts, rows the true class and columns the predicted one."""
    m = np.zeros((n_classes, n_classes), dtype=np.int64)
    np.add.at(m, (y_true, y_pred), 1)
    return m


def precisions(matrix: np.ndarray, classes: Sequence[str]) -> dict[str, float | None]:
    """Precision of each class (None for a class never predicted)."""
    predicted = matrix.sum(axis=0)
    return {c: (float(matrix[i, i] / predicted[i]) if predicted[i] else None) for i, c in enumerate(classes)}


@dataclass(frozen=True)
class LiveRun:
    """One streaming episode: what the detector said, and when.

    Attributes:
        material: the true material.
        scenario: the reset options.
        onset_s: first contact, s (inf: none).
        first_label: the first class detected after the onset (None: nothing).
        first_correct_s: time of the first correct class, s (inf: never).
        false_alarm: a material detected before the onset.
        times_s: time of each step, s.
        labels: the detected label at each step ("" for none).
        samples: the gravity-compensated IMU magnitude at 10 kHz, m/s^2 (for the timeline figures).
    """

    material: str
    scenario: dict[str, Any]
    onset_s: float
    first_label: str | None
    first_correct_s: float
    false_alarm: bool
    times_s: np.ndarray
    labels: list[str]
    samples: np.ndarray

    @property
    def delay_ms(self) -> float:
        """Onset to the first correct class, ms (inf: never correct)."""
        return (self.first_correct_s - self.onset_s) * 1e3 if math.isfinite(self.first_correct_s) else math.inf


_COMPENSATION: dict[str, GravityCompensation] = {}


def live_run(env: gym.Env, detector: Any, options: dict[str, Any], *, seed: int) -> LiveRun:
    """Run one protocol episode of ``env`` (an ImpactProtocol-v0) under its scripted controller with the
    streaming ``detector``, reset with ``seed`` and ``options``."""
    settings = getattr(detector, "settings", None)
    robot = settings.robot if settings is not None else detector.robot  # a SpectrumDetector, or a ContactDetector
    gc = (
        _COMPENSATION.setdefault(robot, GravityCompensation(robot))
        if robot not in _COMPENSATION
        else _COMPENSATION[robot]
    )
    obs, info = env.reset(seed=seed, options=options)
    ctl = envs.ProtocolController(env.unwrapped)  # imported here: the controller's module loads PyBullet
    detector.reset()
    times, labels, mags = [], [], []
    onset = math.inf
    first_label, first_correct, false_alarm = None, math.inf, False
    material = info["material"]
    done = False
    while True:
        det = detector.update(obs, info)
        t = info["time_s"]
        onset = info["onset_time_s"]
        label = det.label if det is not None else ""
        times.append(t)
        labels.append(label)
        mags.append(magnitude(gc.compensate(obs["imu_acc"], obs["joint_pos"])))
        if det is not None:
            if t < onset or det.time_s < onset:  # decided before the contact (and perhaps still held)
                false_alarm = True
            else:
                if first_label is None:
                    first_label = label
                if label == material and not math.isfinite(first_correct):
                    first_correct = t
        if done:
            break
        obs, _, term, trunc, info = env.step(ctl.act(obs, info))
        done = term or trunc
    return LiveRun(
        material=material,
        scenario=dict(options),
        onset_s=float(onset),
        first_label=first_label,
        first_correct_s=float(first_correct),
        false_alarm=false_alarm,
        times_s=np.array(times),
        labels=labels,
        samples=np.concatenate(mags),
    )


def summarize_runs(runs: Iterable[LiveRun]) -> dict[str, Any]:
    """First-detection accuracy, detection rate, median delay and false alarms of streaming runs.

    ``first_detection_correct``, ``detected`` and ``median_delay_ms`` are over the runs with a
    contact (None without one); ``false_alarm_rate`` over all runs; ``first_labels`` in run order.
    """
    runs = list(runs)
    hit = [r for r in runs if math.isfinite(r.onset_s)]
    correct = [r for r in hit if r.first_label == r.material]
    delays = [r.delay_ms for r in hit if math.isfinite(r.delay_ms)]
    return {
        "episodes": len(runs),
        "first_detection_correct": len(correct) / len(hit) if hit else None,
        "detected": sum(r.first_label is not None for r in hit) / len(hit) if hit else None,
        "median_delay_ms": float(np.median(delays)) if delays else None,
        "false_alarm_rate": sum(r.false_alarm for r in runs) / len(runs) if runs else None,
        "first_labels": [r.first_label for r in runs],
    }


def live_suite(
    detector: SpectrumDetector, reps: int, seed: int, materials: Sequence[str] = MATERIAL_NAMES
) -> tuple[dict[str, Any], list[LiveRun]]:
    """The extrapolation runs of Figs. 11-12, summarised, and every run (for the timeline figures).

    ``reps`` episodes per material along the other axis (:data:`OTHER_AXIS`) and per material and
    speed of :data:`EXTRAPOLATION_SPEEDS_MPS` (C2, 90 deg); seeds from ``seed``.
    """
    out: dict[str, Any] = {"other_axis": {}, "speeds": {}}
    runs: list[LiveRun] = []
    with gym.make("ImpactGym/ImpactProtocol-v0") as env:
        detector.check_env(env)
        for i, mat in enumerate(materials):
            axis = [
                live_run(env, detector, {"material": mat, "location": "C2", **OTHER_AXIS}, seed=seed + 1000 * i + r)
                for r in range(reps)
            ]
            out["other_axis"][mat] = summarize_runs(axis)
            runs += axis
        for speed in EXTRAPOLATION_SPEEDS_MPS:
            per = []
            for i, mat in enumerate(materials):
                opts = {"material": mat, "location": "C2", "direction_deg": 90.0, "speed_mps": speed}
                per += [live_run(env, detector, opts, seed=seed + 7 + 1000 * i + r) for r in range(reps)]
            summary = summarize_runs(per)
            summary["per_material"] = {m: summarize_runs([r for r in per if r.material == m]) for m in materials}
            out["speeds"][f"{speed:.2f}"] = summary
            runs += per
    out["other_axis"]["all"] = summarize_runs([r for r in runs if r.scenario.get("azimuth_deg") == 90.0])
    return out, runs


def split_scores(
    model: SpectrumModel, data: TrainingSet
) -> tuple[dict[str, dict[str, float | None]], dict[str, NDArray[np.int64]]]:
    """Per-class precision (Fig. 8) and the confusion matrix (Fig. 7) of ``model`` on each split of ``data``.

    Returns:
        ``(precision, confusion)``: split name to {class: precision or None}, and split name to its
        (classes, classes) count matrix, rows the true class. A split without windows has None
        precisions and a zero matrix.
    """
    classes = model.classes
    per_split, matrices = {}, {}
    for split in SPLITS:
        x, y = data.part(split)
        if not len(y):
            per_split[split] = dict.fromkeys(classes)
            matrices[split] = np.zeros((len(classes), len(classes)), dtype=np.int64)
            continue
        m = confusion(y, model.predict(x), len(classes))
        matrices[split] = m
        per_split[split] = precisions(m, classes)
    return per_split, matrices

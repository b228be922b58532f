"""Scoring the spectrum classifier (detection.evaluation) on made-up labels and runs whose figures are known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from detection.evaluation import LiveRun, confusion, precisions, split_scores, summarize_runs
from detection.features import SpectrumSettings
from detection.training import TrainingSet


def test_confusion_counts_true_rows_and_predicted_columns() -> None:
    m = confusion(np.array([0, 0, 1, 2, 2, 2]), np.array([0, 1, 1, 2, 2, 0]), 3)
    assert m.tolist() == [[1, 1, 0], [0, 1, 0], [1, 0, 2]]
    p = precisions(m, ("a", "b", "c"))
    assert p == {"a": 0.5, "b": 0.5, "c": 1.0}
    assert precisions(np.array([[2, 0], [1, 0]]), ("a", "b")) == {"a": 2 / 3, "b": None}  # "b" never predicted


def _run(material: str, onset_s: float, first_label: str | None, first_correct_s: float, false_alarm: bool) -> LiveRun:
    return LiveRun(
        material=material,
        scenario={"material": material},
        onset_s=onset_s,
        first_label=first_label,
        first_correct_s=first_correct_s,
        false_alarm=false_alarm,
        times_s=np.zeros(0),
        labels=[],
        samples=np.zeros(0),
    )


def test_streaming_runs_are_scored_by_first_detection_delay_and_false_alarms() -> None:
    runs = [
        _run("wood", 0.5, "wood", 0.53, False),  # right at once, 30 ms
        _run("wood", 0.5, "metal", 0.60, False),  # wrong first, right after 100 ms
        _run("foam", 0.5, None, math.inf, True),  # never detected, a false alarm before the onset
        _run("none", math.inf, None, math.inf, False),  # no contact: counts only for false alarms
    ]
    assert runs[0].delay_ms == pytest.approx(30.0) and runs[2].delay_ms == math.inf
    s = summarize_runs(runs)
    assert s["episodes"] == 4 and s["first_detection_correct"] == pytest.approx(1 / 3)
    assert s["detected"] == pytest.approx(2 / 3) and s["median_delay_ms"] == pytest.approx(65.0)
    assert s["false_alarm_rate"] == 0.25 and s["first_labels"] == ["wood", "metal", None, None]
    assert summarize_runs([runs[-1]])["first_detection_correct"] is None


class _Fixed:
    """A stand-in model that predicts feature column 0 as the class index."""

    classes = ("no_collision", "foam", "metal")

    def predict(self, x: np.ndarray) -> np.ndarray:
        return x[:, 0].astype(np.int64)


def test_split_scores_per_split_and_an_empty_split() -> None:
    labels = np.array([0, 1, 2, 2, 1, 0])
    predicted = np.array([0, 1, 1, 2, 1, 0])
    data = TrainingSet(
        features=predicted[:, None].astype(np.float32),
        labels=labels,
        split=np.array([0, 0, 0, 0, 2, 2], dtype=np.int8),  # no validation windows
        experiment=np.zeros(6, dtype=np.int64),
        time_s=np.zeros(6),
        experiments=("e",),
        classes=_Fixed.classes,
        settings=SpectrumSettings(),
    )
    per_split, matrices = split_scores(_Fixed(), data)
    assert matrices["train"].tolist() == [[1, 0, 0], [0, 1, 0], [0, 1, 1]]
    assert per_split["train"] == {"no_collision": 1.0, "foam": 0.5, "metal": 1.0}
    assert per_split["val"] == dict.fromkeys(_Fixed.classes) and not matrices["val"].any()
    assert matrices["test"].tolist() == [[1, 0, 0], [0, 1, 0], [0, 0, 0]]
    assert per_split["test"] == {"no_collision": 1.0, "foam": 1.0, "metal": None}

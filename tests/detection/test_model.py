"""The classifier: a tiny training run, saving with the feature settings, and safe loading."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from detection.features import SpectrumSettings
from detection.model import (
    CLASSES,
    ModelError,
    SpectrumModel,
    SpectrumNet,
    TrainingSettings,
    load_model,
    save_model,
    train_classifier,
)

S = SpectrumSettings()


SMALL = SpectrumSettings(max_freq_hz=40.0)  # 17 bins: few noise-only inputs for a small training set


def _blobs(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Class c has a spectral line in bin 5 c + 3 on a noise floor (amplitudes of very different size)."""
    y = rng.integers(0, 3, size=n)
    x = np.abs(rng.normal(scale=0.01, size=(n, SMALL.n_bins)))
    x[np.arange(n), 5 * y + 3] += rng.uniform(1.0, 10.0, size=n)
    return x.astype(np.float32), y


def test_paper_architecture_and_size():
    net = SpectrumNet(512)
    n = sum(p.numel() for p in net.parameters())
    assert n == 512 * 25 + 25 + 25 * 9 + 9  # "approximately 13000 trainable weights" (Sec. III-C)
    assert isinstance(net.hidden, torch.nn.Linear) and net.out.out_features == len(CLASSES) == 9


def test_tiny_training_learns_separable_classes_and_stops_early():
    rng = np.random.default_rng(0)
    xt, yt = _blobs(rng, 1500)
    xv, yv = _blobs(rng, 600)
    training = TrainingSettings(learning_rate=3e-2, batch_size=32, eval_every_batches=20, patience=4, max_epochs=20)
    model = train_classifier(xt, yt, xv, yv, settings=SMALL, training=training)
    assert np.mean(model.predict(xv) == yv) > 0.98
    meta = model.metadata["training"]
    assert meta["n_train"] == 1500 and meta["best_val_loss"] < 0.2
    # The folded weights reproduce the network on raw features.
    w1, b1, w2, b2 = model.folded_weights()
    h = xv[:50].astype(np.float64) @ w1.T + b1
    logits = np.logaddexp(0.0, h) @ w2.T + b2
    np.testing.assert_array_equal(np.argmax(logits, axis=1), model.predict(xv[:50]))


def test_class_weights_trade_a_rare_class_s_recall_for_its_precision():
    """Two overlapping classes, one 20 times rarer: weighting the loss by inverse frequency predicts the
    rare one more often (higher recall, lower precision) than the paper's plain cross-entropy."""
    rng = np.random.default_rng(4)

    def overlapping(n: int) -> tuple[np.ndarray, np.ndarray]:
        y = (rng.random(n) < 0.05).astype(np.int64)
        x = np.abs(rng.normal(scale=0.01, size=(n, SMALL.n_bins)))
        x[:, 3] += rng.normal(loc=1.0 + 1.0 * y, scale=0.6, size=n).clip(0.0)
        return x.astype(np.float32), y

    xt, yt = overlapping(4000)
    xv, yv = overlapping(2000)
    predicted = {}
    for weighted in (True, False):
        training = TrainingSettings(
            learning_rate=3e-2, batch_size=64, eval_every_batches=20, patience=5, max_epochs=10, class_weights=weighted
        )
        predicted[weighted] = train_classifier(xt, yt, xv, yv, settings=SMALL, training=training).predict(xv)
    assert np.count_nonzero(predicted[True] == 1) > 2 * np.count_nonzero(predicted[False] == 1)

    def precision(p: np.ndarray) -> float:
        return float(np.mean(yv[p == 1] == 1)) if np.any(p == 1) else 1.0

    assert precision(predicted[False]) > precision(predicted[True])


def test_save_load_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    model = SpectrumModel(settings=S, classes=CLASSES, net=SpectrumNet(S.n_bins), metadata={"note": "x", "n": [1, 2]})
    path = save_model(model, tmp_path / "m.pt")
    loaded = load_model(path)
    x = rng.random((20, S.n_bins)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict_proba(x), model.predict_proba(x))
    assert loaded.settings == S and loaded.classes == CLASSES and loaded.metadata == {"note": "x", "n": [1, 2]}


class _Evil:
    def __reduce__(self):
        return (print, ("pickle code ran",))


def test_loading_never_unpickles_objects(tmp_path, capsys):
    path = tmp_path / "evil.pt"
    torch.save({"format": "impactgym-spectrum-model", "payload": _Evil()}, path)
    with pytest.raises(ModelError, match="weights-only"):
        load_model(path)
    assert "pickle code ran" not in capsys.readouterr().out
    raw = tmp_path / "raw.pt"
    raw.write_bytes(pickle.dumps(_Evil()))
    with pytest.raises(ModelError):
        load_model(raw)
    assert "pickle code ran" not in capsys.readouterr().out


@pytest.mark.parametrize(
    ("payload", "match"),
    [
        ({"format": "something-else"}, "not an impactgym spectrum model"),
        ({"format": "impactgym-spectrum-model", "format_version": 99}, "format version 99"),
        (
            {"format": "impactgym-spectrum-model", "format_version": 1, "settings": {"bogus": 1}, "classes": []},
            "inconsistent",
        ),
    ],
)
def test_bad_model_files_are_refused_clearly(tmp_path, payload, match):
    path = tmp_path / "bad.pt"
    torch.save(payload, path)
    with pytest.raises(ModelError, match=match):
        load_model(path)


def test_corrupt_and_missing_files(tmp_path):
    good = save_model(SpectrumModel(settings=S, classes=CLASSES, net=SpectrumNet(S.n_bins)), tmp_path / "m.pt")
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good.read_bytes()[:200])
    with pytest.raises(ModelError, match="not a loadable"):
        load_model(cut)
    with pytest.raises(ModelError, match="no model file"):
        load_model(tmp_path / "absent.pt")


def test_bad_training_inputs_are_refused():
    x = np.zeros((10, S.n_bins), dtype=np.float32)
    with pytest.raises(ValueError, match="labels must be class indices"):
        train_classifier(x, np.full(10, 12), x, np.zeros(10, dtype=np.int64), settings=S)
    with pytest.raises(ValueError, match="train split"):
        train_classifier(x[:, :5], np.zeros(10, dtype=np.int64), x, np.zeros(10, dtype=np.int64), settings=S)
    with pytest.raises(ValueError, match="learning_rate"):
        TrainingSettings(learning_rate=0.0)

"""The IMU paper's classifier (Sec. III-C): one hidden layer of 25 softplus units, softmax over 9 classes.

Training follows Sec. III-C.1: Adam (beta 0.9 / 0.999, learning rate 1e-4) on minibatches of the
training windows, with the validation loss as early-stopping metric (stop after ``patience``
evaluations without improvement, keep the best weights).

The inputs are standardised by the training set's per-feature mean and spread before the first
layer. That is an affine map the first layer could absorb (it is folded in when the model is
exported for the streaming detector), so the network is still the paper's 2-layer MLP; it only
makes the fixed learning rate work on amplitudes that span four decades.

Models are saved as one ``torch.save`` file of tensors, strings and numbers (no pickled objects),
loaded with ``torch.load(weights_only=True)``; see :func:`save_model` and :func:`load_model`.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from detection.features import SpectrumSettings
from envs.contract import CLASSES  # "no collision", then the materials of Tab. I, in Fig. 7's order
from envs.validate import check_int, check_positive

__all__ = [
    "CLASSES",
    "MODEL_FORMAT",
    "ModelError",
    "SpectrumModel",
    "SpectrumNet",
    "TrainingSettings",
    "load_model",
    "save_model",
    "train_classifier",
]

MODEL_FORMAT = "impactgym-spectrum-model"
MODEL_FORMAT_VERSION = 1


class ModelError(Exception):
    """A model file that is not a readable spectrum model, or one that does not fit its use."""


class SpectrumNet(nn.Module):
    """``n_features -> 25 softplus -> n_classes`` logits (softmax applied by the loss or the caller)."""

    def __init__(self, n_features: int, n_classes: int = len(CLASSES), hidden: int = 25) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(n_features))
        self.register_buffer("scale", torch.ones(n_features))
        self.hidden = nn.Linear(n_features, hidden)
        self.out = nn.Linear(hidden, n_classes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(nn.functional.softplus(self.hidden((x - self.mean) / self.scale)))


@dataclass(frozen=True, kw_only=True)
class TrainingSettings:
    """Sec. III-C.1's protocol, plus the knobs the paper leaves open.

    Attributes:
        learning_rate: Adam's initial learning rate (1e-4).
        betas: Adam's betas (0.9, 0.999).
        batch_size: minibatch size (not given in the paper).
        eval_every_batches: minibatches between validation evaluations (one early-stopping step).
        patience: evaluations without a better validation loss before stopping (200).
        max_epochs: hard cap on passes over the training set.
        hidden: hidden units (25).
        seed: torch and shuffling seed.
        max_seconds: wall-clock cap on training (None: none).
        class_weights: balance the classes by weighting the loss with their inverse frequency (an
            addition); False trains with the paper's plain cross-entropy, under which a window that
            looks like no class in particular goes to the frequent "no collision".
    """

    learning_rate: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    batch_size: int = 256
    eval_every_batches: int = 200
    patience: int = 200
    max_epochs: int = 200
    hidden: int = 25
    seed: int = 0
    max_seconds: float | None = None
    class_weights: bool = True

    def __post_init__(self) -> None:
        check_positive("learning_rate", self.learning_rate)
        for name in ("batch_size", "eval_every_batches", "patience", "max_epochs", "hidden"):
            check_int(name, getattr(self, name), lo=1)


@dataclass
class SpectrumModel:
    """A trained classifier with the settings it needs: what is saved, loaded and shipped.

    Attributes:
        settings: the feature settings the model was trained on.
        classes: class names in output order.
        net: the network.
        metadata: provenance (dataset, training figures), JSON-simple.
    """

    settings: SpectrumSettings
    classes: tuple[str, ...]
    net: SpectrumNet
    metadata: dict[str, Any] = field(default_factory=dict)

    def predict_proba(self, features: NDArray[np.floating], *, batch: int = 65536) -> NDArray[np.float32]:
        """Class probabilities of (W, F) feature rows."""
        x = np.asarray(features, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != self.settings.n_bins:
            raise ValueError(f"features must be (W, {self.settings.n_bins}), got shape {x.shape}")
        out = np.empty((x.shape[0], len(self.classes)), dtype=np.float32)
        self.net.eval()
        with torch.no_grad():
            for a in range(0, x.shape[0], batch):
                out[a : a + batch] = torch.softmax(self.net(torch.from_numpy(x[a : a + batch])), dim=1).numpy()
        return out

    def predict(self, features: NDArray[np.floating]) -> NDArray[np.int64]:
        """Class index of each feature row."""
        return np.argmax(self.predict_proba(features), axis=1)

    def folded_weights(self) -> tuple[NDArray[np.float64], ...]:
        """``(W1, b1, W2, b2)`` in float64 with the input standardisation folded into layer 1.

        ``logits = W2 softplus(W1 x + b1) + b2`` for raw features ``x``.
        """
        net = self.net
        mean = net.mean.detach().double().numpy()
        scale = net.scale.detach().double().numpy()
        w1 = net.hidden.weight.detach().double().numpy() / scale[None, :]
        b1 = net.hidden.bias.detach().double().numpy() - w1 @ mean
        return (
            np.ascontiguousarray(w1),
            b1,
            np.ascontiguousarray(net.out.weight.detach().double().numpy()),
            net.out.bias.detach().double().numpy(),
        )


def train_classifier(
    x_train: NDArray[np.floating],
    y_train: NDArray[np.integer],
    x_val: NDArray[np.floating],
    y_val: NDArray[np.integer],
    *,
    settings: SpectrumSettings,
    training: TrainingSettings | None = None,
    classes: tuple[str, ...] = CLASSES,
    log: Any = None,
    n_features: int | None = None,
) -> SpectrumModel:
    """Train the classifier with early stopping on the validation loss.

    Args:
        x_train, y_train: (N, F) features and (N,) class indices into ``classes``.
        x_val, y_val: the validation split.
        settings: the feature settings (stored with the model).
        training: the protocol (default: the paper's).
        classes: class names.
        log: callable taking a progress string, or None.
        n_features: inputs per row when they are not the spectrum's bins alone (the fused
            classifier's, :mod:`detection.fused`); None: ``settings.n_bins``.

    Returns:
        The model with the best validation loss; ``metadata["training"]`` holds the curve's summary.
    """
    tr = training or TrainingSettings()
    nf = settings.n_bins if n_features is None else check_int("n_features", n_features, lo=1)
    for name, x, y in (("train", x_train, y_train), ("val", x_val, y_val)):
        if x.ndim != 2 or x.shape[1] != nf or y.shape != (x.shape[0],) or x.shape[0] == 0:
            raise ValueError(f"{name} split: features {x.shape} must be (N>0, {nf}) with labels (N,)")
        if y.min() < 0 or y.max() >= len(classes):
            raise ValueError(f"{name} labels must be class indices in [0, {len(classes)}), got [{y.min()}, {y.max()}]")
    torch.manual_seed(tr.seed)
    rng = np.random.default_rng(tr.seed)
    xt = torch.from_numpy(np.asarray(x_train, dtype=np.float32))
    yt = torch.from_numpy(np.asarray(y_train, dtype=np.int64))
    xv = torch.from_numpy(np.asarray(x_val, dtype=np.float32))
    yv = torch.from_numpy(np.asarray(y_val, dtype=np.int64))
    net = SpectrumNet(nf, len(classes), tr.hidden)
    net.mean.copy_(xt.mean(dim=0))
    net.scale.copy_(xt.std(dim=0).clamp_min(1e-6))
    # Classes may be balanced by weighting the loss (the splits hold far more "no collision" windows
    # from collision-free runs than of some materials).
    counts = np.bincount(y_train, minlength=len(classes)).astype(np.float64)
    weights = torch.tensor(np.where(counts > 0, counts.sum() / np.maximum(counts, 1) / len(classes), 0.0)).float()
    loss_fn = nn.CrossEntropyLoss(weight=weights if tr.class_weights else None)
    opt = torch.optim.Adam(net.parameters(), lr=tr.learning_rate, betas=tr.betas)
    best_loss, best_state, best_eval, evals, batches = math.inf, None, 0, 0, 0
    start = time.perf_counter()
    stop = False
    epoch = 0
    for epoch in range(1, tr.max_epochs + 1):
        order = torch.from_numpy(rng.permutation(xt.shape[0]))
        net.train()
        for a in range(0, order.numel(), tr.batch_size):
            idx = order[a : a + tr.batch_size]
            opt.zero_grad()
            loss_fn(net(xt[idx]), yt[idx]).backward()
            opt.step()
            batches += 1
            if batches % tr.eval_every_batches:
                continue
            net.eval()
            with torch.no_grad():
                val_loss = float(loss_fn(net(xv), yv))
            net.train()
            evals += 1
            if val_loss < best_loss - 1e-6:
                best_loss, best_eval = val_loss, evals
                best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
            if evals - best_eval >= tr.patience or (
                tr.max_seconds is not None and time.perf_counter() - start > tr.max_seconds
            ):
                stop = True
                break
        if log is not None:
            log(f"epoch {epoch}: {batches} batches, best validation loss {best_loss:.4f} at evaluation {best_eval}")
        if stop:
            break
    if best_state is None:  # fewer batches than one evaluation: keep the last weights
        best_state = net.state_dict()
    net.load_state_dict(best_state)
    net.eval()
    meta = {
        "training": {
            "epochs": epoch,
            "batches": batches,
            "evaluations": evals,
            "best_evaluation": best_eval,
            "best_val_loss": best_loss if math.isfinite(best_loss) else None,
            "early_stopped": stop and evals - best_eval >= tr.patience,
            "seconds": round(time.perf_counter() - start, 1),
            "n_train": int(xt.shape[0]),
            "n_val": int(xv.shape[0]),
            "learning_rate": tr.learning_rate,
            "batch_size": tr.batch_size,
            "eval_every_batches": tr.eval_every_batches,
            "patience": tr.patience,
        }
    }
    return SpectrumModel(settings=settings, classes=tuple(classes), net=net, metadata=meta)


def _json_simple(value: Any, where: str) -> Any:
    """Refuse anything torch's weights-only loader would not read back."""
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, list | tuple):
        return [_json_simple(v, where) for v in value]
    if isinstance(value, dict):
        return {str(k): _json_simple(v, f"{where}.{k}") for k, v in value.items()}
    raise TypeError(f"{where} holds a {type(value).__name__}; only JSON-simple values are saved")


def save_model(model: SpectrumModel, path: str | os.PathLike[str]) -> Path:
    """Write ``model`` to ``path`` atomically (a temporary file renamed over it)."""
    return write_payload(model, path, MODEL_FORMAT, MODEL_FORMAT_VERSION)


def write_payload(model: Any, path: str | os.PathLike[str], fmt: str, version: int) -> Path:
    """Write a model (``settings`` with ``to_dict()``, ``classes``, ``net``, ``metadata``) atomically.

    Only tensors, strings and numbers go into the file, so ``torch.load(weights_only=True)`` reads it
    back (see :func:`read_payload`).
    """
    path = Path(path)
    payload = {
        "format": fmt,
        "format_version": version,
        "settings": _json_simple(model.settings.to_dict(), "settings"),
        "classes": list(model.classes),
        "hidden": int(model.net.hidden.out_features),
        "state": {k: v.detach().cpu().clone() for k, v in model.net.state_dict().items()},
        "metadata": _json_simple(model.metadata, "metadata"),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    os.close(fd)
    try:
        torch.save(payload, tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it 0600; a saved model is an ordinary file
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_payload(path: Path, fmt: str, version: int, *, kind: str, version_of: str) -> dict[str, Any]:
    """The weights-only payload of a model file, checked for its format and version.

    Args:
        path: the file.
        fmt, version: the format name and version the caller reads.
        kind: what the file should hold, for the messages ("spectrum model").
        version_of: the version's name in the messages ("model", "fused model").

    Raises:
        ModelError: missing, not loadable with ``weights_only=True`` (corrupt, pickled objects), another
            format or another version.
    """
    if not path.is_file():
        raise ModelError(f"no model file at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises UnpicklingError, RuntimeError, EOFError, ... on bad files
        raise ModelError(f"{path} is not a loadable weights-only model file: {exc}") from exc
    if not isinstance(payload, dict) or payload.get("format") != fmt:
        raise ModelError(f"{path} is not an impactgym {kind} (format {fmt!r} expected)")
    if payload.get("format_version") != version:
        raise ModelError(
            f"{path} has {version_of} format version {payload.get('format_version')!r}; this impactgym reads "
            f"version {version}"
        )
    return payload


def load_model(path: str | os.PathLike[str]) -> SpectrumModel:
    """Read a model written by :func:`save_model`, with ``torch.load(weights_only=True)``.

    Raises:
        ModelError: not a readable model file (missing, corrupt, pickled objects, wrong format or
            version, shapes that disagree with the settings).
    """
    path = Path(path)
    payload = read_payload(path, MODEL_FORMAT, MODEL_FORMAT_VERSION, kind="spectrum model", version_of="model")
    try:
        settings = SpectrumSettings.from_dict(dict(payload["settings"]))
        classes = tuple(str(c) for c in payload["classes"])
        net = SpectrumNet(settings.n_bins, len(classes), int(payload["hidden"]))
        net.load_state_dict(payload["state"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise ModelError(f"{path}: inconsistent model contents: {exc}") from exc
    net.eval()
    return SpectrumModel(settings=settings, classes=classes, net=net, metadata=dict(payload.get("metadata") or {}))


def _umask() -> int:
    """The process's file-creation mask (read by setting and restoring it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask

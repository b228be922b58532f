"""The modal paper's BP networks (Sec. 3.2, eqs. 10-11), trained by Levenberg-Marquardt (Sec. 4.2).

A network is named by its layer sizes, ``"i-j-k-o"`` (Tables 5-7: ``27-6-4-1``, ``33-10-6-2``):
``i`` inputs, sigmoid hidden layers ``f(t) = 1 / (1 + exp(-t))`` (eq. 11) and ``o`` linear outputs.
As in the MATLAB toolbox the paper used, inputs and targets are mapped to [-1, 1] by the training
set's per-column minimum and maximum ("mapminmax"; a constant column maps to 0), and the weights
start from the Nguyen-Widrow rule.

Training minimises the mean squared error of the outputs against class codewords by the
Levenberg-Marquardt step ``(JᵀJ + μI) Δw = -Jᵀe`` with MATLAB ``trainlm``'s defaults (μ = 1e-3,
×0.1 after a step that lowers the error, ×10 until one does, stop at μ > 1e10, at a gradient
below 1e-7 or after ``epochs``), with early stopping on a held-out validation part of the
training data (``max_fail`` epochs without a better validation error; the best weights are kept).
It is written here rather than called from ``scipy.optimize.least_squares(method="lm")`` because
MINPACK refuses fewer residuals than weights, which the direction networks of Table 7 have on the
paper's data (33-15-10-2 has 692 weights for about 190 training samples x 2 outputs).

Class codes (the outputs the network is trained to give, decoded to the nearest codeword):

- one output, two classes: 0 and 1 (BP1 "no collision"/"collision", BP2 "link3"/"link4-6");
- two outputs, three classes (Table 7's ``33-...-2``): three unit vectors 120° apart, so that no
  pair of directions is nearer than another;
- ``o`` outputs, ``o`` classes: one-hot.

Networks are saved as ``.npz`` files of plain arrays plus one JSON string (no pickles); see
:meth:`BPNetwork.save` and :meth:`BPNetwork.load`.

Example:
    >>> Architecture.parse("27-6-4-1").n_weights
    201
"""

from __future__ import annotations

import itertools
import json
import math
import os
import re
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

__all__ = [
    "NETWORK_FORMAT",
    "Architecture",
    "BPNetwork",
    "BPNetworkError",
    "LMSettings",
    "TrainingReport",
    "class_codes",
    "confusion_table",
    "read_npz",
    "train_network",
]

NETWORK_FORMAT = "impactgym-bp-network"
NETWORK_FORMAT_VERSION = 1
_NAME = re.compile(r"^\d+(-\d+)+$")


class BPNetworkError(ValueError):
    """A network file that is not a BP network, or one whose architecture or classes do not fit its use."""


def _sigmoid(z: NDArray[np.float64]) -> NDArray[np.float64]:
    """Eq. (11), evaluated without overflow."""
    return 0.5 * (1.0 + np.tanh(0.5 * z))


@dataclass(frozen=True)
class Architecture:
    """Layer sizes of a BP network, input first (``Architecture.parse("27-6-4-1")``).

    Attributes:
        sizes: ``(inputs, hidden..., outputs)``, each >= 1, at least two entries.
    """

    sizes: tuple[int, ...]

    def __post_init__(self) -> None:
        s = self.sizes
        if not (isinstance(s, tuple) and len(s) >= 2 and all(isinstance(v, int) and v >= 1 for v in s)):
            raise ValueError(f"architecture sizes must be >= 2 integers >= 1 (input, hidden..., output), got {s!r}")

    @classmethod
    def parse(cls, name: str) -> Architecture:
        """The architecture a name such as ``"27-6-4-1"`` denotes.

        Raises:
            ValueError: the name is not sizes >= 1 joined by "-" with at least an input and an output
                (the message quotes it).
        """
        if not isinstance(name, str) or not _NAME.match(name.strip()):
            raise ValueError(
                f"bad network architecture {name!r}: expected layer sizes joined by '-', input first and "
                "output last, e.g. '27-5-1' or '27-6-4-1'"
            )
        sizes = tuple(int(v) for v in name.strip().split("-"))
        if min(sizes) < 1:
            raise ValueError(f"bad network architecture {name!r}: every layer needs at least 1 neuron")
        return cls(sizes)

    @property
    def name(self) -> str:
        """``"27-6-4-1"``."""
        return "-".join(str(v) for v in self.sizes)

    @property
    def n_inputs(self) -> int:
        return self.sizes[0]

    @property
    def n_outputs(self) -> int:
        return self.sizes[-1]

    @property
    def hidden(self) -> tuple[int, ...]:
        return self.sizes[1:-1]

    @property
    def n_weights(self) -> int:
        """Weights and biases together."""
        return sum((a + 1) * b for a, b in zip(self.sizes[:-1], self.sizes[1:], strict=True))


def class_codes(n_classes: int, n_outputs: int) -> NDArray[np.float64]:
    """The ``(n_classes, n_outputs)`` target codewords (see the module docstring).

    Raises:
        ValueError: no coding is defined for these counts.

    >>> class_codes(3, 2).round(3).tolist()
    [[1.0, 0.0], [-0.5, 0.866], [-0.5, -0.866]]
    """
    if n_outputs == 1 and n_classes == 2:
        return np.array([[0.0], [1.0]])
    if n_outputs == 2 and n_classes == 3:
        a = 2 * np.pi * np.arange(3) / 3
        return np.stack((np.cos(a), np.sin(a)), axis=1)
    if n_outputs == n_classes and n_classes >= 2:
        return np.eye(n_classes)
    raise ValueError(
        f"no output coding for {n_classes} classes on {n_outputs} outputs; allowed: 2 classes on 1, "
        f"3 classes on 2, or n classes on n outputs"
    )


@dataclass(frozen=True, kw_only=True)
class LMSettings:
    """Levenberg-Marquardt training settings (defaults: MATLAB ``trainlm``'s).

    Attributes:
        epochs: most LM iterations.
        mu: initial damping.
        mu_dec: damping factor after a step that lowered the error.
        mu_inc: damping factor after a step that did not.
        mu_max: training stops once the damping exceeds this.
        min_grad: training stops at a gradient norm (of the half sum of squared errors) below this.
        goal_mse: training stops at a training mean squared error at or below this.
        validation_fraction: share of the training samples held out for early stopping (0: none).
        max_fail: epochs without a better validation error before stopping.
        restarts: independent initialisations; the one with the best validation (else training)
            error is kept.
        seed: seed of the initial weights and of the validation draw.
    """

    epochs: int = 1000
    mu: float = 1e-3
    mu_dec: float = 0.1
    mu_inc: float = 10.0
    mu_max: float = 1e10
    min_grad: float = 1e-7
    goal_mse: float = 0.0
    validation_fraction: float = 0.15
    max_fail: int = 6
    restarts: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("epochs", "max_fail", "restarts"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        for name in ("mu", "mu_max", "min_grad"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        if not (isinstance(self.mu_dec, int | float) and 0 < self.mu_dec < 1):
            raise ValueError(f"mu_dec must be in (0, 1), got {self.mu_dec!r}")
        if not (isinstance(self.mu_inc, int | float) and self.mu_inc > 1):
            raise ValueError(f"mu_inc must be > 1, got {self.mu_inc!r}")
        if not (isinstance(self.goal_mse, int | float) and self.goal_mse >= 0):
            raise ValueError(f"goal_mse must be >= 0, got {self.goal_mse!r}")
        if not (isinstance(self.validation_fraction, int | float) and 0 <= self.validation_fraction < 1):
            raise ValueError(f"validation_fraction must be in [0, 1), got {self.validation_fraction!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"seed must be an integer, got {self.seed!r}")


@dataclass(frozen=True)
class TrainingReport:
    """How a training ended.

    Attributes:
        epochs: LM steps taken (of the kept restart).
        train_mse: training mean squared error of the kept weights (normalised outputs).
        validation_mse: validation error of the kept weights, or None without validation.
        stop: why it stopped: "epochs", "goal", "min_grad", "mu_max" or "validation".
    """

    epochs: int
    train_mse: float
    validation_mse: float | None
    stop: str


@dataclass(frozen=True, kw_only=True, eq=False)  # arrays: compared by identity
class BPNetwork:
    """A trained BP network with its input/output scaling and its classes.

    Attributes:
        architecture: the layer sizes' name, e.g. "27-6-4-1".
        weights: per layer the ``(out, in)`` weight matrix.
        biases: per layer the ``(out,)`` bias.
        x_min, x_max: per input column the training minimum and maximum (mapminmax).
        y_min, y_max: per output the codewords' minimum and maximum.
        classes: the class names, in code order.
        metadata: JSON-simple extras (the task, the feature settings, training figures).
    """

    architecture: str
    weights: tuple[NDArray[np.float64], ...]
    biases: tuple[NDArray[np.float64], ...]
    x_min: NDArray[np.float64]
    x_max: NDArray[np.float64]
    y_min: NDArray[np.float64]
    y_max: NDArray[np.float64]
    classes: tuple[str, ...]
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        arch = Architecture.parse(self.architecture)
        s = arch.sizes
        if len(self.weights) != len(s) - 1 or len(self.biases) != len(s) - 1:
            raise BPNetworkError(f"a {self.architecture} network has {len(s) - 1} layers, got {len(self.weights)}")
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if np.shape(w) != (s[i + 1], s[i]) or np.shape(b) != (s[i + 1],):
                raise BPNetworkError(
                    f"layer {i} of a {self.architecture} network must be ({s[i + 1]}, {s[i]}) with bias "
                    f"({s[i + 1]},), got {np.shape(w)} and {np.shape(b)}"
                )
        if np.shape(self.x_min) != (arch.n_inputs,) or np.shape(self.x_max) != (arch.n_inputs,):
            raise BPNetworkError(f"x_min and x_max must be ({arch.n_inputs},)")
        if np.shape(self.y_min) != (arch.n_outputs,) or np.shape(self.y_max) != (arch.n_outputs,):
            raise BPNetworkError(f"y_min and y_max must be ({arch.n_outputs},)")
        class_codes(len(self.classes), arch.n_outputs)  # raises for an uncodable class count

    # ------------------------------------------------------------------ evaluation
    @property
    def arch(self) -> Architecture:
        return Architecture.parse(self.architecture)

    @property
    def codes(self) -> NDArray[np.float64]:
        """``(n_classes, n_outputs)`` codewords."""
        return class_codes(len(self.classes), self.arch.n_outputs)

    def _scale_x(self, x: NDArray[np.floating]) -> NDArray[np.float64]:
        x = np.asarray(x, dtype=np.float64)
        if x.ndim == 1:
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != self.arch.n_inputs:
            raise ValueError(
                f"a {self.architecture} network takes (n, {self.arch.n_inputs}) inputs, got shape {np.shape(x)}"
            )
        return _mapminmax(x, self.x_min, self.x_max)

    def forward(self, x: NDArray[np.floating]) -> NDArray[np.float64]:
        """Eqs. (10)-(11): the ``(n, o)`` outputs (in code units) for ``(n, i)`` inputs."""
        y = _forward(self._scale_x(x), self.weights, self.biases)[-1]
        return _unmapminmax(y, self.y_min, self.y_max)

    def decide(self, y: NDArray[np.floating]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Nearest-codeword classes of outputs ``y`` and a confidence ``d2 / (d1 + d2)`` in [0.5, 1].

        ``d1`` and ``d2`` are the distances to the nearest and second-nearest codewords.
        """
        y = np.atleast_2d(np.asarray(y, dtype=np.float64))
        d = np.linalg.norm(y[:, None, :] - self.codes[None, :, :], axis=2)
        order = np.argsort(d, axis=1)
        d1 = np.take_along_axis(d, order[:, :1], axis=1)[:, 0]
        d2 = np.take_along_axis(d, order[:, 1:2], axis=1)[:, 0]
        conf = np.divide(d2, d1 + d2, out=np.ones_like(d1), where=(d1 + d2) > 0)
        return order[:, 0], conf

    def predict(self, x: NDArray[np.floating]) -> NDArray[np.int64]:
        """Class indices of ``(n, i)`` inputs."""
        return self.decide(self.forward(x))[0]

    # ------------------------------------------------------------------ files
    def to_arrays(self) -> tuple[dict[str, Any], dict[str, NDArray[np.float64]]]:
        """The network as a JSON-simple header and named arrays (what :meth:`save` writes)."""
        header = {
            "format": NETWORK_FORMAT,
            "version": NETWORK_FORMAT_VERSION,
            "architecture": self.architecture,
            "classes": list(self.classes),
            "metadata": dict(self.metadata),
        }
        arrays = {"x_min": self.x_min, "x_max": self.x_max, "y_min": self.y_min, "y_max": self.y_max}
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            arrays[f"w{i}"], arrays[f"b{i}"] = w, b
        return header, arrays

    @classmethod
    def from_arrays(
        cls,
        header: Mapping[str, Any],
        arrays: Mapping[str, NDArray[np.floating]],
        *,
        source: str = "the data",
        architecture: str | None = None,
        classes: Sequence[str] | None = None,
    ) -> BPNetwork:
        """Inverse of :meth:`to_arrays`, with the checks of :meth:`load` (``source`` names the origin)."""
        if header.get("format") != NETWORK_FORMAT or header.get("version") != NETWORK_FORMAT_VERSION:
            raise BPNetworkError(
                f"{source} is not a version-{NETWORK_FORMAT_VERSION} {NETWORK_FORMAT} "
                f"(format {header.get('format')!r}, version {header.get('version')!r})"
            )
        arch = str(header["architecture"])
        if architecture is not None and Architecture.parse(architecture).name != arch:
            raise BPNetworkError(f"{source} holds a {arch} network; expected {Architecture.parse(architecture).name}")
        if classes is not None and tuple(classes) != tuple(header["classes"]):
            raise BPNetworkError(f"{source} holds classes {list(header['classes'])}; expected {list(classes)}")
        n = len(Architecture.parse(arch).sizes) - 1
        try:
            get = {k: np.asarray(arrays[k], dtype=np.float64) for k in ("x_min", "x_max", "y_min", "y_max")}
            weights = tuple(np.asarray(arrays[f"w{i}"], dtype=np.float64) for i in range(n))
            biases = tuple(np.asarray(arrays[f"b{i}"], dtype=np.float64) for i in range(n))
        except KeyError as exc:
            raise BPNetworkError(f"{source} lacks the array {exc.args[0]!r} of a {arch} network") from None
        return cls(
            architecture=arch,
            weights=weights,
            biases=biases,
            classes=tuple(header["classes"]),
            metadata=dict(header.get("metadata", {})),
            **get,
        )

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the network as ``.npz`` (arrays and one JSON header; no pickles). Returns the path."""
        path = Path(path)
        header, arrays = self.to_arrays()
        with path.open("wb") as fh:
            np.savez(fh, header=np.array(json.dumps(header)), **arrays)
        return path

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        *,
        architecture: str | None = None,
        classes: Sequence[str] | None = None,
    ) -> BPNetwork:
        """Read a network written by :meth:`save`.

        Args:
            path: the ``.npz`` file.
            architecture: where given, the architecture the file must hold.
            classes: where given, the classes the file must hold (in order).

        Raises:
            BPNetworkError: not a network file, or another architecture or classes than asked for
                (the message names both).
        """
        header, arrays = read_npz(path)
        try:
            return cls.from_arrays(header, arrays, source=str(path), architecture=architecture, classes=classes)
        except BPNetworkError:
            raise
        except (AttributeError, KeyError, TypeError, ValueError) as exc:  # a header field of the wrong kind
            raise BPNetworkError(f"{path}: inconsistent network file contents ({type(exc).__name__}: {exc})") from None


def read_npz(path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[str, NDArray[np.float64]]]:
    """The JSON ``header`` and the other arrays of an ``.npz`` file, read without pickles.

    Raises:
        BPNetworkError: the file is missing, not an npz, or has no readable header.
    """
    try:
        with np.load(Path(path), allow_pickle=False) as data:
            header = json.loads(str(data["header"]))
            arrays = {k: np.asarray(data[k]) for k in data.files if k != "header"}
    except (OSError, EOFError, KeyError, ValueError, zipfile.BadZipFile) as exc:  # missing, truncated, not an npz
        raise BPNetworkError(f"{path} is not a network file: {exc}") from None
    if not isinstance(header, dict):
        raise BPNetworkError(f"{path} has no header object")
    return header, arrays


# ---------------------------------------------------------------------- numerics
def _mapminmax(x: NDArray[np.float64], lo: NDArray[np.float64], hi: NDArray[np.float64]) -> NDArray[np.float64]:
    span = hi - lo
    safe = np.where(span > 0, span, 1.0)
    return np.where(span > 0, 2.0 * (x - lo) / safe - 1.0, 0.0)


def _unmapminmax(y: NDArray[np.float64], lo: NDArray[np.float64], hi: NDArray[np.float64]) -> NDArray[np.float64]:
    span = hi - lo
    return np.where(span > 0, (y + 1.0) * 0.5 * span + lo, lo)


def _forward(x, weights, biases) -> list[NDArray[np.float64]]:
    """Activations of every layer, input first; hidden layers sigmoid, the last linear."""
    acts = [x]
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        z = acts[-1] @ w.T + b
        acts.append(z if i == len(weights) - 1 else _sigmoid(z))
    return acts


def _unpack(theta: NDArray[np.float64], sizes: tuple[int, ...]):
    weights, biases, at = [], [], 0
    for a, b in itertools.pairwise(sizes):
        weights.append(theta[at : at + a * b].reshape(b, a))
        at += a * b
        biases.append(theta[at : at + b])
        at += b
    return weights, biases


def _pack(weights, biases) -> NDArray[np.float64]:
    return np.concatenate([np.concatenate((w.ravel(), b)) for w, b in zip(weights, biases, strict=True)])


def _residual_and_jacobian(theta, sizes, x, t) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Residuals ``e = y - t`` as ``(n * o,)`` (sample-major) and their ``(n * o, P)`` Jacobian."""
    weights, biases = _unpack(theta, sizes)
    acts = _forward(x, weights, biases)
    n, o = t.shape
    e = (acts[-1] - t).ravel()
    jac = np.empty((n, o, theta.size))
    for k in range(o):
        delta = np.zeros((n, o))
        delta[:, k] = 1.0
        blocks = []
        for layer in range(len(weights) - 1, -1, -1):
            a_in = acts[layer]
            blocks.append((delta[:, :, None] * a_in[:, None, :]).reshape(n, -1))
            blocks.append(delta)
            if layer:
                h = acts[layer]
                delta = (delta @ weights[layer]) * h * (1.0 - h)
        # blocks are (dW_L, db_L, ..., dW_1, db_1): reverse pairwise to the packing order
        pairs = [blocks[i : i + 2] for i in range(0, len(blocks), 2)][::-1]
        jac[:, k, :] = np.concatenate([p for pair in pairs for p in pair], axis=1)
    return e, jac.reshape(n * o, -1)


def _init(sizes: tuple[int, ...], rng: np.random.Generator) -> NDArray[np.float64]:
    """Nguyen-Widrow for the sigmoid layers (inputs in [-1, 1]); small uniform weights for the output."""
    weights, biases = [], []
    for i, (a, b) in enumerate(itertools.pairwise(sizes)):
        if i < len(sizes) - 2:
            beta = 0.7 * b ** (1.0 / a)
            w = rng.uniform(-1.0, 1.0, (b, a))
            w *= beta / np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1e-12)
            bias = rng.uniform(-beta, beta, b)
            if i:  # a hidden layer fed by sigmoids in (0, 1): centre its inputs
                bias -= 0.5 * w.sum(axis=1)
        else:
            w, bias = rng.uniform(-0.5, 0.5, (b, a)), rng.uniform(-0.5, 0.5, b)
        weights.append(w * 4.0 if i < len(sizes) - 2 else w)  # logistic(4 t) has tanh(t)'s slope at 0
        biases.append(bias * 4.0 if i < len(sizes) - 2 else bias)
    return _pack(weights, biases)


def _lm(theta, sizes, x, t, xv, tv, s: LMSettings) -> tuple[NDArray[np.float64], TrainingReport]:
    """One Levenberg-Marquardt run from ``theta``; the kept weights and how it ended."""
    mu = float(s.mu)
    e, jac = _residual_and_jacobian(theta, sizes, x, t)
    mse = float(e @ e) / e.size
    has_val = xv.shape[0] > 0

    def val_mse(th):
        w, b = _unpack(th, sizes)
        r = _forward(xv, w, b)[-1] - tv
        return float((r * r).mean())

    best_theta, best_val, fails = theta.copy(), val_mse(theta) if has_val else math.inf, 0
    stop, epochs = "epochs", 0
    eye = np.eye(theta.size)
    for epoch in range(1, s.epochs + 1):
        if mse <= s.goal_mse:
            stop = "goal"
            break
        grad = jac.T @ e
        if np.linalg.norm(grad) < s.min_grad:
            stop = "min_grad"
            break
        jtj = jac.T @ jac
        improved = False
        while mu <= s.mu_max:
            try:
                step = np.linalg.solve(jtj + mu * eye, -grad)
            except np.linalg.LinAlgError:
                mu *= s.mu_inc
                continue
            trial = theta + step
            w2, b2 = _unpack(trial, sizes)
            r2 = _forward(x, w2, b2)[-1] - t
            mse2 = float((r2 * r2).mean())
            if mse2 < mse:
                theta, mse, improved = trial, mse2, True
                e, jac = _residual_and_jacobian(theta, sizes, x, t)
                mu *= s.mu_dec
                break
            mu *= s.mu_inc
        if not improved:
            stop = "mu_max"
            break
        epochs = epoch  # steps taken
        if has_val:
            v = val_mse(theta)
            if v < best_val:
                best_theta, best_val, fails = theta.copy(), v, 0
            else:
                fails += 1
                if fails >= s.max_fail:
                    stop = "validation"
                    break
    if not has_val:
        best_theta = theta
    w, b = _unpack(best_theta, sizes)
    r = _forward(x, w, b)[-1] - t
    return best_theta, TrainingReport(
        epochs=epochs,
        train_mse=float((r * r).mean()),
        validation_mse=best_val if has_val else None,
        stop=stop,
    )


def train_network(
    architecture: str,
    x: NDArray[np.floating],
    labels: NDArray[np.integer] | Sequence[int],
    *,
    classes: Sequence[str],
    settings: LMSettings | None = None,
    targets: NDArray[np.floating] | None = None,
    metadata: Mapping[str, Any] | None = None,
) -> tuple[BPNetwork, TrainingReport]:
    """Train a BP network of ``architecture`` on class labels by Levenberg-Marquardt.

    Args:
        architecture: e.g. "27-6-4-1"; its input size must equal ``x``'s columns.
        x: ``(n, i)`` features.
        labels: ``(n,)`` class indices into ``classes``.
        classes: the class names; their count and the output size fix the codes (:func:`class_codes`).
        settings: the LM settings (default :class:`LMSettings()`).
        targets: ``(n, o)`` real targets in place of the class codes (regression; ``labels`` is
            then only used for its length).
        metadata: JSON-simple extras stored with the network.

    Returns:
        The network (of the best restart) and how its training ended.

    Raises:
        ValueError: a bad architecture name, input size, label or class count (the message names it).
    """
    arch = Architecture.parse(architecture)
    s = settings or LMSettings()
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != arch.n_inputs:
        raise ValueError(f"a {arch.name} network takes {arch.n_inputs} features; x has shape {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError("features must be finite")
    classes = tuple(classes)
    codes = class_codes(len(classes), arch.n_outputs)
    y = np.asarray(labels).reshape(-1)
    if y.size != x.shape[0]:
        raise ValueError(f"labels must have {x.shape[0]} entries, got {y.size}")
    if targets is None:
        if y.size and (not np.issubdtype(y.dtype, np.integer) or y.min() < 0 or y.max() >= len(classes)):
            raise ValueError(
                f"labels must be class indices in [0, {len(classes) - 1}], got {np.unique(y)[:8].tolist()}"
            )
        t = codes[y]
    else:
        t = np.asarray(targets, dtype=np.float64)
        if t.shape != (x.shape[0], arch.n_outputs):
            raise ValueError(f"targets must be ({x.shape[0]}, {arch.n_outputs}), got {t.shape}")
    rng = np.random.default_rng(s.seed)
    n_val = round(s.validation_fraction * x.shape[0])
    order = rng.permutation(x.shape[0])
    val, train = order[:n_val], order[n_val:]
    x_min, x_max = x[train].min(axis=0), x[train].max(axis=0)
    y_min = np.minimum(codes.min(axis=0), t.min(axis=0)) if targets is not None else codes.min(axis=0)
    y_max = np.maximum(codes.max(axis=0), t.max(axis=0)) if targets is not None else codes.max(axis=0)
    xs, ts = _mapminmax(x, x_min, x_max), _mapminmax(t, y_min, y_max)
    best: tuple[float, NDArray[np.float64], TrainingReport] | None = None
    for _ in range(s.restarts):
        with threadpool_limits(1):  # the solves are small: BLAS threads only add contention
            theta, report = _lm(_init(arch.sizes, rng), arch.sizes, xs[train], ts[train], xs[val], ts[val], s)
        score = report.validation_mse if report.validation_mse is not None else report.train_mse
        if best is None or score < best[0]:
            best = (score, theta, report)
    assert best is not None
    weights, biases = _unpack(best[1], arch.sizes)
    meta = dict(metadata or {})
    meta["training"] = {"epochs": best[2].epochs, "train_mse": best[2].train_mse, "stop": best[2].stop}
    net = BPNetwork(
        architecture=arch.name,
        weights=tuple(w.copy() for w in weights),
        biases=tuple(b.copy() for b in biases),
        x_min=x_min,
        x_max=x_max,
        y_min=np.asarray(y_min, dtype=np.float64),
        y_max=np.asarray(y_max, dtype=np.float64),
        classes=classes,
        metadata=meta,
    )
    return net, best[2]


def confusion_table(
    true: NDArray[np.integer] | Sequence[int], predicted: NDArray[np.integer] | Sequence[int], classes: Sequence[str]
) -> dict[str, dict[str, Any]]:
    """Per actual class, the form of Tables 5-7: sample count, predictions per class, accuracy.

    >>> confusion_table([0, 0, 1], [0, 1, 1], ["a", "b"])["a"]
    {'samples': 2, 'predicted': {'a': 1, 'b': 1}, 'accuracy': 0.5}
    """
    t, p = np.asarray(true).reshape(-1), np.asarray(predicted).reshape(-1)
    if t.shape != p.shape:
        raise ValueError(f"true and predicted must have equal lengths, got {t.size} and {p.size}")
    out: dict[str, dict[str, Any]] = {}
    for i, name in enumerate(classes):
        rows = t == i
        n = int(rows.sum())
        counts = {c: int((p[rows] == j).sum()) for j, c in enumerate(classes)}
        out[name] = {"samples": n, "predicted": counts, "accuracy": counts[name] / n if n else float("nan")}
    return out

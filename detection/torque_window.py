"""``TorqueWindowClassifier``: what a contact was, from a window of link-side joint torques alone.

The torque-only baseline beside the IMU classifier: a scikit-learn classifier whose
samples are windows of joint torques, ``X`` of shape ``(n_windows, n_samples, n_joints)`` (a 2-D
``X`` is one joint), ``y`` any labels (hard, soft, body part; materials).

Real robots differ in torque offsets (gravity, sensor bias) and scales (link masses, gear
ratios, sensor gains), and a training set of about a hundred windows cannot learn them away. So
each window's joint is first made offset- and scale-free (its median removed, divided by its RMS
about it), and only the *shape* of the torque is described, per joint:

- peak and tails: crest factor ``max |z|``, ``mean z^4`` and ``|mean z^3|`` (sign-free: the
  direction of a push is not its material);
- width: the fraction of the window where ``|z|`` exceeds half its peak;
- roughness: the RMS of the first and second differences of ``z`` and the crest factor of the
  first (a hard impact rings and has a steep edge, a soft press is smooth);
- spectrum: the spectral centroid and the cumulative energy below 2, 5, 10, 20 and 40 % of the
  Nyquist frequency (Hann window), interpolated so any window length gives the same features.

A random forest on these features is the model: no scaling of its own to learn, robust to
irrelevant features and to small training sets, and it gives class probabilities.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.ensemble import RandomForestClassifier
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_array, check_is_fitted, check_random_state, column_or_1d

__all__ = ["DESIGN_WINDOW_SAMPLES", "MIN_WINDOW_SAMPLES", "TorqueWindowClassifier", "window_features"]

MIN_WINDOW_SAMPLES = 2  # the shortest window the features are defined on
DESIGN_WINDOW_SAMPLES = 20  # the shortest window they are meant for: a spectrum in five bands
BAND_EDGES = (0.02, 0.05, 0.1, 0.2, 0.4)  # fractions of the Nyquist frequency of the cumulative-energy features
FEATURES_PER_JOINT = 9 + len(BAND_EDGES)


def window_features(windows: ArrayLike) -> NDArray[np.float64]:
    """The offset- and scale-free shape features of torque windows (vectorised over windows and joints).

    Args:
        windows: shape (n_windows, n_samples, n_joints), n_samples >= 2 (meant for >= 20), Nm (any
            unit: the features do not depend on it).

    Returns:
        (n_windows, n_joints * 14) features, joint-major.

    >>> x = np.zeros((2, 32, 1)); x[:, 10:14, 0] = 5.0
    >>> f = window_features(x); f.shape, bool(np.allclose(f[0], f[1]))
    ((2, 14), True)
    >>> bool(np.allclose(window_features(3.0 * x + 7.0), f))  # offset and scale do not matter
    True
    """
    x = np.asarray(windows, dtype=np.float64)
    n = x.shape[1]
    c = x - np.median(x, axis=1, keepdims=True)
    rms = np.sqrt(np.mean(c**2, axis=1, keepdims=True))
    z = np.divide(c, rms, out=np.zeros_like(c), where=rms > 1e-12 * (1.0 + np.max(np.abs(x), axis=1, keepdims=True)))
    az = np.abs(z)
    peak = az.max(axis=1)
    d1 = np.diff(z, axis=1)
    d2 = np.diff(z, n=2, axis=1) if n >= 3 else np.zeros_like(d1)
    rms_d1 = np.sqrt(np.mean(d1**2, axis=1))
    crest_d1 = np.divide(np.abs(d1).max(axis=1), rms_d1, out=np.zeros_like(rms_d1), where=rms_d1 > 0)
    width = np.mean(az > 0.5 * peak[:, None, :], axis=1)
    power = np.abs(np.fft.rfft(z * np.hanning(n)[None, :, None], axis=1)) ** 2  # (W, F, J)
    freq = np.linspace(0.0, 1.0, power.shape[1])  # fractions of the Nyquist frequency
    total = power.sum(axis=1)
    share = np.divide(power, total[:, None, :], out=np.zeros_like(power), where=total[:, None, :] > 0)
    centroid = np.sum(share * freq[None, :, None], axis=1)
    cumulative = np.cumsum(share, axis=1)
    # the cumulative energy at each band edge, linear between the FFT bins (any n gives the same features)
    pos = np.asarray(BAND_EDGES) * (power.shape[1] - 1)
    lo = np.floor(pos).astype(int)
    frac = pos - lo
    bands = cumulative[:, lo, :] * (1 - frac)[None, :, None] + cumulative[:, lo + 1, :] * frac[None, :, None]
    per_joint = [
        peak,
        np.mean(z**4, axis=1),
        np.abs(np.mean(z**3, axis=1)),
        width,
        rms_d1,
        np.sqrt(np.mean(d2**2, axis=1)),
        crest_d1,
        centroid,
        total / n,  # unit RMS makes this the Hann window's share of the signal: where in the window it lies
    ]
    feats = np.concatenate([np.stack(per_joint, axis=1), bands], axis=1)  # (W, 14, J)
    return feats.transpose(0, 2, 1).reshape(x.shape[0], -1)


class TorqueWindowClassifier(ClassifierMixin, BaseEstimator):
    """Classify contacts from windows of link-side joint torques (a scikit-learn classifier).

    Args:
        n_estimators: trees in the random forest.
        min_samples_leaf: the smallest leaf of a tree (1: grown out; more: smoother on few windows).
        max_features: features tried at each split ("sqrt", "log2", a count or a fraction).
        random_state: the forest's seed (an int, a ``RandomState`` or None).

    ``fit(X, y)``: ``X`` of shape (n_windows, n_samples, n_joints) with n_samples >= 20 (the
    features are defined from 2 samples on, which scikit-learn's estimator checks use), or
    (n_windows, n_samples) for one joint; ``y`` any hashable labels. ``predict``,
    ``predict_proba`` (columns in ``classes_`` order) and ``score`` (accuracy) take windows of the
    same shape (n_samples, n_joints) as the training ones. Fitted attributes: ``classes_``,
    ``n_features_in_`` (n_samples * n_joints), ``window_shape_`` (n_samples, n_joints), ``forest_``.
    """

    def __init__(
        self,
        *,
        n_estimators: int = 300,
        min_samples_leaf: int = 1,
        max_features: str | int | float = "sqrt",
        random_state: Any = None,
    ) -> None:
        self.n_estimators = n_estimators
        self.min_samples_leaf = min_samples_leaf
        self.max_features = max_features
        self.random_state = random_state

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.three_d_array = True
        return tags

    def _windows(self, X: ArrayLike, *, fitting: bool) -> NDArray[np.float64]:
        x = check_array(X, allow_nd=True, dtype=np.float64, ensure_min_samples=1)
        if x.ndim == 2:
            x = x[:, :, None]
        if x.ndim != 3:
            raise ValueError(f"X must be windows of shape (n_windows, n_samples[, n_joints]), got shape {x.shape}")
        if fitting:
            if x.shape[1] < MIN_WINDOW_SAMPLES:
                raise ValueError(
                    f"windows must have at least {MIN_WINDOW_SAMPLES} samples (axis 1 of X), got {x.shape[1]}: "
                    f"X has {x.shape[1]} feature(s) per joint"
                )
            return x
        n_in = int(np.prod(x.shape[1:]))
        if tuple(x.shape[1:]) != self.window_shape_:
            raise ValueError(
                f"X has {n_in} features, but {type(self).__name__} is expecting {self.n_features_in_} features "
                f"as input: windows of (n_samples, n_joints) = {self.window_shape_}, got {tuple(x.shape[1:])}"
            )
        return x

    def fit(self, X: ArrayLike, y: ArrayLike) -> TorqueWindowClassifier:
        """Learn the classes of the windows ``X`` (see the class docstring) from their labels ``y``."""
        if y is None:
            raise ValueError(f"{type(self).__name__} requires y to be passed, but the target y is None")
        x = self._windows(X, fitting=True)
        y = np.asarray(y)
        if y.ndim == 2 and y.shape[1] == 1:
            y = column_or_1d(y, warn=True)
        if y.ndim != 1 or y.shape[0] != x.shape[0]:
            raise ValueError(f"y must be one label per window ({x.shape[0]}), got shape {np.shape(y)}")
        check_classification_targets(y)
        self.classes_, encoded = np.unique(y, return_inverse=True)
        self.window_shape_ = tuple(int(v) for v in x.shape[1:])
        self.n_features_in_ = int(np.prod(self.window_shape_))
        self.forest_ = RandomForestClassifier(
            n_estimators=self.n_estimators,
            min_samples_leaf=self.min_samples_leaf,
            max_features=self.max_features,
            random_state=check_random_state(self.random_state),
        ).fit(window_features(x), encoded)
        return self

    def predict_proba(self, X: ArrayLike) -> NDArray[np.float64]:
        """Class probabilities, (n_windows, n_classes), columns in ``classes_`` order."""
        check_is_fitted(self, "forest_")
        proba = self.forest_.predict_proba(window_features(self._windows(X, fitting=False)))
        full = np.zeros((proba.shape[0], self.classes_.size))
        full[:, self.forest_.classes_] = proba
        return full

    def predict(self, X: ArrayLike) -> NDArray[Any]:
        """The most probable class of each window."""
        proba = self.predict_proba(X)
        return self.classes_[np.argmax(proba, axis=1)]

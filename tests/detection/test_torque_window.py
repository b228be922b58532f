"""The torque-window classifier against scikit-learn's estimator checks, and on synthetic contact windows
of three known kinds under robot-to-robot offsets and scales."""

from __future__ import annotations

import numpy as np
import pytest
import threadpoolctl
from sklearn.base import clone
from sklearn.model_selection import cross_val_score
from sklearn.utils.estimator_checks import parametrize_with_checks

from detection import TorqueWindowClassifier, window_features

# The checks that do not apply, each with its reason (all others must pass).
EXPECTED_FAILED_CHECKS = {
    "check_classifiers_train": (
        "its data are 2-D blobs separated by their offsets and scales; read as one joint's windows of 2 "
        "samples, the per-window normalisation removes exactly that (by design: offsets and scales differ "
        "between robots), so the accuracy threshold cannot be met"
    ),
}


@pytest.fixture(autouse=True)
def _one_blas_thread():
    with threadpoolctl.threadpool_limits(1, user_api="blas"):
        yield


@parametrize_with_checks(
    [TorqueWindowClassifier(n_estimators=20, random_state=0)],
    expected_failed_checks=lambda est: EXPECTED_FAILED_CHECKS,
)
def test_scikit_learn_estimator_checks(estimator, check):
    check(estimator)


def _contact_windows(n_windows: int, *, seed: int, n_samples: int = 64, n_joints: int = 7):
    """Synthetic windows of three contact kinds at 1 kHz, each joint with its own offset and gain.

    - hard: a 4 ms pulse and a 180 Hz ring decaying in 20 ms (a metal part hitting the arm);
    - soft: a 40 ms smooth press (foam);
    - body: a 15 ms pulse with a slight 60 Hz ring (a hand or arm).

    The onset moves by +-5 ms, the amplitude by a factor of 3; each window has its own gravity
    offsets (+-20 Nm), joint gains (0.2-2) and sensor noise (1 % of the peak).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n_samples) / 1000.0
    labels = np.array(["hard", "soft", "body"])[rng.integers(0, 3, n_windows)]
    x = np.empty((n_windows, n_samples, n_joints))
    for w, label in enumerate(labels):
        s = t - (0.02 + rng.uniform(-0.005, 0.005))
        on = s >= 0
        if label == "hard":
            shape = np.exp(-0.5 * (s / 0.002) ** 2) + on * 0.4 * np.exp(-s / 0.02) * np.sin(2 * np.pi * 180 * s)
        elif label == "soft":
            shape = np.exp(-0.5 * (s / 0.02) ** 2)
        else:
            shape = np.exp(-0.5 * (s / 0.0075) ** 2) + on * 0.1 * np.exp(-s / 0.02) * np.sin(2 * np.pi * 60 * s)
        peak = rng.uniform(1.0, 3.0) * rng.choice([-1.0, 1.0])
        gains = rng.uniform(0.2, 2.0, n_joints) * rng.choice([-1.0, 1.0], n_joints)
        offsets = rng.uniform(-20.0, 20.0, n_joints)
        x[w] = offsets + peak * shape[:, None] * gains + 0.01 * abs(peak) * rng.standard_normal((n_samples, n_joints))
    return x, labels


def test_it_separates_three_synthetic_contact_kinds_from_a_hundred_windows():
    x, y = _contact_windows(100, seed=0)
    clf = TorqueWindowClassifier(random_state=0)
    scores = cross_val_score(clf, x, y, cv=5)  # needs get_params / set_params (clone)
    assert scores.mean() >= 0.9
    # trained on one robot's windows, it classifies another's (other offsets and gains) as well
    x2, y2 = _contact_windows(150, seed=1)
    clf.fit(x, y)
    assert clf.score(x2, y2) >= 0.9
    proba = clf.predict_proba(x2)
    assert proba.shape == (150, 3) and np.allclose(proba.sum(axis=1), 1.0)
    assert list(clf.classes_) == ["body", "hard", "soft"] and set(clf.predict(x2)) <= set(clf.classes_)
    # the predictions do not change with a joint's offset or scale
    shifted = x2 * np.linspace(0.5, 3.0, 7) - 40.0
    np.testing.assert_array_equal(clf.predict(shifted), clf.predict(x2))
    assert clone(clf).get_params() == clf.get_params()


def test_any_window_length_and_joint_count_and_2d_windows():
    x, y = _contact_windows(60, seed=2, n_samples=20, n_joints=2)
    clf = TorqueWindowClassifier(n_estimators=50, random_state=0).fit(x, y)
    assert clf.window_shape_ == (20, 2) and clf.n_features_in_ == 40
    assert window_features(x).shape == (60, 2 * 14)
    one = TorqueWindowClassifier(n_estimators=50, random_state=0).fit(x[:, :, 0], y)  # 2-D X: one joint
    assert one.window_shape_ == (20, 1) and one.predict(x[:5, :, 0]).shape == (5,)


def test_bad_inputs_are_refused():
    x, y = _contact_windows(30, seed=3, n_samples=32, n_joints=3)
    clf = TorqueWindowClassifier(n_estimators=10, random_state=0).fit(x, y)
    with pytest.raises(ValueError, match=r"X has 64 features, but TorqueWindowClassifier is expecting 96"):
        clf.predict(x[:, :, :2])
    with pytest.raises(ValueError, match="at least 2 samples"):
        TorqueWindowClassifier().fit(x[:, :1, :], y)
    with pytest.raises(ValueError, match="one label per window"):
        TorqueWindowClassifier().fit(x, y[:-1])
    with pytest.raises(ValueError, match="Unknown label type"):
        TorqueWindowClassifier().fit(x, np.linspace(0.0, 1.0, 30))
    with pytest.raises(ValueError, match=r"\(n_windows, n_samples\[, n_joints\]\)"):
        TorqueWindowClassifier().fit(np.zeros((4, 32, 2, 2)), [0, 1, 0, 1])

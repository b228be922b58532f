"""BP networks (eqs. 10-11) and their Levenberg-Marquardt training."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from detection.bpnet import (
    Architecture,
    BPNetwork,
    BPNetworkError,
    LMSettings,
    _forward,
    _lm,
    _residual_and_jacobian,
    _unpack,
    class_codes,
    confusion_table,
    train_network,
)


# ---------------------------------------------------------------------- architectures
@pytest.mark.parametrize(
    ("name", "sizes"), [("27-5-1", (27, 5, 1)), ("27-6-4-1", (27, 6, 4, 1)), ("33-15-10-2", (33, 15, 10, 2))]
)
def test_names_parse_to_layer_sizes(name, sizes):
    arch = Architecture.parse(name)
    assert arch.sizes == sizes and arch.name == name and arch.n_inputs == sizes[0] and arch.n_outputs == sizes[-1]


def test_weight_counts():
    assert Architecture.parse("27-6-4-1").n_weights == 27 * 6 + 6 + 6 * 4 + 4 + 4 + 1
    assert Architecture.parse("27-15-10-3-1").n_weights == 617


@pytest.mark.parametrize("bad", ["27-x-1", "27", "", "27--1", "-27-1", "27-0-1", "27 - 5 - 1", "27-5-1-"])
def test_bad_names_are_quoted(bad):
    with pytest.raises(ValueError, match=f"architecture {bad!r}"):
        Architecture.parse(bad)


def test_a_non_string_name_is_refused():
    with pytest.raises(ValueError, match="architecture 27"):
        Architecture.parse(27)  # type: ignore[arg-type]


def test_class_codes():
    assert class_codes(2, 1).tolist() == [[0.0], [1.0]]
    c = class_codes(3, 2)
    d = np.linalg.norm(c[:, None] - c[None], axis=2)
    assert np.allclose(d[~np.eye(3, dtype=bool)], np.sqrt(3))  # three equidistant directions
    assert class_codes(3, 3).tolist() == np.eye(3).tolist()
    with pytest.raises(ValueError, match="no output coding for 3 classes on 1 outputs"):
        class_codes(3, 1)


# ---------------------------------------------------------------------- numerics
def test_jacobian_equals_finite_differences():
    rng = np.random.default_rng(1)
    sizes = (4, 5, 3, 2)
    theta = rng.normal(size=Architecture(sizes).n_weights)
    x, t = rng.normal(size=(7, 4)), rng.normal(size=(7, 2))
    _, jac = _residual_and_jacobian(theta, sizes, x, t)
    num = np.empty_like(jac)
    for p in range(theta.size):
        d = np.zeros_like(theta)
        d[p] = 1e-6
        num[:, p] = (
            _residual_and_jacobian(theta + d, sizes, x, t)[0] - _residual_and_jacobian(theta - d, sizes, x, t)[0]
        ) / 2e-6
    assert np.abs(jac - num).max() < 1e-7


def test_hidden_layers_are_sigmoid_and_the_output_linear():
    w = (np.array([[2.0]]), np.array([[3.0]]))
    b = (np.array([-1.0]), np.array([0.5]))
    y = _forward(np.array([[0.25]]), w, b)[-1]
    assert y[0, 0] == pytest.approx(3.0 / (1.0 + np.exp(-(2.0 * 0.25 - 1.0))) + 0.5)


def _teacher(sizes, n, seed):
    rng = np.random.default_rng(seed)
    w, b = _unpack(rng.normal(0.0, 1.5, Architecture(sizes).n_weights), sizes)
    x = rng.uniform(-1.0, 1.0, (n, sizes[0]))
    return x, _forward(x, w, b)[-1], (w, b)


def test_lm_recovers_a_known_small_network():
    x, y, (w, b) = _teacher((3, 4, 1), 200, seed=2)
    net, report = train_network(
        "3-4-1",
        x,
        np.zeros(len(x), dtype=int),
        classes=("a", "b"),
        targets=y,
        settings=LMSettings(validation_fraction=0.0, epochs=500, restarts=3, seed=0),
    )
    assert report.train_mse < 1e-12
    assert np.abs(net.forward(x) - y).max() < 1e-5 * np.ptp(y)
    fresh = np.random.default_rng(9).uniform(-1.0, 1.0, (500, 3))
    assert np.abs(net.forward(fresh) - _forward(fresh, w, b)[-1]).max() < 1e-4 * np.ptp(y)  # the function itself


def test_our_lm_and_minpacks_converge_to_the_same_weights():
    sizes = (2, 3, 1)
    rng = np.random.default_rng(5)
    teacher = rng.normal(0.0, 1.5, Architecture(sizes).n_weights)
    x = rng.uniform(-1.0, 1.0, (60, 2))
    w, b = _unpack(teacher, sizes)
    y = _forward(x, w, b)[-1]
    theta0 = teacher + rng.normal(0.0, 0.1, teacher.size)  # in the teacher's basin

    def residual(th):
        return _residual_and_jacobian(th, sizes, x, y)[0]

    def jacobian(th):
        return _residual_and_jacobian(th, sizes, x, y)[1]

    fit = least_squares(residual, theta0, jac=jacobian, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    ours, report = _lm(theta0, sizes, x, y, x[:0], y[:0], LMSettings(validation_fraction=0.0, min_grad=1e-14))
    assert report.train_mse < 1e-20 and 2 * fit.cost / y.size < 1e-20
    assert np.abs(fit.x - teacher).max() < 1e-6 and np.abs(ours - teacher).max() < 1e-6


def test_training_classifies_separable_classes():
    rng = np.random.default_rng(3)
    centres = np.array([[2.0, 0.0, 0.0, 1.0], [-2.0, 0.0, 1.0, 0.0], [0.0, 2.5, -1.0, 0.0]])
    labels = rng.integers(0, 3, 300)
    x = centres[labels] + rng.normal(0.0, 0.4, (300, 4))
    net, report = train_network("4-5-2", x, labels, classes=("x", "y", "z"), settings=LMSettings(seed=1))
    assert (net.predict(x) == labels).mean() > 0.99
    assert report.stop in ("validation", "min_grad", "goal", "mu_max", "epochs") and report.validation_mse is not None
    cls, conf = net.decide(net.forward(x))
    assert ((conf >= 0.5) & (conf <= 1.0)).all() and (cls == net.predict(x)).all()


def test_training_refuses_mismatched_inputs_and_labels():
    x = np.zeros((10, 5))
    with pytest.raises(ValueError, match="a 27-6-4-1 network takes 27 features; x has shape \\(10, 5\\)"):
        train_network("27-6-4-1", x, np.zeros(10, dtype=int), classes=("a", "b"))
    with pytest.raises(ValueError, match="labels must be class indices in \\[0, 1\\], got \\[0, 2\\]"):
        train_network("5-2-1", x, np.array([0, 2] * 5), classes=("a", "b"))
    with pytest.raises(ValueError, match="architecture '5-2-'"):
        train_network("5-2-", x, np.zeros(10, dtype=int), classes=("a", "b"))
    with pytest.raises(ValueError, match="restarts must be an integer >= 1, got 0"):
        LMSettings(restarts=0)


# ---------------------------------------------------------------------- files
def _small_net() -> BPNetwork:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(40, 3))
    return train_network("3-4-2-1", x, (x[:, 0] > 0).astype(int), classes=("no", "yes"), metadata={"task": "t"})[0]


def test_a_saved_network_loads_to_the_same_outputs(tmp_path):
    net = _small_net()
    path = net.save(tmp_path / "net.npz")
    again = BPNetwork.load(path, architecture="3-4-2-1", classes=("no", "yes"))
    x = np.random.default_rng(1).normal(size=(20, 3))
    assert np.array_equal(again.forward(x), net.forward(x))
    assert again.metadata["task"] == "t" and again.classes == ("no", "yes")


def test_loading_refuses_another_architecture_or_file(tmp_path):
    path = _small_net().save(tmp_path / "net.npz")
    with pytest.raises(BPNetworkError, match="holds a 3-4-2-1 network; expected 3-5-1"):
        BPNetwork.load(path, architecture="3-5-1")
    with pytest.raises(BPNetworkError, match="holds classes \\['no', 'yes'\\]; expected \\['a', 'b'\\]"):
        BPNetwork.load(path, classes=("a", "b"))
    with pytest.raises(ValueError, match="architecture '3-5-'"):
        BPNetwork.load(path, architecture="3-5-")
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(BPNetworkError, match="is not a network file"):
        BPNetwork.load(other)
    with pytest.raises(BPNetworkError, match="is not a network file"):
        BPNetwork.load(tmp_path / "missing.npz")


def test_a_network_checks_its_input_width():
    with pytest.raises(ValueError, match="a 3-4-2-1 network takes \\(n, 3\\) inputs, got shape \\(2, 4\\)"):
        _small_net().forward(np.zeros((2, 4)))


def test_confusion_table_has_the_form_of_tables_5_to_7():
    table = confusion_table([0, 0, 0, 1, 2, 2], [0, 0, 1, 1, 2, 0], ["x", "z", "y"])
    assert table["x"] == {"samples": 3, "predicted": {"x": 2, "z": 1, "y": 0}, "accuracy": pytest.approx(2 / 3)}
    assert table["y"]["accuracy"] == 0.5 and table["z"]["accuracy"] == 1.0

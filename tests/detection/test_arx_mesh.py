"""The ARX extension of the externally-dependent AR model: the gears' mesh harmonics as exogenous regressors."""

from __future__ import annotations

import numpy as np
import pytest

from detection.arx import (
    ARDetector,
    ExternallyDependentAR,
    MeshRegressors,
    _every_sample_errors,
    decimate,
    select_order,
)

N = 160.0  # the iiwa's gear ratio
FS, FACTOR = 500.0, 5


def _speed_profile(n_raw: int, seed: int) -> np.ndarray:
    """A raw position series at 500 Hz whose speed wanders between -2 and 2 rad/s (the tone sweeps 0-100 Hz)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_raw) / FS
    v = 2.0 * np.sin(2 * np.pi * 0.07 * t + rng.uniform(0, 2 * np.pi)) * (0.6 + 0.4 * np.sin(2 * np.pi * 0.31 * t))
    return np.cumsum(v) / FS


def _arx_series(q_raw: np.ndarray, mesh: MeshRegressors, b: np.ndarray, noise: float, seed: int):
    """tau at 100 Hz from a known ARX: tau[t] = -(a1 + a1' qn) tau[t-1] - a2 tau[t-2] + sum_j b_j . u[t-j] + w."""
    q = decimate(q_raw, FACTOR)
    u = decimate(mesh.raw(q_raw), FACTOR)
    qn = (q - q.min()) / (q.max() - q.min())
    rng = np.random.default_rng(seed)
    tau = np.zeros(q.size)
    for t in range(max(2, mesh.lags - 1), q.size):  # a recursion: the one loop that defines the test's truth
        exo = sum(u[t - j] @ b[j] for j in range(mesh.lags))
        tau[t] = -(-1.2 + 0.2 * qn[t]) * tau[t - 1] - 0.5 * tau[t - 2] + exo + noise * rng.standard_normal()
    return q, tau, u


def test_the_arx_recovers_known_coefficients_and_the_plain_ar_cannot() -> None:
    mesh = MeshRegressors(ratio=N, lags=3)
    q_raw = _speed_profile(60_000, 0)
    b = np.array([[0.30, -0.10], [0.15, 0.20], [-0.05, 0.08]])
    q, tau, u = _arx_series(q_raw, mesh, b, 0.01, 1)
    model = ExternallyDependentAR.fit(q, tau, na=2, pa=1, mesh=mesh, mesh_inputs=u)
    # a_i(q) = a_{i,0} + a_{i,1} qn (the power series' k! is 1 for k <= 1)
    np.testing.assert_allclose(model.projection, [[-1.2, 0.2], [0.5, 0.0]], atol=0.02)
    np.testing.assert_allclose(model.mesh_coefficients, b, atol=0.01)
    assert model.sigma_nm == pytest.approx(0.01, rel=0.1)
    np.testing.assert_allclose(model.errors(q, tau, u)[10:].std(), 0.01, rtol=0.1)
    plain = ExternallyDependentAR.fit(q, tau, na=2, pa=1)
    assert plain.sigma_nm > 10 * model.sigma_nm  # no position power series follows a tone of 2 N q
    sel = select_order(q, tau, na_range=(1, 6), pa_range=(0, 3), mesh=mesh, mesh_inputs=u)
    assert (sel.na, sel.pa) == (2, 1)  # BIC, the mesh parameters counted in every model


def test_block_averaged_regressors_stay_linear_on_a_fast_ramp_where_point_regressors_do_not() -> None:
    # the joint speeds up from 0.5 to 2.5 rad/s (a tone of 25-127 Hz against the model's 50 Hz Nyquist rate)
    t = np.arange(10_000) / FS
    q_raw = 0.5 * t + 0.1 * t**2
    tau_raw = 0.8 * np.sin(2 * N * q_raw + 0.7)  # the torque's mesh tone at the raw rate
    mesh = MeshRegressors(ratio=N, lags=1)
    q, tau = decimate(q_raw, FACTOR), decimate(tau_raw, FACTOR)
    averaged = decimate(mesh.raw(q_raw), FACTOR)  # the regressors' block means, as the torque's
    point = mesh.raw(q)  # sin(2 N mean q): not the block mean of the tone at speed
    fit_avg = ExternallyDependentAR.fit(q, tau, na=1, pa=0, mesh=mesh, mesh_inputs=averaged)
    fit_point = ExternallyDependentAR.fit(q, tau, na=1, pa=0, mesh=mesh, mesh_inputs=point)
    assert fit_avg.max_error_nm < 1e-9  # exact: the block mean is linear
    np.testing.assert_allclose(fit_avg.mesh_coefficients[0], [0.8 * np.cos(0.7), 0.8 * np.sin(0.7)], atol=1e-9)
    assert fit_point.sigma_nm > 0.05  # the block mean's gain changes with the speed


@pytest.mark.parametrize("every_sample", [False, True])
def test_the_detector_streams_what_it_was_trained_on(every_sample: bool) -> None:
    mesh = MeshRegressors(ratio=N, lags=2, speed_order=2)
    q_raw = _speed_profile(6_000, 3)
    rng = np.random.default_rng(4)
    tau_raw = 0.4 * np.sin(2 * N * q_raw + 1.0) * (1 + np.abs(np.gradient(q_raw) * FS)) + 0.02 * rng.standard_normal(
        q_raw.size
    )
    det = ARDetector.train(
        q_raw, tau_raw, na=2, pa=1, mesh_ratio=N, mesh_lags=2, mesh_speed_order=2, every_sample=every_sample
    )
    assert det.model.mesh == mesh
    whole = {"joint_pos": q_raw[:, None], "joint_torque": tau_raw[:, None]}
    det.update(whole, {"time_s": (q_raw.size - 1) / FS})
    batch = det.errors_nm.copy()
    det.reset()
    chunks = []
    for i in range(0, q_raw.size, 7):  # seven samples per step: blocks and speeds across the steps' edges
        j = min(i + 7, q_raw.size)
        det.update({"joint_pos": q_raw[i:j, None], "joint_torque": tau_raw[i:j, None]}, {"time_s": (j - 1) / FS})
        chunks.append(det.errors_nm.copy())
    np.testing.assert_allclose(np.concatenate(chunks), batch, atol=1e-12)
    if every_sample:
        np.testing.assert_allclose(batch, _every_sample_errors(det.model, q_raw, tau_raw, FACTOR), atol=1e-12)
    else:
        u = decimate(mesh.raw(q_raw), FACTOR)
        np.testing.assert_allclose(
            batch, det.model.errors(decimate(q_raw, FACTOR), decimate(tau_raw, FACTOR), u), atol=1e-12
        )
    # the extension helps on its own tone: the plain AR on the same series errs more
    plain = ARDetector.train(q_raw, tau_raw, na=2, pa=1, every_sample=every_sample)
    assert det.model.sigma_nm < 0.5 * plain.model.sigma_nm


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"ratio": 0.0}, "ratio must be a positive number"),
        ({"ratio": N, "harmonics": ()}, "harmonics must be a non-empty sequence"),
        ({"ratio": N, "harmonics": (2, 2)}, r"harmonics must be distinct, got \(2, 2\)"),
        ({"ratio": N, "harmonics": (0,)}, r"harmonics\[0\]"),
        ({"ratio": N, "lags": 0}, "lags"),
        ({"ratio": N, "speed_order": -1}, "speed_order"),
    ],
)
def test_bad_mesh_settings_name_themselves(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        MeshRegressors(**kwargs)


def test_a_mesh_model_needs_its_inputs() -> None:
    mesh = MeshRegressors(ratio=N, lags=1)
    q_raw = _speed_profile(3_000, 5)
    q, tau = decimate(q_raw, FACTOR), decimate(np.sin(2 * N * q_raw), FACTOR)
    with pytest.raises(ValueError, match="needs mesh_inputs"):
        ExternallyDependentAR.fit(q, tau, na=1, pa=0, mesh=mesh)
    with pytest.raises(ValueError, match="mesh_inputs must be"):
        ExternallyDependentAR.fit(q, tau, na=1, pa=0, mesh=mesh, mesh_inputs=np.zeros((3, 2)))

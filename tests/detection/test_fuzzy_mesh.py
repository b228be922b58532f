"""The Takagi-Sugeno system's consequent-only regressors (the gears' mesh harmonics): it fits a TS function
plus a tone that no premise follows, and the detector streams what it was trained on."""

from __future__ import annotations

import numpy as np
import pytest
import threadpoolctl

from detection import FuzzyDetector, TakagiSugeno, grid_premises
from detection.arx import MeshRegressors
from detection.fuzzy import _memberships, _rule_strengths

N = 160.0  # the iiwa's gear ratio
LO, HI = np.array([-0.01, -2.0, -5.0]), np.array([0.01, 2.0, 5.0])  # rad, rad/s, Nm


@pytest.fixture(autouse=True)
def _one_blas_thread():
    with threadpoolctl.threadpool_limits(1, user_api="blas"):
        yield


def _case(n: int, seed: int):
    """Inputs (with the cube's corners), a joint position sweeping fast, and a grid TS function plus a tone."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(0.0, 1.0, (n, 3))
    u[:8] = np.array(np.meshgrid([0.0, 1.0], [0.0, 1.0], [0.0, 1.0])).reshape(3, -1).T
    x = LO + u * (HI - LO)
    consequents = rng.normal(0.0, 1.0, (27, 4))
    w = _rule_strengths(_memberships(u, grid_premises(3)))
    ts = np.sum(w / w.sum(axis=1, keepdims=True) * (np.column_stack([np.ones(n), u]) @ consequents.T), axis=1)
    q = np.cumsum(rng.uniform(-2.0, 2.0, n)) / 500.0
    tone = 0.6 * np.sin(2 * N * q + 0.4)
    return x, q, ts, tone


def test_the_consequent_regressors_fit_a_ts_function_plus_a_tone() -> None:
    x, q, ts, tone = _case(6000, 0)
    z = MeshRegressors(ratio=N, lags=1).raw(q)
    with_tone = TakagiSugeno(epochs=0).fit(x, ts + tone, z)
    assert with_tone.consequents_.shape == (27, 6)  # 1 + 3 inputs + sine and cosine, in every rule; 27 rules
    assert with_tone.premises_.shape == (3, 3, 3)  # the premises see the three inputs only
    np.testing.assert_allclose(with_tone.predict(x, z), ts + tone, atol=1e-8)
    plain = TakagiSugeno(epochs=0).fit(x, ts + tone)
    assert np.sqrt(np.mean((plain.predict(x) - ts - tone) ** 2)) > 0.3  # the tone's rms is 0.42
    with pytest.raises(ValueError, match="fitted with 2 consequent regressors"):
        with_tone.predict(x)
    with pytest.raises(ValueError, match="Z must be"):
        with_tone.predict(x, z[:, :1])


def test_the_fuzzy_detector_with_the_mesh_streams_what_it_was_trained_on() -> None:
    x, q, ts, tone = _case(3000, 1)
    y = ts + tone
    free = np.zeros(y.size, bool)
    free[: y.size // 2] = True
    det = FuzzyDetector.train(
        x[:, 0],
        x[:, 1],
        x[:, 2],
        y,
        contact_free=free,
        model=TakagiSugeno(epochs=2),
        joint_position_rad=q,
        mesh_ratio=N,
    )
    assert det.mesh == MeshRegressors(ratio=N, lags=1)
    plain = FuzzyDetector.train(x[:, 0], x[:, 1], x[:, 2], y, contact_free=free, model=TakagiSugeno(epochs=2))
    assert det.threshold_nm < 0.5 * plain.threshold_nm
    # q_e = q_cmd - q: the observation carries q and q_cmd = q + q_e
    obs = {
        "joint_pos": q[:, None],
        "joint_pos_cmd": (q + x[:, 0])[:, None],
        "joint_vel_cmd": x[:, 1:2],
        "joint_torque": x[:, 2:3],
    }
    det.update(obs, {"time_s": (q.size - 1) / 500.0})
    np.testing.assert_allclose(det.estimates_nm, det.model.predict(x, det.mesh.raw(q)), atol=1e-9)
    with pytest.raises(ValueError, match="needs joint_position_rad"):
        FuzzyDetector.train(x[:, 0], x[:, 1], x[:, 2], y, contact_free=free, model=TakagiSugeno(epochs=0), mesh_ratio=N)


def test_joined_runs_start_the_speed_afresh_at_each_series_start() -> None:
    x, q, ts, tone = _case(2000, 2)
    q = q.copy()
    q[1000:] += 0.5  # a second run starting half a radian away: no speed across the join
    y = ts + tone
    free = np.zeros(y.size, bool)
    free[:600] = free[1000:1600] = True
    kwargs = {"contact_free": free, "joint_position_rad": q, "mesh_ratio": N, "mesh_speed_order": 1}
    inputs = (x[:, 0], x[:, 1], x[:, 2], y)
    det = FuzzyDetector.train(*inputs, model=TakagiSugeno(epochs=0), series_starts=[1000], **kwargs)
    mesh = MeshRegressors(ratio=N, lags=1, speed_order=1)
    z = np.concatenate([mesh.raw(q[:1000]), mesh.raw(q[1000:])])
    assert np.abs(z[:, 2:]).max() < 5.0  # the speed terms stay of the order of the speed (v = 0 at each start)
    assert np.abs(mesh.raw(q)[:, 2:]).max() > 100.0  # across the join: a 0.5 rad jump in one sample
    reference = TakagiSugeno(epochs=0).fit(np.column_stack([x[:, 0], x[:, 1], x[:, 2]]), y, z)
    np.testing.assert_array_equal(det.model.consequents_, reference.consequents_)
    for bad in ([2000], [-1], [0.5]):
        with pytest.raises(ValueError, match="series_starts must be sample indices"):
            FuzzyDetector.train(x[:, 0], x[:, 1], x[:, 2], y, model=TakagiSugeno(epochs=0), series_starts=bad, **kwargs)

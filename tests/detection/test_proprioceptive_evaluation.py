"""detection.proprioceptive_evaluation: the observer's gain chosen on training runs, and the detection-time
measure, on synthetic joint streams of the iiwa at rest (no simulation)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from detection.proprioceptive_evaluation import (
    Run,
    choose_observer_gain,
    detection_time_s,
    extreme_value_factor,
    first_order_ramp_delay_s,
)

FS = 500.0


def _run(name: str, tau_ext: np.ndarray, *, seed: int, noise_nm: float = 0.03) -> Run:
    """Joint 1 of the iiwa held at rest, its torque sensor reading the contact torque plus white noise.

    At rest (``dq = 0``) the momentum observer's residual is the measured torque through
    ``K_O / (s + K_O)`` (with its sign), so its noise grows with ``K_O`` and its lag falls.
    """
    n = tau_ext.size
    rng = np.random.default_rng(seed)
    q = np.tile(np.array([0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0]), (n, 1))
    tau = np.zeros((n, 7))
    tau[:, 0] = tau_ext + noise_nm * rng.standard_normal(n)
    zeros = np.zeros((n, 7))
    return Run(
        name=name,
        time_s=np.arange(n) / FS,
        joint_pos=q,
        joint_vel=zeros,
        joint_torque=tau,
        joint_pos_cmd=q,
        joint_vel_cmd=zeros,
        tau_ext_nm=tau_ext,
        accel_radps2=np.zeros(n),
        touch_times_s=(),
        sample_rate_hz=FS,
        tare_nm=0.0,
    )


def _ramps(n: int, onsets_s: list[float], slope_nm_per_s: float, span_s: float = 0.2) -> np.ndarray:
    t = np.arange(n) / FS
    out = np.zeros(n)
    for on in onsets_s:
        inside = (t >= on) & (t < on + span_s)
        out[inside] = slope_nm_per_s * (t[inside] - on + 1.0 / FS)
    return out


def test_the_gain_is_chosen_on_the_training_touches_and_each_threshold_on_the_free_run():
    n = 2000
    free = _run("train_free", np.zeros(n), seed=0)
    touched = _run("train_touched", _ramps(n, [0.8, 2.4], 40.0), seed=1)
    gains = (10.0, 40.0, 160.0)
    det, table = choose_observer_gain(free, touched, None, gains)
    rows = table["candidates"]
    assert [r["gain_per_s"] for r in rows] == list(gains)
    assert table["chosen_by"] == "training touches" and det.gain_per_s == table["gain_per_s"]
    # each threshold is that gain's largest |r| on the free run: the integrated noise, larger at a higher gain
    thresholds = [r["threshold_nm"] for r in rows]
    assert thresholds == sorted(thresholds) and thresholds[0] > 0.0
    assert all(r["touches"] == 2 and r["detected"] == 2 for r in rows)
    # the kept gain: all touches detected, the smallest median detection time (the smaller gain on ties)
    best = min(rows, key=lambda r: (-r["detected"], r["median_detection_ms"], r["gain_per_s"]))
    assert det.gain_per_s == best["gain_per_s"]
    assert float(det.threshold_nm[0]) == best["threshold_nm"]
    # a 40 Nm/s ramp through K/(s + K) at K = 10 /s lags by about 1/K = 100 ms: the slowest
    assert rows[0]["median_detection_ms"] > max(r["median_detection_ms"] for r in rows[1:])


def test_the_detection_time_runs_from_the_onset_to_the_first_sample_at_the_threshold():
    t = np.arange(100) / FS
    v = np.where(t >= 0.05, 10.0 * (t - 0.05), 0.0)  # 10 Nm/s from 50 ms
    assert detection_time_s(t, v, 0.099, 0.05) == pytest.approx(0.01)  # 0.1 Nm at 60 ms: the 5th sample on
    assert detection_time_s(t, -v, 0.099, 0.05) == pytest.approx(0.01)  # |value|
    assert math.isinf(detection_time_s(t, v, 5.0, 0.05))  # never within the window: a miss


def test_with_several_training_runs_each_threshold_is_the_largest_over_the_free_ones_and_all_touches_count():
    n = 1500
    free_a, free_b = _run("train_free", np.zeros(n), seed=0), _run("train_free_2", np.zeros(n), seed=2, noise_nm=0.06)
    touched_a = _run("train_touched", _ramps(n, [0.8], 40.0), seed=1)
    touched_b = _run("train_touched_2", _ramps(n, [1.2, 2.2], 40.0), seed=3)
    gains = (20.0, 80.0)
    _, one_a = choose_observer_gain(free_a, touched_a, None, gains)
    _, one_b = choose_observer_gain(free_b, touched_a, None, gains)
    det, both = choose_observer_gain([free_a, free_b], [touched_a, touched_b], None, gains)
    for row, ra, rb in zip(both["candidates"], one_a["candidates"], one_b["candidates"], strict=True):
        assert row["threshold_nm"] == max(ra["threshold_nm"], rb["threshold_nm"])
        assert row["touches"] == 3  # one touch in the first touched run, two in the second
    kept = next(r for r in both["candidates"] if r["gain_per_s"] == det.gain_per_s)
    assert float(det.threshold_nm[0]) == kept["threshold_nm"]
    assert both["candidates"][0]["threshold_nm"] > one_a["candidates"][0]["threshold_nm"]  # run b is noisier
    # the same threshold, scaled: the factor of the extreme-value rule multiplies every gain's largest |r|
    _, scaled = choose_observer_gain([free_a, free_b], [touched_a, touched_b], None, gains, threshold_factor=1.5)
    for row, base in zip(scaled["candidates"], both["candidates"], strict=True):
        assert row["threshold_nm"] == pytest.approx(1.5 * base["threshold_nm"], rel=1e-12)
    with pytest.raises(ValueError, match="Run"):
        choose_observer_gain([], touched_a, None, gains)


def test_the_extreme_value_factor_is_the_ratio_of_two_gaussian_tail_levels():
    from scipy.stats import norm

    factor = extreme_value_factor(35_000, sample_rate_hz=500.0, operation_h=8.0)
    expected = norm.isf(0.5 / (8 * 3600 * 500.0)) / norm.isf(0.5 / 35_000)
    assert factor == pytest.approx(expected, rel=1e-12)
    assert factor == pytest.approx(1.289, abs=1e-3)
    # more training samples, or a shorter motion to bound, need less of a factor; never below 1
    assert extreme_value_factor(70_000, sample_rate_hz=500.0, operation_h=8.0) < factor
    assert extreme_value_factor(35_000, sample_rate_hz=500.0, operation_h=1.0) < factor
    assert extreme_value_factor(10**9, sample_rate_hz=500.0, operation_h=1e-3) == 1.0
    for bad in ({"n_train": 1}, {"sample_rate_hz": 0.0}, {"operation_h": -1.0}):
        kwargs = {"n_train": 35_000, "sample_rate_hz": 500.0, "operation_h": 8.0} | bad
        with pytest.raises(ValueError, match=next(iter(bad))):
            extreme_value_factor(kwargs.pop("n_train"), **kwargs)


def test_the_scaled_largest_of_gaussian_noise_bounds_a_much_longer_run_where_the_largest_alone_does_not():
    rng = np.random.default_rng(7)
    n, long_n = 2_000, 200_000  # a 4 s "training run" and a 400 s motion at 500 Hz
    factor = extreme_value_factor(n, sample_rate_hz=500.0, operation_h=long_n / 500.0 / 3600.0)
    raw = scaled = 0
    for _ in range(40):
        largest = np.abs(rng.standard_normal(n)).max()
        long_max = np.abs(rng.standard_normal(long_n)).max()
        raw += long_max > largest
        scaled += long_max > factor * largest
    assert raw >= 36  # the paper's rule: a run 100 times longer exceeds it almost always (100 / 101)
    assert scaled <= 20  # the factor puts it at the long run's typical largest value


def test_the_first_order_filter_on_a_ramp_reaches_the_threshold_when_the_closed_form_says():
    k, rise, thr = 25.0, 40.0, 0.21
    h = 1e-5
    t = np.arange(0.0, 0.2, h)
    r = np.zeros_like(t)
    for i in range(1, t.size):  # K / (s + K) of the ramp, integrated finely
        r[i] = r[i - 1] + h * k * (rise * t[i - 1] - r[i - 1])
    simulated = t[np.argmax(r >= thr)]
    delay = first_order_ramp_delay_s(thr, k, rise)
    assert delay == pytest.approx(simulated, abs=2e-4)
    # K t small: sqrt(2 thr / (K rise)); the residual's noise grows as K, so the threshold's ratio to K fixes it
    assert first_order_ramp_delay_s(thr / 100.0, k / 100.0, rise) == pytest.approx(
        math.sqrt(2 * thr / (k * rise)), rel=0.01
    )
    with pytest.raises(ValueError, match="rise_nm_per_s"):
        first_order_ramp_delay_s(thr, k, 0.0)


def test_the_settings_keep_the_structure_as_a_checked_hashable_spec() -> None:
    from detection.proprioceptive_evaluation import EvaluationSettings
    from envs.world.structure import StructureSpec

    settings = EvaluationSettings(structure={"gear_error": False})
    assert settings.structure == StructureSpec(gear_error=False)
    hash(settings)  # frozen and hashable: the mapping is not kept
    assert EvaluationSettings().structure == StructureSpec()
    with pytest.raises(ValueError, match="gear_eror"):
        EvaluationSettings(structure={"gear_eror": False})


@pytest.mark.parametrize(
    ("field", "bad", "message"),
    [
        ("mesh_lags", 0, r"mesh_lags: lags must be an integer >= 1, got 0"),
        ("mesh_harmonics", (0,), r"mesh_harmonics: harmonics\[0\] must be an integer >= 1, got 0"),
        ("mesh_speed_order", -1, r"mesh_speed_order: speed_order must be an integer in \[0, 12\], got -1"),
    ],
)
def test_bad_mesh_settings_are_refused_naming_the_field(field: str, bad: object, message: str) -> None:
    from detection.proprioceptive_evaluation import EvaluationSettings

    with pytest.raises(ValueError, match=message):
        EvaluationSettings(**{field: bad})

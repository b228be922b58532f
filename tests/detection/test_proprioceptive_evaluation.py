"""detection.proprioceptive_evaluation: the observer's gain chosen on training runs, and the detection-time
measure, on synthetic joint streams of the iiwa at rest (no simulation)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from detection.proprioceptive_evaluation import Run, choose_observer_gain, detection_time_s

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

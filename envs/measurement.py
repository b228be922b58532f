"""Measure one scripted impact: onset, peak force, contact duration, dominant IMU frequency.

:func:`measure_impact` runs one ImpactProtocol episode under the scripted controller and measures
its first impact (:class:`ImpactMeasurement`); ``scripts.benchmark`` prints these figures per
material next to the closed-form values of docs/physics.md section 6.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np

import envs

__all__ = ["ImpactMeasurement", "dominant_frequency_hz", "measure_impact"]

IMU_RATE_HZ = 10_000.0  # IMU paper Sec. IV, the env's ImuSpec


@dataclass(frozen=True, kw_only=True)
class ImpactMeasurement:
    """What one protocol episode showed.

    Attributes:
        material: the target.
        onset_s: time of the first contact force, s (inf: none).
        peak_force_n: peak force up to the end of the control step in which the first continuous
            contact ends (the env's 25 us grid; on metal this includes the tool's chatter hit, which
            follows within the same millisecond), N.
        episode_peak_force_n: peak over the whole episode (re-contacts, the pressed phase), N.
        contact_duration_s: length of the first continuous contact, s.
        dominant_freq_hz: strongest frequency (5 Hz-5 kHz) of the accelerometer in the 200 ms after
            the onset, with the 50 ms before the onset (gravity, rigid motion) subtracted, Hz.
        sim_s: simulated time, s.
        wall_s: wall time of the stepping loop, s.
    """

    material: str
    onset_s: float
    peak_force_n: float
    episode_peak_force_n: float
    contact_duration_s: float
    dominant_freq_hz: float
    sim_s: float
    wall_s: float

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall second."""
        return self.sim_s / self.wall_s

    def to_dict(self) -> dict[str, Any]:
        """JSON-simple dict."""
        d = asdict(self)
        d["real_time_factor"] = self.real_time_factor
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def dominant_frequency_hz(acc: np.ndarray, onset_index: int, rate_hz: float = IMU_RATE_HZ) -> float:
    """Dominant frequency of an accelerometer stream (n, 3) after a known onset sample.

    The mean of the 50 ms before the onset is removed, a Hann-windowed 200 ms after it is
    transformed per axis, and the summed power's peak between 5 Hz and 5 kHz is returned (with
    parabolic interpolation between bins).
    """
    before = acc[max(onset_index - int(0.05 * rate_hz), 0) : onset_index]
    window = acc[onset_index : onset_index + int(0.2 * rate_hz)]
    if before.shape[0] == 0 or window.shape[0] < 16:
        return math.nan
    x = (window - before.mean(axis=0)) * np.hanning(window.shape[0])[:, None]
    power = (np.abs(np.fft.rfft(x, axis=0)) ** 2).sum(axis=1)
    freqs = np.fft.rfftfreq(window.shape[0], 1.0 / rate_hz)
    band = np.flatnonzero((freqs >= 5.0) & (freqs <= 5000.0))
    k = band[np.argmax(power[band])]
    if 0 < k < power.size - 1:
        a, b, c = np.log(power[k - 1 : k + 2] + 1e-300)
        curvature = a - 2 * b + c
        # A true peak is concave (curvature < 0) and moves by at most half a bin.
        shift = min(max(0.5 * (a - c) / curvature, -0.5), 0.5) if curvature < 0 else 0.0
        return float(freqs[k] + shift * (freqs[1] - freqs[0]))
    return float(freqs[k])


def measure_impact(env: gym.Env, *, seed: int, options: dict[str, Any] | None = None) -> ImpactMeasurement:
    """Run one protocol episode of ``env`` (an ImpactProtocol-v0) and measure its first impact."""
    obs, info = env.reset(seed=seed, options=options)
    ctrl = envs.ProtocolController(env)
    acc, force, running_peak = [obs["imu_acc"]], [info["contact_force_n"]], [info["peak_force_n"]]
    start = time.perf_counter()
    truncated = False
    while not truncated:
        obs, _, _, truncated, info = env.step(ctrl.act(obs, info))
        acc.append(obs["imu_acc"])
        force.append(info["contact_force_n"])
        running_peak.append(info["peak_force_n"])
    wall = time.perf_counter() - start
    a = np.concatenate(acc).reshape(-1, 3)
    f = np.concatenate(force)
    touching = np.flatnonzero(f > 0.0)
    if touching.size == 0:
        return ImpactMeasurement(
            material=info["material"],
            onset_s=math.inf,
            peak_force_n=0.0,
            episode_peak_force_n=0.0,
            contact_duration_s=0.0,
            dominant_freq_hz=math.nan,
            sim_s=info["time_s"],
            wall_s=wall,
        )
    first = touching[0]
    per_step = f.size // len(force)  # IMU samples per control step
    gaps = np.flatnonzero(f[first:] <= 0.0)
    end = first + (gaps[0] if gaps.size else f.size - first)
    return ImpactMeasurement(
        material=info["material"],
        onset_s=float(info["onset_time_s"]),
        # The env's running peak (on the 25 us grid) once the first contact is over.
        peak_force_n=float(running_peak[min((end - 1) // per_step, len(running_peak) - 1)]),
        episode_peak_force_n=float(info["peak_force_n"]),
        contact_duration_s=(end - first) / IMU_RATE_HZ,
        dominant_freq_hz=dominant_frequency_hz(a, first),
        sim_s=float(info["time_s"]),
        wall_s=wall,
    )

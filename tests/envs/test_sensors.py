"""Sensor chains: rest readings, noise density, anti-alias filter, clipping, quantisation, rates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.world.sensors import G0, ImuSpec, JointSensors, JointSensorSpec, MemsChannels

BIN = 25e-6


def _channels(rate: float = 10_000.0, aaf: float = 1962.0, noise: float = 70e-6 * G0) -> MemsChannels:
    spec = ImuSpec()
    return MemsChannels(
        bin_dt_s=BIN,
        sample_rate_hz=rate,
        aaf_cutoff_hz=aaf,
        full_scale=np.full(3, spec.accel_range_g * G0),
        lsb=np.full(3, spec.accel_lsb_mps2),
        noise_density=np.full(3, noise),
        block_bins=40,
    )


def _run(ch: MemsChannels, signal_fn, blocks: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(blocks):
        t = (k * 40 + np.arange(1, 41)) * BIN
        out.append(ch.process(signal_fn(t), rng))
    return np.vstack(out)


def test_rest_reading_and_noise_density() -> None:
    ch = _channels()
    g = np.array([0.0, 0.0, G0])
    ch.reset(initial=g)
    y = _run(ch, lambda t: np.tile(g, (t.size, 1)), blocks=2000)
    assert y.shape == (20000, 3)
    assert np.abs(y.mean(axis=0) - g).max() < 1e-3
    # White noise of density nd through a 2nd-order Butterworth: RMS = nd * sqrt(1.11 * f_c).
    expected = 70e-6 * G0 * math.sqrt(1.1107 * 1962.0)
    assert y.std(axis=0) == pytest.approx(np.full(3, expected), rel=0.05)


def test_sine_below_the_filter_passes_with_its_amplitude() -> None:
    ch = _channels(noise=0.0)
    y = _run(ch, lambda t: np.stack([3.0 * np.sin(2 * np.pi * 120.0 * t)] * 3, axis=1), blocks=1000)
    spectrum = np.abs(np.fft.rfft(y[:, 0])) * 2 / y.shape[0]
    freqs = np.fft.rfftfreq(y.shape[0], 1e-4)
    assert freqs[spectrum.argmax()] == pytest.approx(120.0, abs=0.5)
    assert spectrum.max() == pytest.approx(3.0, rel=0.01)


def test_anti_alias_filter_attenuates_above_cutoff() -> None:
    ch = _channels(noise=0.0)
    y = _run(ch, lambda t: np.stack([np.sin(2 * np.pi * 8000.0 * t)] * 3, axis=1), blocks=500)
    # 8 kHz is 12 dB/octave above 1962 Hz: about -24 dB; it aliases to 2 kHz at 10 kHz sampling.
    assert np.abs(y[1000:, 0]).max() < 0.1


def test_clipping_and_quantisation() -> None:
    ch = _channels(noise=0.0)
    spec = ImuSpec()
    y = _run(ch, lambda t: np.tile([400.0, -400.0, 1.2345], (t.size, 1)), blocks=100)
    full = spec.accel_range_g * G0
    assert y[-1, 0] == pytest.approx(full - spec.accel_lsb_mps2)
    assert y[-1, 1] == pytest.approx(-full)
    steps = y[:, 2] / spec.accel_lsb_mps2
    assert np.allclose(steps, np.round(steps))
    assert spec.accel_lsb_mps2 == pytest.approx(G0 / 2048)  # 2048 LSB/g at +-16 g


@pytest.mark.parametrize(("rate", "expected"), [(10_000.0, 10), (3_200.0, 3.2), (8_000.0, 8)])
def test_any_sample_rate_keeps_its_clock(rate: float, expected: float) -> None:
    ch = _channels(rate=rate, aaf=1000.0, noise=0.0)
    y = _run(ch, lambda t: np.zeros((t.size, 3)), blocks=1000)
    assert y.shape[0] == round(expected * 1000)


def test_bad_specs_are_refused() -> None:
    with pytest.raises(ValueError, match="sample_rate_hz"):
        ImuSpec(sample_rate_hz=50_000.0)
    with pytest.raises(ValueError, match="aaf_cutoff_hz"):
        _channels(aaf=25_000.0)
    with pytest.raises(ValueError, match="signal must have shape"):
        _channels().process(np.zeros((39, 3)), np.random.default_rng(0))


def test_joint_sensors_quantise_bias_and_saturate() -> None:
    spec = JointSensorSpec(torque_noise_nm=0.0, velocity_noise_radps=0.0)
    js = JointSensors(spec, 7)
    rng = np.random.default_rng(1)
    js.reset(rng)
    q = np.linspace(-1, 1, 7)
    tau = np.array([0.0, 1.0, 2.0, 500.0, -500.0, 0.0, 0.0])
    q_m, dq_m, tau_m = js.measure(q, np.full(7, 20.0), tau, rng)
    assert np.abs(q_m - q).max() <= spec.position_resolution_rad / 2 + 1e-15
    assert np.all(dq_m == spec.velocity_range_radps)
    assert tau_m[3] == spec.torque_range_nm and tau_m[4] == -spec.torque_range_nm
    assert np.allclose(tau_m[:3], tau[:3] + js.bias[:3])
    assert np.all(np.abs(js.bias) <= spec.torque_bias_nm)

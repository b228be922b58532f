"""Spectrum features against analytic spectra, and the streaming features against the batch ones."""

from __future__ import annotations

import numpy as np
import pytest

from detection.features import SlidingSpectrum, SpectrumSettings, amplitude_spectra, window_ends

S = SpectrumSettings()


def test_paper_settings_give_bins_up_to_512_hz():
    assert S.bin_hz == pytest.approx(10_000 / 4096)
    assert S.n_bins == 210
    assert S.frequencies_hz[-1] <= 512.0 < S.frequencies_hz[-1] + S.bin_hz
    assert SpectrumSettings(max_freq_hz=1248.0).n_bins == 512  # the paper's "512 inputs"


@pytest.mark.parametrize(("bin_index", "amplitude"), [(5, 1.0), (41, 0.25), (200, 3.0)])
def test_sine_on_a_bin_centre_reads_its_amplitude(bin_index, amplitude):
    t = np.arange(6000) / S.sample_rate_hz
    x = 0.7 + amplitude * np.sin(2 * np.pi * bin_index * S.bin_hz * t + 0.3)
    f, _ = amplitude_spectra(x, S)
    assert f[:, 0] == pytest.approx(0.7, rel=1e-5)
    assert f[:, bin_index] == pytest.approx(amplitude, rel=1e-5)
    others = np.delete(f[0], [0, bin_index])
    assert others.max() < 1e-5 * amplitude


def test_sine_between_bins_leaks_with_the_rectangular_window_closed_form():
    # Half a bin off: the two neighbours read A * 2/pi (Dirichlet kernel at +-1/2 bin, large N).
    k = 40.5
    x = np.sin(2 * np.pi * k * S.bin_hz * np.arange(4100) / S.sample_rate_hz)
    f, _ = amplitude_spectra(x, S)
    # (plus under 1 % from the negative-frequency image of the real sine)
    assert f[0, 40] == pytest.approx(2 / np.pi, rel=1e-2)
    assert f[0, 41] == pytest.approx(2 / np.pi, rel=1e-2)


def test_a_tone_above_512_hz_is_not_a_feature():
    x = np.sin(2 * np.pi * 800.0 * np.arange(8192) / S.sample_rate_hz)
    f, _ = amplitude_spectra(x, S)
    assert f.max() < 0.01


def test_windows_end_on_hop_boundaries_once_full():
    ends = window_ends(4200, S)
    assert ends[0] == 4099 and np.all(np.diff(ends) == 10) and ends[-1] == 4199
    assert window_ends(4099, S).size == 0


def test_streaming_equals_batch_for_any_block_split():
    rng = np.random.default_rng(3)
    x = rng.normal(size=9000) + 5 * np.sin(np.arange(9000) * 0.07)
    batch, ends = amplitude_spectra(x, S)
    stream = SlidingSpectrum(S, refresh_windows=50)  # exact refreshes inside the record as well
    got, pos = [], 0
    for size in rng.integers(1, 10, size=3000):
        block = x[pos : pos + size]
        pos += block.size
        out = stream.push(block)
        if out is not None:  # the features of the last window that ended in this block
            got.append(((pos // 10) * 10 - 1, out.copy()))
        if pos >= x.size:
            break
    by_end = dict(got)
    # Blocks shorter than a hop: every window ends in some block and is returned.
    assert sorted(by_end) == ends[ends < pos].tolist()
    for i, e in enumerate(ends):
        if e in by_end:
            np.testing.assert_allclose(by_end[e], batch[i], rtol=1e-5, atol=1e-6)
    assert stream.samples_seen == pos


def test_bad_settings_and_signals_are_refused():
    with pytest.raises(ValueError, match="max_freq_hz"):
        SpectrumSettings(max_freq_hz=6000.0)
    with pytest.raises(ValueError, match="hop_samples"):
        SpectrumSettings(hop_samples=0)
    with pytest.raises(ValueError, match="unknown spectrum settings"):
        SpectrumSettings.from_dict({"window": 10})
    with pytest.raises(ValueError, match="1-D"):
        amplitude_spectra(np.zeros((10, 3)), S)


def test_a_record_shorter_than_a_window_has_no_features():
    f, ends = amplitude_spectra(np.zeros(100), S)
    assert f.shape == (0, S.n_bins) and ends.size == 0


def test_the_spectrum_detector_runs_this_sliding_dft():
    """One sliding DFT: fed the compensated magnitudes, SlidingSpectrum gives the detector's features (its cycle
    computes them with fused arithmetic, so they agree to rounding)."""
    from detection import SpectrumDetector
    from detection.gravity import compensated_magnitudes, resting_reading

    det = SpectrumDetector.pretrained()
    stream = SlidingSpectrum(det.settings)
    rng = np.random.default_rng(5)
    q = np.array([0.1, -0.4, 0.2, -2.1, 0.1, 1.9, 0.7])
    reading, mags = np.empty(3), np.empty(10)
    compared = 0
    for step in range(4200):
        acc = (np.array([0.2, -0.5, 9.8]) + rng.normal(scale=0.5, size=(10, 3))).astype(np.float32)
        q = q + rng.normal(scale=1e-3, size=7)
        det.update({"imu_acc": acc, "joint_pos": q}, {"time_s": step * 1e-3})
        resting_reading(q, det._chain, 0, reading)  # the detector's chain
        compensated_magnitudes(acc, reading, mags)
        out = stream.push(mags)
        if out is not None:
            np.testing.assert_allclose(out, det.spectrum.features, rtol=1e-9, atol=1e-12)
            compared += 1
    assert compared == 4200 - 409

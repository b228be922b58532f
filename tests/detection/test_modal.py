"""The modal paper's windows, peak-frequency modal estimation and features, on synthetic signals."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from detection.modal import (
    ISOLATION_CLASSES,
    ModalSettings,
    channel_names,
    direction_class,
    estimate_modes,
    feature_count,
    feature_names,
    features,
    group_frequencies,
    impact_window_stop,
    isolation_class,
    peak_prominences,
    select_peaks,
    stack_channels,
    window_ends,
    window_spectra,
)

S = ModalSettings()
RATE = S.sample_rate_hz


def damped_modes(freqs_hz, amplitudes, *, n=1600, onset=400, tau_s=0.06, noise=1e-4, seed=0) -> np.ndarray:
    """``(n, l)`` channels, each a sum of modes ``amplitudes[k, i] e^{-t/tau} sin(2 pi f_i t)`` from ``onset``."""
    rng = np.random.default_rng(seed)
    t = (np.arange(n) - onset) / RATE
    env = np.where(t >= 0, np.exp(-t / tau_s), 0.0)
    modes = env[:, None] * np.sin(2 * np.pi * np.asarray(freqs_hz)[None, :] * t[:, None] + 0.3)  # (n, m)
    return modes @ np.asarray(amplitudes, dtype=float).T + rng.normal(0.0, noise, (n, len(amplitudes)))


# Known modes seen by the default four channels (acc_j2, acc_ee.x, .y, .z) with per-sensor amplitudes.
MODES_HZ = np.array([120.0, 310.0, 520.0, 780.0, 1130.0])
AMPS = np.array(
    [
        [1.0, 0.5, 0.3, 0.2, 0.1],  # joint 2: mostly the low modes
        [0.2, 0.5, 1.0, 0.8, 0.6],
        [0.3, 0.3, 0.3, 0.3, 0.3],
        [0.1, 0.2, 0.4, 0.8, 1.6],  # the nearer sensor: more of the high modes
    ]
)


# ---------------------------------------------------------------------- windows and spectra
def test_window_ends_follow_a_50_percent_overlap():
    assert window_ends(319, S).tolist() == []
    assert window_ends(1000, S).tolist() == [320, 480, 640, 800, 960]
    assert S.cycle_s == pytest.approx(0.05) and S.bin_hz == pytest.approx(10.0)


@pytest.mark.parametrize("onset", [0, 5, 159, 160, 161, 999, 1000, 4321])
def test_the_impact_window_is_the_first_whole_window_with_a_hop_after_the_onset(onset):
    stop = impact_window_stop(onset, S)
    ends = window_ends(onset + 2000, S)
    assert stop in ends.tolist() and stop - onset >= S.hop_samples
    earlier = ends[ends < stop]
    assert earlier.size == 0 or earlier[-1] - onset < S.hop_samples
    with pytest.raises(ValueError, match="after_samples must be an integer in \\[1, 320\\], got 0"):
        impact_window_stop(onset, S, after_samples=0)


@pytest.mark.parametrize("taper", ["hann", "rect"])
def test_a_sine_on_a_bin_reads_its_amplitude(taper):
    s = ModalSettings(taper=taper)
    t = np.arange(960) / RATE
    x = np.stack((0.7 * np.sin(2 * np.pi * 250.0 * t), 2.0 * np.cos(2 * np.pi * 1000.0 * t)), axis=1)
    f, a, stops = window_spectra(x, s)
    assert a.shape == (5, 2, f.size) and f[0] == 50.0 and f[-1] == 1500.0
    assert np.allclose(a[:, 0, f == 250.0], 0.7) and np.allclose(a[:, 1, f == 1000.0], 2.0)
    assert stops.tolist() == [320, 480, 640, 800, 960]


@pytest.mark.parametrize("taper", ["hann", "rect"])
def test_window_spectra_equal_one_fft_per_window(taper):
    s = ModalSettings(taper=taper)
    x = np.random.default_rng(3).normal(size=(800, 3))
    _, a, stops = window_spectra(x, s)
    n = np.arange(320)
    w_ref = 0.5 - 0.5 * np.cos(2 * np.pi * n / 320) if taper == "hann" else np.ones(320)
    for w, stop in enumerate(stops):
        ref = 2 * np.abs(np.fft.rfft(x[stop - 320 : stop] * w_ref[:, None], axis=0)) / w_ref.sum()
        assert np.allclose(a[w], ref[s.band_bins].T)


def test_the_default_is_the_papers_plain_fft():
    assert ModalSettings().taper == "rect"


# ---------------------------------------------------------------------- steps 1-6
def test_prominences_equal_scipys_on_every_row():
    x = np.random.default_rng(1).random((40, 146))
    prom = peak_prominences(x)
    for row, p in zip(x, prom, strict=True):
        peaks, _ = scipy.signal.find_peaks(row)
        assert np.flatnonzero(p).tolist() == peaks.tolist()
        assert np.allclose(p[peaks], scipy.signal.peak_prominences(row, peaks)[0])


def _scan_peaks(p: np.ndarray, delta: float) -> list[int]:
    """Step 2 as written: alternate between maxima and minima, each swing larger than ``delta``."""
    delta = max(delta, 0.0)
    peaks, mn, mx, mx_at, rising = [], p[0], -np.inf, -1, False
    for i, v in enumerate(p):
        if rising:
            if v > mx:
                mx, mx_at = v, i
            if v < mx - delta:  # fell more than delta: mx_at is a peak; now look for the next minimum
                peaks.append(mx_at)
                mn, rising = v, False
        else:
            mn = min(mn, v)
            if v > mn + delta:  # rose more than delta above the minimum: look for the maximum
                mx, mx_at, rising = v, i, True
    return peaks


def _reference_select(power: np.ndarray, s: ModalSettings) -> list[int]:
    """Steps 1-6 literally: lower Δ by δ until m peaks stand out (at the latest Δ <= 0); keep the m highest."""
    top = power.max() if s.tolerance_relative else 1.0
    n = 0
    while True:
        delta = s.tolerance - n * s.tolerance_step
        peaks = _scan_peaks(power, delta * top)
        if len(peaks) >= s.n_modes or delta <= 0:
            break
        n += 1
    return sorted(peaks, key=lambda i: -power[i])[: s.n_modes]


@pytest.mark.parametrize("settings", [S, ModalSettings(n_modes=3, tolerance=0.5, tolerance_step=0.03)])
def test_peak_selection_matches_the_literal_steps(settings):
    rng = np.random.default_rng(7)
    f = S.band_bins * S.bin_hz
    smooth = scipy.signal.lfilter([1.0], [1.0, -0.8], rng.random((60, f.size)), axis=1)  # fewer, broader peaks
    for amp in np.concatenate((rng.random((60, f.size)), smooth)):
        freqs, power = select_peaks(amp, f, settings)
        want = _reference_select(amp**2, settings)
        assert freqs.tolist() == f[want].tolist()
        assert np.allclose(power, amp[want] ** 2)


def test_a_fine_tolerance_step_keeps_the_m_most_prominent_peaks():
    rng = np.random.default_rng(11)
    f = S.band_bins * S.bin_hz
    s = ModalSettings(tolerance=1e3, tolerance_step=1e-9)  # 10^12 steps of step 5, never looped over
    for amp in rng.random((20, f.size)):
        prom = peak_prominences((amp**2)[None])[0] / (amp**2).max()
        top = np.argsort(-prom)[: s.n_modes]
        freqs, _ = select_peaks(amp, f, s)
        assert sorted(freqs.tolist()) == sorted(f[top].tolist())


def test_a_spectrum_with_too_few_maxima_gives_what_it_has():
    f = S.band_bins * S.bin_hz
    amp = np.exp(-(((f - 300) / 40) ** 2)) + 0.5 * np.exp(-(((f - 900) / 40) ** 2))
    freqs, power = select_peaks(amp, f, S)
    assert freqs[:2].tolist() == [300.0, 900.0] and np.isnan(freqs[2:]).all() and (power[2:] == 0).all()


def test_absolute_tolerances_stop_at_the_first_delta_with_m_peaks():
    f = S.band_bins * S.bin_hz
    amp = np.full(f.size, 0.1)
    for fk, a in zip(MODES_HZ, [3.0, 2.5, 2.0, 1.5, 1.2], strict=True):
        amp[f == fk] = a
    amp[f == 1400.0] = 0.5  # a sixth, weaker peak: power 0.25
    s = ModalSettings(tolerance=10.0, tolerance_step=0.5, tolerance_relative=False)
    freqs, _ = select_peaks(amp, f, s)
    assert sorted(freqs.tolist()) == MODES_HZ.tolist()


# ---------------------------------------------------------------------- steps 8-9
def test_grouping_cuts_at_the_largest_intervals():
    pf = np.array(
        [
            [100.0, 105.0, 400.0, 410.0, 415.0, 900.0],
            [100.0, np.nan, np.nan, 300.0, np.nan, np.nan],  # two peaks for three modes
        ]
    )
    om = group_frequencies(pf, 3)
    assert np.allclose(om[0], [102.5, (400.0 + 410.0 + 415.0) / 3, 900.0])
    assert om[1, :2].tolist() == [100.0, 300.0] and np.isnan(om[1, 2])


# ---------------------------------------------------------------------- steps 1-9 and eq. 9
def _collision_window(x: np.ndarray, s: ModalSettings = S):
    f, a, stops = window_spectra(x, s)
    w = int(np.searchsorted(stops, 400 + 320))  # the first window wholly after the onset
    return f, a, stops, w


@pytest.mark.parametrize("taper", ["hann", "rect"])
def test_modes_on_bins_are_found_exactly_and_their_modal_matrix_scales_with_the_amplitudes(taper):
    s = ModalSettings(taper=taper)
    x = damped_modes(MODES_HZ, AMPS)
    f, a, _, w = _collision_window(x, s)
    est = estimate_modes(a, f, s)
    assert est.frequencies_hz[w].tolist() == MODES_HZ.tolist()
    phi = est.modal[w]  # (4 channels, 5 modes)
    # Every channel shares the modes' envelopes, so Φ̂ is proportional to the amplitudes per mode.
    # Untapered, the other modes' side lobes (-13 dB) leak into each bin: a looser proportion.
    assert np.allclose(phi / phi[0], AMPS / AMPS[0], rtol=0.03 if taper == "hann" else 0.12)
    if taper == "hann":  # untapered, a strong damped mode's side lobe can outrank a channel's weakest mode
        assert np.all(np.sort(est.peak_freqs_hz[w], axis=1) == MODES_HZ)


def test_off_bin_modes_are_found_within_a_bin_and_noise_windows_do_not_see_them():
    modes = np.array([133.0, 347.0, 566.0, 812.0, 1187.0])
    x = damped_modes(modes, AMPS, noise=2e-3, seed=4)
    f, a, stops, w = _collision_window(x)
    est = estimate_modes(a, f, S)
    assert np.abs(est.frequencies_hz[w] - modes).max() <= S.bin_hz
    quiet = est.modal[stops <= 400].max()  # windows before the onset: the noise floor
    assert quiet < 0.01 * est.modal[w].max()


def test_the_batch_is_vectorised_over_windows():
    x = damped_modes(MODES_HZ, AMPS, n=3200)
    f, a, stops = window_spectra(x, S)
    est = estimate_modes(a, f, S)
    for w in (0, 3, len(stops) - 1):
        one = estimate_modes(a[w : w + 1], f, S)
        assert np.array_equal(one.frequencies_hz[0], est.frequencies_hz[w], equal_nan=True)
        assert np.array_equal(one.modal[0], est.modal[w])


# ---------------------------------------------------------------------- features (Tables 2-4)
def test_feature_counts_fit_the_papers_architectures():
    assert [feature_count(t, S) for t in ("detection", "isolation", "direction")] == [27, 27, 33]
    assert channel_names(S) == ("acc_j2", "acc_ee.x", "acc_ee.y", "acc_ee.z")
    sensors = (("acc_j2", 1), ("acc_j3", 3), ("acc_ee", 3))  # a triaxial one beside joint 3 as well (Sec. 4.2)
    bigger = ModalSettings(sensors=sensors, direction_sensors=("acc_j3", "acc_ee"))
    assert feature_count("detection", bigger) == 2 + 5 + 7 * 5
    assert feature_count("isolation", bigger) == 2 + 5 + 5 + 6 * 5


def test_feature_columns_are_built_as_documented():
    x = damped_modes(MODES_HZ, AMPS)
    f, a, _, w = _collision_window(x)
    est = estimate_modes(a, f, S)
    q = np.array([0.1, -0.4, 0.9, 0.0, 0.3, 0.2])
    phi, om = est.modal, est.frequencies_hz
    d = features("detection", q, est, S)
    assert d.shape == (om.shape[0], 27)
    assert np.allclose(d[w, :2], [-0.4, 0.9]) and np.allclose(d[w, 2:7], MODES_HZ)
    assert np.allclose(d[w, 7:], phi[w].reshape(-1))
    names = feature_names("detection", S)
    assert names[7] == "phi[acc_j2][1]" and names[12] == "phi[acc_ee.x][1]"
    iso = features("isolation", q, est, S)
    assert np.allclose(iso[w, 7:12], np.linalg.norm(phi[w, 1:], axis=0))
    assert np.allclose(iso[w, 12:17], phi[w, 1] / phi[w, 0])  # acc_ee.x / acc_j2
    assert np.allclose(iso[w, 22:27], phi[w, 3] / phi[w, 2])  # acc_ee.z / acc_ee.y
    assert feature_names("isolation", S)[12] == "acc_ee.x/acc_j2[1]"
    part = np.ones(om.shape[0], dtype=int)
    dirn = features("direction", q, est, S, bp2_output=np.full(om.shape[0], 0.8), part=part)
    assert np.allclose(dirn[w, 7:22], phi[w, 1:].reshape(-1))
    assert np.allclose(dirn[w, 22:27], phi[w, 1] / phi[w, 2]) and np.allclose(dirn[w, 27:32], phi[w, 1] / phi[w, 3])
    assert dirn[w, 32] == 0.8
    logs = features("isolation", q, est, ModalSettings(relative="log_ratio"))
    assert np.allclose(logs[w, 12:17], np.log10(phi[w, 1] / phi[w, 0]))


def test_direction_features_refuse_a_part_without_a_direction_sensor():
    x = damped_modes(MODES_HZ, AMPS)
    f, a, _ = window_spectra(x, S)
    est = estimate_modes(a, f, S)
    n = est.frequencies_hz.shape[0]
    with pytest.raises(ValueError, match="'link3' has no direction sensor"):
        features("direction", np.zeros(6), est, S, bp2_output=np.zeros(n), part=np.zeros(n, dtype=int))
    with pytest.raises(ValueError, match="need bp2_output and part"):
        features("direction", np.zeros(6), est, S)
    with pytest.raises(ValueError, match="unknown task 'speed'"):
        features("speed", np.zeros(6), est, S)


# ---------------------------------------------------------------------- settings, channels, labels
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"window_samples": 4}, "window_samples must be an integer >= 8, got 4"),
        ({"hop_samples": 400}, "hop_samples must be an integer in \\[1, 320\\], got 400"),
        ({"f_end_hz": 2000.0}, "f_end_hz must be in \\(50, 1600\\] Hz, got 2000.0"),
        ({"taper": "kaiser"}, "unknown taper 'kaiser'; allowed: rect, hann"),
        ({"tolerance_step": 2.0}, "tolerance_step must be in"),
        ({"sensors": (("acc_j2", 2),)}, "sensors must be"),
        ({"end_effector_sensor": "acc_x"}, "end_effector_sensor 'acc_x' is not a sensor"),
        ({"direction_sensors": (None, "acc_j2")}, "direction sensor 'acc_j2' of part 'link4-6' is not a triaxial"),
        ({"relative": "difference"}, "unknown relative form 'difference'"),
    ],
)
def test_bad_settings_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ModalSettings(**kwargs)


def test_settings_survive_their_dict_form():
    s = ModalSettings(sensors=(("a", 1), ("b", 3)), end_effector_sensor="b", direction_sensors=(None, "b"))
    assert ModalSettings.from_dict(s.to_dict()) == s
    with pytest.raises(ValueError, match="unknown modal settings \\['speed'\\]"):
        ModalSettings.from_dict({"speed": 1})


def test_stack_channels_checks_keys_and_shapes():
    out = stack_channels({"acc_j2": np.arange(4.0), "acc_ee": np.ones((4, 3))}, S)
    assert out.shape == (4, 4) and out[:, 0].tolist() == [0, 1, 2, 3]
    with pytest.raises(ValueError, match="missing accelerometer 'acc_ee'"):
        stack_channels({"acc_j2": np.zeros(4)}, S)
    with pytest.raises(ValueError, match="'acc_ee' must be \\(K, 3\\), got shape \\(4,\\)"):
        stack_channels({"acc_j2": np.zeros(4), "acc_ee": np.zeros(4)}, S)
    with pytest.raises(ValueError, match="sample counts differ"):
        stack_channels({"acc_j2": np.zeros(4), "acc_ee": np.zeros((5, 3))}, S)


def test_ground_truth_classes():
    assert [isolation_class(f"link{i}") for i in (3, 4, 5, 6)] == ["link3", "link4-6", "link4-6", "link4-6"]
    assert ISOLATION_CLASSES == ("link3", "link4-6")
    assert direction_class([0.0, 0.0, -3.0]) == "z"
    with pytest.raises(ValueError, match="link 'link2' is on no isolation part"):
        isolation_class("link2")
    with pytest.raises(ValueError, match="non-zero 3-vector"):
        direction_class([0.0, 0.0, 0.0])

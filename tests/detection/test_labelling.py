"""K-means labelling (IMU paper Sec. III-C.1) on synthetic experiments whose collision windows are known."""

from __future__ import annotations

import numpy as np
import pytest

from detection.features import SpectrumSettings, amplitude_spectra
from detection.labelling import kmeans, label_experiment

S = SpectrumSettings()
FS = S.sample_rate_hz


def _experiment(rng: np.random.Generator, onset_s: float, freq_hz: float) -> np.ndarray:
    """A protocol-like magnitude record: rest, accelerate, cruise, impact ringing, return."""
    t = np.arange(int(3.0 * FS)) / FS
    x = 0.05 + 0.02 * rng.standard_normal(t.size)
    x[(t > 0.3) & (t < 0.4)] += 3.0  # accelerate at 3 m/s^2
    x[(t > 2.0) & (t < 2.1)] += 3.0  # return
    after = t >= onset_s
    tau = t[after] - onset_s
    x[after] += np.abs(40.0 * np.exp(-tau / 0.05) * np.sin(2 * np.pi * freq_hz * tau))
    return x


@pytest.mark.parametrize(("onset_s", "freq_hz"), [(0.9, 60.0), (1.3, 250.0)])
def test_the_collision_cluster_is_the_windows_holding_the_impact(onset_s, freq_hz):
    rng = np.random.default_rng(1)
    x = _experiment(rng, onset_s, freq_hz)
    feats, ends = amplitude_spectra(x, S)
    csum = np.concatenate(([0.0], np.cumsum(x)))
    mean_mag = (csum[ends + 1] - csum[ends + 1 - S.window_samples]) / S.window_samples
    chosen = label_experiment(feats, mean_mag, collision=True, rng=rng)
    onset = int(onset_s * FS)
    ringing = int(0.15 * FS)  # three decay times
    holds_impact = (ends >= onset + 200) & (ends - S.window_samples + 1 <= onset + ringing)
    # Every window labelled with the material holds the impact (Fig. 5's yellow area) ...
    assert chosen.collision.size > 10
    assert np.all(holds_impact[chosen.collision])
    # ... and the "no collision" windows are as many, from other clusters.
    assert chosen.no_collision.size == chosen.collision.size
    assert not np.isin(chosen.no_collision, chosen.collision).any()
    assert np.all(chosen.clusters[chosen.no_collision] != chosen.collision_cluster)
    # Leaving out the transition windows: "no collision" windows share no sample with the collision ones.
    clear = label_experiment(
        feats, mean_mag, collision=True, rng=np.random.default_rng(1), ends=ends, window_samples=S.window_samples
    )
    assert np.all(holds_impact[clear.collision])
    span = ends[clear.collision].min() - S.window_samples + 1, ends[clear.collision].max()
    starts = ends[clear.no_collision] - S.window_samples + 1
    assert np.all((ends[clear.no_collision] < span[0]) | (starts > span[1]))
    assert not np.all((ends[chosen.no_collision] < span[0]) | (ends[chosen.no_collision] - 4095 > span[1]))
    idx, labels = chosen.labels("wood")
    assert labels.count("wood") == chosen.collision.size and labels.count("no_collision") == chosen.no_collision.size
    assert len(idx) == len(labels)


def test_a_collision_free_run_gives_no_collision_windows_only():
    rng = np.random.default_rng(2)
    feats = rng.normal(size=(240, 5))
    chosen = label_experiment(feats, np.ones(240), collision=False, rng=rng)
    assert chosen.collision.size == 0 and chosen.no_collision.size == 10 and chosen.collision_cluster == -1


def test_kmeans_separates_well_separated_blobs():
    rng = np.random.default_rng(0)
    centres = np.array([[0, 0], [10, 0], [0, 10], [10, 10]], dtype=float)
    x = np.concatenate([c + rng.normal(scale=0.5, size=(50, 2)) for c in centres])
    labels = kmeans(x, 4, rng)
    for blob in range(4):
        assert len(set(labels[blob * 50 : (blob + 1) * 50])) == 1
    assert len(set(labels)) == 4


def test_mismatched_inputs_are_refused():
    with pytest.raises(ValueError, match="mean_magnitude"):
        label_experiment(np.zeros((10, 3)), np.zeros(9), collision=True, rng=np.random.default_rng())


def test_contact_labelling_takes_every_window_holding_a_millisecond_of_contact():
    from detection.labelling import label_by_contact

    n, size = 20_000, S.window_samples
    contact = np.zeros(n, dtype=bool)
    contact[9_000:9_300] = True  # a 30 ms contact
    from detection.features import window_ends

    ends = window_ends(n, S)
    chosen = label_by_contact(ends, contact, window_samples=size, rng=np.random.default_rng(0))
    held = np.array([contact[e - size + 1 : e + 1].sum() for e in ends])
    np.testing.assert_array_equal(chosen.collision, np.flatnonzero(held >= 10))
    assert ends[chosen.collision[0]] == 9_009 and chosen.no_collision.size == chosen.collision.size
    assert np.all(held[chosen.no_collision] == 0)


def test_onset_labels_the_windows_holding_the_contact_start_and_leaves_the_press_out():
    from detection.features import window_ends
    from detection.labelling import label_by_onset

    n, size = 30_000, S.window_samples
    contact = np.zeros(n, dtype=bool)
    contact[9_000:17_000] = True  # an impact at sample 9000 and a 0.8 s press after it
    contact[20_000:20_050] = True  # a later touch: not the onset
    ends = window_ends(n, S)
    chosen = label_by_onset(ends, contact, window_samples=size, rng=np.random.default_rng(0))
    holds_start = (ends >= 9_009) & (ends - size + 1 <= 9_000)
    np.testing.assert_array_equal(chosen.collision, np.flatnonzero(holds_start))
    assert chosen.collision.size == (9_000 + size - 1 - 9_009) // S.hop_samples + 1  # every window position
    held = np.array([contact[e - size + 1 : e + 1].sum() for e in ends])
    assert chosen.no_collision.size == chosen.collision.size and np.all(held[chosen.no_collision] == 0)
    press_only = (held > 0) & ~holds_start
    assert press_only.any() and not press_only[chosen.collision].any()
    none = label_by_onset(ends, np.zeros(n, dtype=bool), window_samples=size, rng=np.random.default_rng(0))
    assert none.collision.size == 0 and none.no_collision.size == 0
    with pytest.raises(ValueError, match="window ends"):
        label_by_onset(ends, contact[:100], window_samples=size, rng=np.random.default_rng(0))


def test_ranking_by_spectrum_finds_the_impact_where_a_larger_motion_outweighs_it():
    """A soft impact whose ringing is weaker on average than a long, large return motion: the
    time-domain ranking labels the motion, the spectral ranking the impact."""
    rng = np.random.default_rng(3)
    t = np.arange(int(3.0 * FS)) / FS
    x = 0.05 + 0.02 * rng.standard_normal(t.size)
    ret = (t > 2.0) & (t < 2.5)
    x[ret] += 8.0 * np.sin(np.pi * (t[ret] - 2.0) / 0.5) ** 2  # a long, smooth, hard return
    onset = int(1.0 * FS)
    tau = t[onset:] - 1.0
    x[onset:] += np.abs(20.0 * np.exp(-tau / 0.05) * np.sin(2 * np.pi * 150.0 * tau))
    feats, ends = amplitude_spectra(x, S)
    csum = np.concatenate(([0.0], np.cumsum(x)))
    mean_mag = (csum[ends + 1] - csum[ends + 1 - S.window_samples]) / S.window_samples
    holds_impact = (ends >= onset + 100) & (ends - S.window_samples + 1 <= onset + int(0.15 * FS))
    by_magnitude = label_experiment(feats, mean_mag, collision=True, rng=np.random.default_rng(0))
    by_spectrum = label_experiment(feats, mean_mag, collision=True, rng=np.random.default_rng(0), rank_by="spectrum")
    assert not holds_impact[by_magnitude.collision].any()
    assert by_spectrum.collision.size > 10 and np.all(holds_impact[by_spectrum.collision])
    with pytest.raises(ValueError, match=r"rank_by.*'loudness'"):
        label_experiment(feats, mean_mag, collision=True, rng=rng, rank_by="loudness")

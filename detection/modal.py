"""Vibration-modal features of the modal paper (Sec. 3.1, Tables 2-4): windows, spectra, modes, Φ̂.

The paper's pipeline, per accelerometer channel ``k = 1..l`` and per sliding window:

1. :func:`window_spectra`: windows of ``N = 320`` samples at 3.2 kHz (0.1 s, 10 Hz bins) with 50 %
   overlap (a new window every 160 samples: the 0.05 s cycle of Sec. 4.3), single-sided amplitude
   spectrum of each, vectorised over windows and channels.
2. :func:`select_peaks` (steps 1-6 of Sec. 3.1): in the band ``f0 .. fe`` (50-1500 Hz, Sec. 4.3)
   the local maxima of the power (amplitude squared) whose adjacent minima on both sides lie more
   than the tolerance ``Δ`` below them; while fewer than ``m`` are found, ``Δ`` is lowered by ``δ``.
   The ``m`` strongest of the last set are the channel's peaks ``(f_ki, P_ki)``.
3. :func:`group_frequencies` (steps 7-9): all ``l * m`` peak frequencies sorted and cut into ``m``
   groups at the ``m - 1`` largest intervals; the group means are the modal frequencies ``ω̂_i``.
4. :func:`modal_matrix` (eq. 9): ``Φ̂[k, i]``, the amplitude of channel ``k`` at ``ω̂_i``.
5. :func:`features`: the network inputs of Tables 2-4 (see :func:`feature_names` for every column).

Readings of the paper's text (stated here because the text does not fix them):

- Step 5 is printed "if Num > m then Δ = Δ - δ"; lowering ``Δ`` only ever adds peaks, so the loop
  that terminates is "while Num < m": start at ``Δ0`` (``tolerance``) and lower it by ``δ``
  (``tolerance_step``), ``Δ_n = Δ0 - n δ``, until at least ``m`` peaks stand out, at the latest
  when ``Δ_n <= 0`` (every local maximum). If that leaves more than ``m`` (several cross at one
  step), the ``m`` of highest power are kept (step 6 records ``m``).
- Step 2's peak with "two adjacent local minima" more than ``Δ`` below it is a local maximum of
  topographic prominence greater than ``Δ`` (the same test as the alternating max/min scan; the
  tests check the two agree). The band edges bound the search; edge bins are never peaks.
- ``Δ`` and ``δ`` are fractions of the channel's highest power in the band by default
  (``tolerance_relative=True``), so one setting serves every sensor and force level; set it False
  for absolute values in (m/s^2)^2.
- The FFT of each window is untapered (``taper="rect"``, the default): Sec. 3.1 takes the plain FFT
  of the 320 samples. A collision window holds the touch in its first half (the first window with
  a hop after the onset), where a Hann taper (``taper="hann"``) would weigh down the touch and the
  fast-dying high modes that carry the contact position (Sec. 2.2); on a development set (not the
  evaluation's seeds) the plain FFT scored higher on all three tasks (docs/modal_detection.md).
  The Hann taper keeps a damped mode's leakage from making spurious local maxima. Either way the
  amplitude is corrected for the taper's coherent gain (a sine of amplitude ``A`` on a bin reads
  ``A``).
- ``Φ̂[k, i]`` is the largest amplitude within ``peak_search_bins`` bins (default 1, ±10 Hz) of
  the bin nearest ``ω̂_i``: ``ω̂_i`` is a group mean and may fall a bin beside a channel's own peak.

Feature vectors (``m`` modes, ``l`` channels; the default layout has ``m = 5`` and ``l = 4``
channels: ``acc_j2`` (uniaxial) then ``acc_ee`` x, y, z). Ratios are ``a / max(b, floor)``
(``relative="ratio"``, the paper's) or ``log10(max(a, floor) / max(b, floor))``
(``relative="log_ratio"``).

======================  ==========================================================  ==========
task                    columns, in order                                            count
======================  ==========================================================  ==========
``detection`` (Tab. 2)  q2, q3; ω̂_1..m; Φ̂[k, i] for k = 1..l, i = 1..m (channel-major)  2+m+l·m = 27
``isolation`` (Tab. 3)  q2, q3; ω̂_1..m; end-effector modal |Φ̂_ee,i| (norm over the    2+m+m+(l-1)m
                        EE sensor's axes); relative modal between test positions        = 27
                        Φ̂[k, i] / Φ̂[k-1, i] for k = 2..l, i = 1..m (k-major)
``direction`` (Tab. 4)  q2, q3; ω̂_1..m; the contact-position sensor's Φ̂_cx,i, Φ̂_cy,i,   3+6m = 33
                        Φ̂_cz,i; Φ̂_cx,i / Φ̂_cy,i; Φ̂_cx,i / Φ̂_cz,i; BP2's output
======================  ==========================================================  ==========

Table 4 lists ``2 + m + 2m = 17`` columns, but the paper's direction networks take 33 inputs
(Table 7: 33-8-2, 33-10-6-2, 33-15-10-2). With ``m = 5`` the 16 more are read as the contact
position sensor's own three modal rows (15; Table 3 likewise carries the end-effector modal beside
its ratios) and BP2's raw output (1; "the input of BP3 varies with the output of BP2"). The contact
position sensor ``c`` is the triaxial sensor that :attr:`ModalSettings.direction_sensors` assigns to
the part BP2 names; a part without one has no direction (the paper's BP3 is trained and used only
on links 4-6, beside the end-effector sensor).

Example:
    >>> s = ModalSettings()
    >>> [feature_count(t, s) for t in TASKS]
    [27, 27, 33]
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "DIRECTIONS",
    "ISOLATION_CLASSES",
    "PART_LINKS",
    "TASKS",
    "ModalEstimate",
    "ModalSettings",
    "channel_names",
    "direction_class",
    "estimate_modes",
    "feature_count",
    "feature_names",
    "features",
    "group_frequencies",
    "impact_window_stop",
    "isolation_class",
    "modal_matrix",
    "peak_prominences",
    "select_peaks",
    "stack_channels",
    "window_ends",
    "window_spectra",
]

TASKS = ("detection", "isolation", "direction")  # BP1, BP2, BP3 (Sec. 3.2)
# Sec. 4.2: "one part is link 3, and the other contains link 4, link 5 and link 6" (xArm6 URDF names).
PART_LINKS: dict[str, tuple[str, ...]] = {"link3": ("link3",), "link4-6": ("link4", "link5", "link6")}
ISOLATION_CLASSES = tuple(PART_LINKS)  # BP2's classes: part 1, part 2
DIRECTIONS = ("x", "y", "z")  # BP3's classes: the contact direction's dominant axis in the world frame
TAPERS = ("rect", "hann")
RELATIVE_FORMS = ("ratio", "log_ratio")


def _is_int(v: Any) -> bool:
    return isinstance(v, int | np.integer) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool) and np.isfinite(v)


@dataclass(frozen=True, kw_only=True)
class ModalSettings:
    """Everything that fixes the modal features; saved with the networks, checked against the env.

    Attributes:
        sample_rate_hz: accelerometer sample rate (3.2 kHz, Sec. 3.1).
        window_samples: samples per window, ``N`` (320 = 0.1 s, Sec. 4.3).
        hop_samples: samples between window ends (160: 50 % overlap, a 0.05 s cycle).
        f_start_hz: ``f0``, start of the peak search (50 Hz: below it lies the arm's own motion, Fig. 4).
        f_end_hz: ``fe``, end of the peak search (1500 Hz, Sec. 4.3).
        n_modes: ``m``, modes per channel and modal frequencies (5: the 27 inputs of Tables 5-6).
        tolerance: ``Δ0``, the starting tolerance of step 1 (a fraction of the channel's highest
            band power when ``tolerance_relative``, else (m/s^2)^2).
        tolerance_step: ``δ``, by which ``Δ`` is lowered in step 5 (same unit).
        tolerance_relative: whether ``Δ`` and ``δ`` are fractions of the channel's highest power.
        taper: "rect" (no taper: the paper's plain FFT) or "hann".
        peak_search_bins: ``Φ̂[k, i]`` is the largest amplitude within this many bins of ``ω̂_i``.
        sensors: ``(obs key, axes)`` of each accelerometer in channel order: 1 for a uniaxial
            sensor (obs ``(K,)``), 3 for a triaxial one (obs ``(K, 3)``, axes x, y, z).
        end_effector_sensor: the sensor whose modal magnitude is Table 3's "vibration modal of
            end-effector".
        direction_sensors: per isolation class (``ISOLATION_CLASSES``' order) the triaxial sensor
            beside that part whose axes give the direction (Table 4's "contact position"), or None.
        joint_indices: zero-based indices of joints 2 and 3 in ``joint_pos`` (``q_M2, q_M3``).
        relative: "ratio" (the paper's ``a / b``) or "log_ratio" (``log10(a / b)``).
        ratio_floor_mps2: the smallest modal amplitude a ratio divides by, m/s^2.
    """

    sample_rate_hz: float = 3200.0
    window_samples: int = 320
    hop_samples: int = 160
    f_start_hz: float = 50.0
    f_end_hz: float = 1500.0
    n_modes: int = 5
    tolerance: float = 1.0
    tolerance_step: float = 0.01
    tolerance_relative: bool = True
    taper: str = "rect"
    peak_search_bins: int = 1
    sensors: tuple[tuple[str, int], ...] = (("acc_j2", 1), ("acc_ee", 3))
    end_effector_sensor: str = "acc_ee"
    direction_sensors: tuple[str | None, ...] = (None, "acc_ee")
    joint_indices: tuple[int, int] = (1, 2)
    relative: str = "ratio"
    ratio_floor_mps2: float = 1e-9

    def __post_init__(self) -> None:
        if not (_is_num(self.sample_rate_hz) and self.sample_rate_hz > 0):
            raise ValueError(f"sample_rate_hz must be > 0, got {self.sample_rate_hz!r}")
        if not (_is_int(self.window_samples) and self.window_samples >= 8):
            raise ValueError(f"window_samples must be an integer >= 8, got {self.window_samples!r}")
        if not (_is_int(self.hop_samples) and 1 <= self.hop_samples <= self.window_samples):
            raise ValueError(f"hop_samples must be an integer in [1, {self.window_samples}], got {self.hop_samples!r}")
        nyq = self.sample_rate_hz / 2
        if not (_is_num(self.f_start_hz) and 0 <= self.f_start_hz < nyq):
            raise ValueError(f"f_start_hz must be in [0, {nyq:g}) Hz, got {self.f_start_hz!r}")
        if not (_is_num(self.f_end_hz) and self.f_start_hz < self.f_end_hz <= nyq):
            raise ValueError(f"f_end_hz must be in ({self.f_start_hz:g}, {nyq:g}] Hz, got {self.f_end_hz!r}")
        if not (_is_int(self.n_modes) and self.n_modes >= 1):
            raise ValueError(f"n_modes must be an integer >= 1, got {self.n_modes!r}")
        if not (_is_num(self.tolerance) and self.tolerance > 0):
            raise ValueError(f"tolerance must be > 0, got {self.tolerance!r}")
        if not (_is_num(self.tolerance_step) and 0 < self.tolerance_step <= self.tolerance):
            raise ValueError(
                f"tolerance_step must be in (0, tolerance={self.tolerance!r}], got {self.tolerance_step!r}"
            )
        if not isinstance(self.tolerance_relative, bool):
            raise ValueError(f"tolerance_relative must be a bool, got {self.tolerance_relative!r}")
        if self.taper not in TAPERS:
            raise ValueError(f"unknown taper {self.taper!r}; allowed: {', '.join(TAPERS)}")
        if not (_is_int(self.peak_search_bins) and self.peak_search_bins >= 0):
            raise ValueError(f"peak_search_bins must be an integer >= 0, got {self.peak_search_bins!r}")
        if self.relative not in RELATIVE_FORMS:
            raise ValueError(f"unknown relative form {self.relative!r}; allowed: {', '.join(RELATIVE_FORMS)}")
        if not (_is_num(self.ratio_floor_mps2) and self.ratio_floor_mps2 > 0):
            raise ValueError(f"ratio_floor_mps2 must be > 0, got {self.ratio_floor_mps2!r}")
        ok = isinstance(self.sensors, tuple) and len(self.sensors) >= 1
        ok = ok and all(
            isinstance(s, tuple) and len(s) == 2 and isinstance(s[0], str) and s[0] and s[1] in (1, 3)
            for s in self.sensors
        )
        if not ok:
            raise ValueError(f"sensors must be a non-empty tuple of (obs key, 1 or 3 axes), got {self.sensors!r}")
        names = [s[0] for s in self.sensors]
        if len(set(names)) != len(names):
            raise ValueError(f"sensor keys must be distinct, got {names}")
        if self.end_effector_sensor not in names:
            raise ValueError(f"end_effector_sensor {self.end_effector_sensor!r} is not a sensor; allowed: {names}")
        triaxial = [s[0] for s in self.sensors if s[1] == 3]
        if not (isinstance(self.direction_sensors, tuple) and len(self.direction_sensors) == len(ISOLATION_CLASSES)):
            raise ValueError(
                f"direction_sensors must give one sensor or None per part {ISOLATION_CLASSES}, got "
                f"{self.direction_sensors!r}"
            )
        for part, s in zip(ISOLATION_CLASSES, self.direction_sensors, strict=True):
            if s is not None and s not in triaxial:
                raise ValueError(
                    f"direction sensor {s!r} of part {part!r} is not a triaxial sensor; allowed: {triaxial}"
                )
        j = self.joint_indices
        if not (isinstance(j, tuple) and len(j) == 2 and all(_is_int(v) and v >= 0 for v in j)):
            raise ValueError(f"joint_indices must be two indices >= 0 (joints 2 and 3), got {j!r}")
        if self.n_channels < 2:
            raise ValueError(f"the relative modal needs >= 2 channels, got sensors {self.sensors!r}")

    # ------------------------------------------------------------------ derived
    @property
    def n_channels(self) -> int:
        """``l``, the accelerometer channels (sum of the sensors' axes)."""
        return sum(a for _, a in self.sensors)

    @property
    def bin_hz(self) -> float:
        """Spectral resolution, Hz (10 Hz for 320 samples at 3.2 kHz)."""
        return self.sample_rate_hz / self.window_samples

    @property
    def band_bins(self) -> NDArray[np.int64]:
        """Indices of the rfft bins in ``[f0, fe]``."""
        k = np.arange(self.window_samples // 2 + 1)
        f = k * self.bin_hz
        return k[(f >= self.f_start_hz - 1e-9) & (f <= self.f_end_hz + 1e-9)]

    @property
    def cycle_s(self) -> float:
        """Time between windows, s (0.05 s)."""
        return self.hop_samples / self.sample_rate_hz

    def sensor_channels(self, name: str) -> tuple[int, ...]:
        """Channel indices of one sensor (its axes in order)."""
        start = 0
        for key, axes in self.sensors:
            if key == name:
                return tuple(range(start, start + axes))
            start += axes
        raise ValueError(f"unknown sensor {name!r}; allowed: {[s for s, _ in self.sensors]}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-simple form (saved with the networks)."""
        d = asdict(self)
        d["sensors"] = [list(s) for s in self.sensors]
        d["direction_sensors"] = list(self.direction_sensors)
        d["joint_indices"] = list(self.joint_indices)
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ModalSettings:
        """Inverse of :meth:`to_dict`; a ValueError names unknown keys."""
        unknown = sorted(set(data) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(
                f"unknown modal settings {unknown}; allowed: {', '.join(sorted(cls.__dataclass_fields__))}"
            )
        d = dict(data)
        if "sensors" in d:
            d["sensors"] = tuple((str(k), int(a)) for k, a in d["sensors"])
        if "direction_sensors" in d:
            d["direction_sensors"] = tuple(d["direction_sensors"])
        if "joint_indices" in d:
            d["joint_indices"] = tuple(int(v) for v in d["joint_indices"])
        return cls(**d)


def channel_names(settings: ModalSettings) -> tuple[str, ...]:
    """Names of the channels in order: ``acc_j2``, ``acc_ee.x``, ``acc_ee.y``, ``acc_ee.z`` by default."""
    out: list[str] = []
    for key, axes in settings.sensors:
        out.extend([key] if axes == 1 else [f"{key}.{a}" for a in "xyz"])
    return tuple(out)


def stack_channels(blocks: Mapping[str, Any], settings: ModalSettings) -> NDArray[np.float64]:
    """The sensors' samples as one ``(K, l)`` array in channel order.

    Args:
        blocks: per sensor key, ``(K,)`` (uniaxial; ``(K, 1)`` also taken) or ``(K, 3)`` samples, m/s^2.
        settings: the sensor layout.

    Raises:
        ValueError: a key is missing, a shape is wrong, the sensors' sample counts differ, or a
            value is not finite.
    """
    cols = []
    for key, axes in settings.sensors:
        if key not in blocks:
            raise ValueError(
                f"missing accelerometer {key!r}; the modal features need {[k for k, _ in settings.sensors]}"
            )
        a = np.asarray(blocks[key], dtype=np.float64)
        if axes == 1 and a.ndim == 2 and a.shape[1] == 1:
            a = a[:, 0]
        if (axes == 1 and a.ndim != 1) or (axes == 3 and (a.ndim != 2 or a.shape[1] != 3)):
            want = "(K,)" if axes == 1 else "(K, 3)"
            raise ValueError(f"accelerometer {key!r} must be {want}, got shape {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"accelerometer {key!r} samples must be finite")
        cols.append(a.reshape(a.shape[0], axes))  # an empty block too: (0, axes)
    n = {c.shape[0] for c in cols}
    if len(n) != 1:
        counts = {key: c.shape[0] for (key, _), c in zip(settings.sensors, cols, strict=True)}
        raise ValueError(f"the accelerometers' sample counts differ: {counts}")
    return np.concatenate(cols, axis=1)


def window_ends(n_samples: int, settings: ModalSettings) -> NDArray[np.int64]:
    """Stop index (exclusive) of each whole window in a record of ``n_samples`` samples.

    Windows end on the multiples of ``hop_samples`` from ``window_samples`` on (counted from the
    record's start: a stream fed in blocks computes the same windows).

    >>> window_ends(800, ModalSettings()).tolist()
    [320, 480, 640, 800]
    """
    hop, size = settings.hop_samples, settings.window_samples
    first = -(-size // hop) * hop
    return np.arange(first, n_samples + 1, hop, dtype=np.int64)


def impact_window_stop(onset_index: int, settings: ModalSettings, *, after_samples: int | None = None) -> int:
    """Stop index (exclusive) of the first window that holds an impact and ``after_samples`` after it.

    The sample a data set takes for a collision starting at sample ``onset_index`` (of a record whose
    windows follow :func:`window_ends`); ``after_samples`` defaults to one hop (the impact fills at
    least the window's last 50 %).

    >>> impact_window_stop(1000, ModalSettings()), impact_window_stop(10, ModalSettings())
    (1280, 320)
    """
    after = settings.hop_samples if after_samples is None else after_samples
    if not (_is_int(onset_index) and onset_index >= 0):
        raise ValueError(f"onset_index must be an integer >= 0, got {onset_index!r}")
    if not (_is_int(after) and 1 <= after <= settings.window_samples):
        raise ValueError(f"after_samples must be an integer in [1, {settings.window_samples}], got {after!r}")
    hop, first = settings.hop_samples, -(-settings.window_samples // settings.hop_samples) * settings.hop_samples
    return max(first, -(-(onset_index + after) // hop) * hop)


def _taper(settings: ModalSettings) -> NDArray[np.float64]:
    n = settings.window_samples
    if settings.taper == "hann":
        return 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(n) / n)  # periodic Hann
    return np.ones(n)


def window_spectra(
    signals: NDArray[np.floating], settings: ModalSettings, *, stops: NDArray[np.integer] | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Single-sided amplitude spectra of the sliding windows, in the band ``[f0, fe]``.

    Args:
        signals: ``(N, l)`` samples of the ``l`` channels (or ``(N,)`` for one), m/s^2.
        settings: window, taper and band.
        stops: the windows' stop indices (exclusive); default :func:`window_ends` of ``N``.

    Returns:
        ``(freqs_hz, amplitude, stops)``: ``(B,)`` band frequencies, ``(W, l, B)`` amplitudes in
        m/s^2 (a sine of amplitude ``A`` on a bin reads ``A``), ``(W,)`` stop indices.

    Example:
        >>> s = ModalSettings()
        >>> t = np.arange(640) / s.sample_rate_hz
        >>> f, a, stops = window_spectra(np.sin(2 * np.pi * 400.0 * t), s)
        >>> a.shape, float(f[np.argmax(a[0, 0])]), round(float(a[0, 0].max()), 6)
        ((3, 1, 146), 400.0, 1.0)
    """
    x = np.asarray(signals, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(f"signals must be (N, channels), got shape {x.shape}")
    n = settings.window_samples
    stops = window_ends(x.shape[0], settings) if stops is None else np.asarray(stops, dtype=np.int64)
    if stops.size and (stops.min() < n or stops.max() > x.shape[0]):
        raise ValueError(f"window stops must lie in [{n}, {x.shape[0]}], got {stops.min()}..{stops.max()}")
    bins = settings.band_bins
    freqs = bins * settings.bin_hz
    if stops.size == 0:
        return freqs, np.zeros((0, x.shape[1], bins.size)), stops
    view = np.lib.stride_tricks.sliding_window_view(x, n, axis=0)  # (N - n + 1, l, n)
    taper = _taper(settings)
    spec = np.fft.rfft(view[stops - n] * taper, axis=-1)[..., bins]
    scale = np.where((bins == 0) | (2 * bins == n), 1.0, 2.0) / taper.sum()
    return freqs, np.abs(spec) * scale, stops


def peak_prominences(x: NDArray[np.floating], *, chunk_rows: int = 128) -> NDArray[np.float64]:
    """Topographic prominence of every local maximum of each row; 0 elsewhere.

    A local maximum is an interior bin higher than its left neighbour and not lower than its right
    one. Its prominence is its height above the higher of its two bases, the lowest points between
    it and the nearest strictly higher bin on each side (or the row's end): the same as
    ``scipy.signal.peak_prominences`` with no ``wlen``, vectorised over rows.

    Args:
        x: ``(R, B)`` rows (spectra).
        chunk_rows: rows handled at once (memory ``chunk_rows * B^2`` bytes).
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"x must be (rows, bins), got shape {x.shape}")
    r, b = x.shape
    out = np.zeros((r, b))
    if b < 3:
        return out
    j = np.arange(b)
    before = j[None, :] < j[:, None]  # [i, j]: j left of i
    after = j[None, :] > j[:, None]
    for a in range(0, r, chunk_rows):
        xs = x[a : a + chunk_rows]
        higher = xs[:, None, :] > xs[:, :, None]  # [row, i, j]: x_j > x_i
        left = np.where(higher & before, j, -1).max(axis=2)  # nearest higher bin on the left, or -1
        right = np.where(higher & after, j, b).min(axis=2)  # nearest higher on the right, or b
        in_left = (j[None, None, :] > left[:, :, None]) & ~after  # (left, i]
        in_right = (j[None, None, :] < right[:, :, None]) & ~before  # [i, right)
        row = xs[:, None, :]
        base = np.maximum(np.where(in_left, row, np.inf).min(axis=2), np.where(in_right, row, np.inf).min(axis=2))
        peak = np.zeros_like(xs, dtype=bool)
        peak[:, 1:-1] = (xs[:, 1:-1] > xs[:, :-2]) & (xs[:, 1:-1] >= xs[:, 2:])
        out[a : a + chunk_rows] = np.where(peak, xs - base, 0.0)
    return out


def select_peaks(
    amplitude: NDArray[np.floating], freqs_hz: NDArray[np.floating], settings: ModalSettings
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Steps 1-6 of Sec. 3.1 for every spectrum: each one's ``m`` peak frequencies and powers.

    Args:
        amplitude: ``(..., B)`` band amplitude spectra (any leading shape, e.g. windows x channels).
        freqs_hz: ``(B,)`` their frequencies.
        settings: ``m``, ``Δ0``, ``δ`` and whether they are relative.

    Returns:
        ``(f, P)``: ``(..., m)`` peak frequencies (Hz) and powers ((m/s^2)^2), in decreasing power;
        NaN and 0 where a spectrum has fewer than ``m`` local maxima at all.
    """
    a = np.asarray(amplitude, dtype=np.float64)
    lead, b = a.shape[:-1], a.shape[-1]
    power = (a * a).reshape(-1, b)
    m = settings.n_modes
    prom = peak_prominences(power)
    if settings.tolerance_relative:
        top = power.max(axis=1, keepdims=True)
        prom = np.divide(prom, top, out=np.zeros_like(prom), where=top > 0)
    d0, dd = float(settings.tolerance), float(settings.tolerance_step)
    k = min(m, b)
    p_m = -np.sort(-prom, axis=1)[:, k - 1]  # the m-th largest prominence (0: fewer than m peaks)
    # Steps 2-5: Δ_n = Δ0 - n δ for the first n whose set has at least m peaks (m-th prominence > Δ_n),
    # and at the latest the first n with Δ_n <= 0 (every local maximum).
    n_last = int(np.ceil(d0 / dd))
    n_last += d0 - n_last * dd > 0  # the first n with Δ_n <= 0, exactly as Δ_n is computed
    n_last -= n_last > 0 and d0 - (n_last - 1) * dd <= 0
    n = np.where(p_m > d0, 0.0, np.floor((d0 - p_m) / dd) + 1.0)  # the first n with Δ_n < p_m ...
    n = np.where((n > 0) & (d0 - (n - 1) * dd < p_m), n - 1, n)  # ... corrected for rounding
    n = np.where(d0 - n * dd >= p_m, n + 1, n)
    delta = d0 - np.minimum(n, n_last) * dd
    chosen = (prom > delta[:, None]) & (prom > 0)
    score = np.where(chosen, power, -np.inf)
    order = np.argsort(-score, axis=1, kind="stable")[:, :m]
    valid = np.take_along_axis(score, order, axis=1) > -np.inf
    f = np.where(valid, np.asarray(freqs_hz, dtype=np.float64)[order], np.nan)
    p = np.where(valid, np.take_along_axis(power, order, axis=1), 0.0)
    if k < m:  # fewer bins than modes
        pad = ((0, 0), (0, m - k))
        f, p = np.pad(f, pad, constant_values=np.nan), np.pad(p, pad)
    return f.reshape(*lead, m), p.reshape(*lead, m)


def group_frequencies(peak_freqs_hz: NDArray[np.floating], n_modes: int) -> NDArray[np.float64]:
    """Steps 8-9: sort all channels' peak frequencies, cut at the ``m - 1`` largest intervals, average.

    Args:
        peak_freqs_hz: ``(W, L)`` peak frequencies of each window (all channels together; NaN
            entries are ignored).
        n_modes: ``m``.

    Returns:
        ``(W, m)`` modal frequency estimates ``ω̂_i`` in increasing order, Hz; NaN for groups a
        window has too few peaks to fill.

    >>> group_frequencies(np.array([[400.0, 100.0, 410.0, 110.0, 700.0, np.nan]]), 3).tolist()
    [[105.0, 405.0, 700.0]]
    """
    f = np.sort(np.asarray(peak_freqs_hz, dtype=np.float64), axis=1)  # NaN last
    w, length = f.shape
    m = int(n_modes)
    valid = ~np.isnan(f)
    gaps = np.where(valid[:, 1:] & valid[:, :-1], np.diff(f, axis=1), -np.inf)
    cut = np.zeros_like(gaps, dtype=bool)
    if m > 1 and length > 1:
        top = np.argsort(-gaps, axis=1, kind="stable")[:, : m - 1]
        np.put_along_axis(cut, top, True, axis=1)
        cut &= gaps > -np.inf
    group = np.concatenate((np.zeros((w, 1), dtype=np.int64), np.cumsum(cut, axis=1)), axis=1)
    member = (group[:, :, None] == np.arange(m)) & valid[:, :, None]  # (W, L, m)
    total = np.where(member, np.nan_to_num(f)[:, :, None], 0.0).sum(axis=1)
    count = member.sum(axis=1)
    return np.divide(total, count, out=np.full((w, m), np.nan), where=count > 0)


def modal_matrix(
    amplitude: NDArray[np.floating],
    freqs_hz: NDArray[np.floating],
    modal_freqs_hz: NDArray[np.floating],
    settings: ModalSettings,
) -> NDArray[np.float64]:
    """Eq. (9): ``Φ̂[w, k, i]``, channel ``k``'s amplitude at ``ω̂_i`` (0 where ``ω̂_i`` is NaN).

    Args:
        amplitude: ``(W, l, B)`` band amplitude spectra, m/s^2.
        freqs_hz: ``(B,)`` band frequencies.
        modal_freqs_hz: ``(W, m)`` modal frequencies.
        settings: ``peak_search_bins``.
    """
    a = np.asarray(amplitude, dtype=np.float64)
    f = np.asarray(freqs_hz, dtype=np.float64)
    om = np.asarray(modal_freqs_hz, dtype=np.float64)
    b = f.size
    near = np.clip(np.rint((np.nan_to_num(om) - f[0]) / settings.bin_hz).astype(np.int64), 0, b - 1)  # (W, m)
    s = settings.peak_search_bins
    idx = np.clip(near[:, :, None] + np.arange(-s, s + 1), 0, b - 1)  # (W, m, 2s+1)
    w, m, width = idx.shape
    gathered = np.take_along_axis(a[:, :, None, :], idx[:, None, :, :].reshape(w, 1, m * width)[:, :, None, :], axis=3)
    phi = gathered.reshape(w, a.shape[1], m, width).max(axis=3)
    return np.where(np.isnan(om)[:, None, :], 0.0, phi)


@dataclass(frozen=True, eq=False)  # arrays: compared by identity
class ModalEstimate:
    """The modal estimation of a batch of windows.

    Attributes:
        frequencies_hz: ``(W, m)`` modal frequencies ``ω̂_i``, increasing (NaN: not found).
        modal: ``(W, l, m)`` modal matrix ``Φ̂`` (eq. 9), m/s^2.
        peak_freqs_hz: ``(W, l, m)`` each channel's own peaks ``f_ki`` (step 6), decreasing power.
        peak_power: ``(W, l, m)`` their powers ``P_ki``, (m/s^2)^2.
    """

    frequencies_hz: NDArray[np.float64]
    modal: NDArray[np.float64]
    peak_freqs_hz: NDArray[np.float64]
    peak_power: NDArray[np.float64]


def estimate_modes(
    amplitude: NDArray[np.floating], freqs_hz: NDArray[np.floating], settings: ModalSettings
) -> ModalEstimate:
    """Steps 1-9 and eq. (9) for every window: the modal frequencies and the modal matrix.

    Args:
        amplitude: ``(W, l, B)`` from :func:`window_spectra`.
        freqs_hz: ``(B,)`` from :func:`window_spectra`.
        settings: the modal settings.
    """
    a = np.asarray(amplitude, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != np.size(freqs_hz):
        raise ValueError(f"amplitude must be (W, l, {np.size(freqs_hz)}), got shape {a.shape}")
    pf, pp = select_peaks(a, freqs_hz, settings)  # (W, l, m)
    om = group_frequencies(pf.reshape(a.shape[0], -1), settings.n_modes)
    return ModalEstimate(
        frequencies_hz=om, modal=modal_matrix(a, freqs_hz, om, settings), peak_freqs_hz=pf, peak_power=pp
    )


# ---------------------------------------------------------------------- features (Tables 2-4)
def _check_task(task: str) -> None:
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; allowed: {', '.join(TASKS)}")


def feature_names(task: str, settings: ModalSettings) -> tuple[str, ...]:
    """The name of every column of :func:`features` for ``task``, in order.

    >>> feature_names("direction", ModalSettings())[-3:]
    ('c.x/c.z[4]', 'c.x/c.z[5]', 'bp2')
    """
    _check_task(task)
    m, ch = settings.n_modes, channel_names(settings)
    modes = range(1, m + 1)
    names = ["q2", "q3", *(f"w[{i}]" for i in modes)]
    if task == "detection":
        names += [f"phi[{c}][{i}]" for c in ch for i in modes]
    elif task == "isolation":
        names += [f"|phi[{settings.end_effector_sensor}]|[{i}]" for i in modes]
        names += [f"{ch[k]}/{ch[k - 1]}[{i}]" for k in range(1, len(ch)) for i in modes]
    else:
        names += [f"phi[c.{a}][{i}]" for a in "xyz" for i in modes]
        names += [f"c.x/c.{a}[{i}]" for a in "yz" for i in modes]
        names.append("bp2")
    return tuple(names)


def feature_count(task: str, settings: ModalSettings) -> int:
    """Length of the feature vector of ``task`` (27, 27, 33 for the default settings)."""
    return len(feature_names(task, settings))


def _ratio(a: NDArray[np.float64], b: NDArray[np.float64], settings: ModalSettings) -> NDArray[np.float64]:
    floor = settings.ratio_floor_mps2
    if settings.relative == "log_ratio":
        return np.log10(np.maximum(a, floor) / np.maximum(b, floor))
    return a / np.maximum(b, floor)


def features(
    task: str,
    joint_pos: NDArray[np.floating],
    estimate: ModalEstimate,
    settings: ModalSettings,
    *,
    bp2_output: NDArray[np.floating] | None = None,
    part: NDArray[np.integer] | Sequence[int] | None = None,
) -> NDArray[np.float64]:
    """The network inputs of Tables 2-4 (columns: :func:`feature_names`).

    Args:
        task: "detection" (BP1), "isolation" (BP2) or "direction" (BP3).
        joint_pos: ``(W, dof)`` joint positions at each window's end (or ``(dof,)`` for all), rad.
        estimate: the windows' :class:`ModalEstimate`.
        settings: the modal settings.
        bp2_output: direction only: ``(W,)`` BP2's raw (single) output for each window.
        part: direction only: ``(W,)`` the isolation class index BP2 decided (its contact
            position sensor supplies the directional columns).

    Returns:
        ``(W, feature_count(task))``; a missing modal frequency reads 0 Hz (its modal values are 0).

    Raises:
        ValueError: bad task, shapes, or a direction row whose part has no direction sensor.
    """
    _check_task(task)
    om, phi = estimate.frequencies_hz, estimate.modal
    w = om.shape[0]
    q = np.asarray(joint_pos, dtype=np.float64)
    if q.ndim == 1:
        q = np.broadcast_to(q, (w, q.size))
    j2, j3 = settings.joint_indices
    if q.ndim != 2 or q.shape[0] != w or q.shape[1] <= max(j2, j3):
        raise ValueError(f"joint_pos must be (W={w}, dof > {max(j2, j3)}), got shape {q.shape}")
    cols = [q[:, [j2, j3]], np.nan_to_num(om)]
    if task == "detection":
        cols.append(phi.reshape(w, -1))
    elif task == "isolation":
        ee = list(settings.sensor_channels(settings.end_effector_sensor))
        cols.append(np.sqrt((phi[:, ee, :] ** 2).sum(axis=1)))
        cols.append(_ratio(phi[:, 1:, :], phi[:, :-1, :], settings).reshape(w, -1))
    else:
        if bp2_output is None or part is None:
            raise ValueError("direction features need bp2_output and part (BP2's output and decision)")
        y2 = np.asarray(bp2_output, dtype=np.float64).reshape(-1)
        pi = np.asarray(part).reshape(-1)
        if y2.size != w or pi.size != w:
            raise ValueError(f"bp2_output and part must have {w} entries, got {y2.size} and {pi.size}")
        bad = ~np.isin(pi, np.arange(len(ISOLATION_CLASSES)))
        if bad.any():
            raise ValueError(f"part must index {ISOLATION_CLASSES}, got {pi[bad][:3].tolist()}")
        dirs = np.empty((w, 3, phi.shape[2]))
        for p, sensor in enumerate(settings.direction_sensors):
            rows = pi == p
            if not rows.any():
                continue
            if sensor is None:
                raise ValueError(
                    f"part {ISOLATION_CLASSES[p]!r} has no direction sensor (direction_sensors="
                    f"{settings.direction_sensors!r}); BP3 applies to parts with one"
                )
            dirs[rows] = phi[rows][:, list(settings.sensor_channels(sensor)), :]
        cols.append(dirs.reshape(w, -1))
        cols.append(_ratio(dirs[:, [0, 0], :], dirs[:, [1, 2], :], settings).reshape(w, -1))
        cols.append(y2[:, None])
    return np.concatenate(cols, axis=1)


# ---------------------------------------------------------------------- ground-truth labels
def isolation_class(link: str) -> str:
    """BP2's class of a contact link: "link3" or "link4-6" (:data:`PART_LINKS`).

    Raises:
        ValueError: the link is on neither part.
    """
    for part, links in PART_LINKS.items():
        if link in links:
            return part
    raise ValueError(f"link {link!r} is on no isolation part; allowed: {[x for v in PART_LINKS.values() for x in v]}")


def direction_class(direction: NDArray[np.floating] | Sequence[float]) -> str:
    """BP3's class of a contact direction (or force) vector: its dominant world axis, "x", "y" or "z".

    >>> direction_class([0.2, -0.9, 0.1])
    'y'
    """
    v = np.asarray(direction, dtype=np.float64)
    if v.shape != (3,) or not np.isfinite(v).all() or not np.any(v):
        raise ValueError(f"direction must be a finite non-zero 3-vector, got {v.tolist()}")
    return DIRECTIONS[int(np.argmax(np.abs(v)))]

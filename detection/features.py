"""Vibration-spectrum features of the IMU paper (Sec. III-B): amplitude spectra of a moving window.

The input is the magnitude of the gravity-compensated acceleration (eq. 2) at 10 kHz. Every
``hop_samples`` samples (10: the classifier runs at 1 kHz) the amplitude spectrum of the last
``window_samples`` samples (4096, 0.41 s) is taken, and its bins up to ``max_freq_hz`` (512 Hz)
are the features.

Two implementations that agree to rounding: :func:`amplitude_spectra` for recorded data (one
real FFT per window, vectorised), and :class:`SlidingSpectrum` for the stream, a sliding DFT of
just the wanted bins (about 2000 complex multiply-adds per 1 ms step instead of a 4096-point FFT).

Amplitudes are single-sided: a sine of amplitude ``A`` on a bin centre reads ``A`` in that bin, and
a constant ``c`` reads ``c`` in bin 0.

Note on the paper's numbers: it states both "amplitudes until 512 Hz" and "512 inputs". With a
4096-sample window at 10 kHz the bins are 2.44 Hz apart, so 0-512 Hz is 210 bins (0-510.3 Hz), and
512 bins would reach 1248 Hz. The default follows the stated frequency (210 inputs); set
``max_freq_hz=1248.0`` for 512 inputs.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from envs.validate import check_int, check_number, check_positive

__all__ = [
    "FASTMATH",
    "SlidingDft",
    "SlidingSpectrum",
    "SpectrumSettings",
    "amplitude_scale",
    "amplitude_spectra",
    "slide",
    "slide_sample",
    "window_ends",
]


@dataclass(frozen=True, kw_only=True)
class SpectrumSettings:
    """Feature settings; saved with every model, and checked against the env that feeds it.

    Attributes:
        sample_rate_hz: IMU sample rate (the paper's 10 kHz).
        window_samples: samples per window (4096 = 0.4096 s at 10 kHz, Sec. III-B).
        hop_samples: samples between windows (10: features at 1 kHz, Sec. III-B).
        max_freq_hz: highest frequency kept (512 Hz, Sec. III-B).
        hold_s: how long a detected class is held after the network stops reporting it (50 ms,
            Sec. III-C.2).
        robot: the arm whose kinematics compensate gravity (eq. 1).
    """

    sample_rate_hz: float = 10_000.0
    window_samples: int = 4096
    hop_samples: int = 10
    max_freq_hz: float = 512.0
    hold_s: float = 0.05
    robot: str = "panda"

    def __post_init__(self) -> None:
        check_positive("sample_rate_hz", self.sample_rate_hz, unit="Hz")
        check_int("window_samples", self.window_samples, lo=16)
        check_int("hop_samples", self.hop_samples, lo=1, hi=self.window_samples)
        nyquist = self.sample_rate_hz / 2
        check_number("max_freq_hz", self.max_freq_hz, lo=0, hi=nyquist, lo_open=True, unit="Hz")
        check_number("hold_s", self.hold_s, lo=0, hi=1, unit="s")
        if not isinstance(self.robot, str):
            raise ValueError(f"robot must be a robot name, got {self.robot!r}")

    @property
    def n_bins(self) -> int:
        """Number of features: bins 0 ... floor(max_freq / bin spacing)."""
        return math.floor(self.max_freq_hz / self.bin_hz + 1e-9) + 1

    @property
    def bin_hz(self) -> float:
        """Bin spacing, Hz."""
        return self.sample_rate_hz / self.window_samples

    @property
    def frequencies_hz(self) -> NDArray[np.float64]:
        """Centre frequency of each feature, Hz."""
        return np.arange(self.n_bins) * self.bin_hz

    def to_dict(self) -> dict[str, Any]:
        """JSON-simple form (saved with a model)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SpectrumSettings:
        """Inverse of :meth:`to_dict`; a ValueError names unknown keys."""
        allowed = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise ValueError(f"unknown spectrum settings {unknown}; allowed: {', '.join(sorted(allowed))}")
        return cls(**data)


def amplitude_scale(settings: SpectrumSettings) -> NDArray[np.float64]:
    """Single-sided amplitude scale per bin: 1/N for DC (and Nyquist), 2/N otherwise."""
    n = settings.window_samples
    s = np.full(settings.n_bins, 2.0 / n)
    s[0] = 1.0 / n
    if n % 2 == 0 and settings.n_bins > n // 2:
        s[n // 2] = 1.0 / n
    return s


def window_ends(n_samples: int, settings: SpectrumSettings) -> NDArray[np.int64]:
    """Index of the last sample of each whole window in a record of ``n_samples``.

    Windows end on every ``hop_samples``-th sample counted from the record's start, so that a
    stream fed in blocks of ``hop_samples`` computes the same windows; the first one ends once
    ``window_samples`` samples have arrived.
    """
    hop, size = settings.hop_samples, settings.window_samples
    first = ((size + hop - 1) // hop) * hop - 1  # the first block end with a whole window behind it
    if n_samples <= first:
        return np.zeros(0, dtype=np.int64)
    return np.arange(first, n_samples, hop, dtype=np.int64)


def amplitude_spectra(
    signal: NDArray[np.floating], settings: SpectrumSettings, *, chunk_windows: int = 512
) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
    """Features of every window of a recorded 1-D signal.

    Args:
        signal: (N,) samples at ``settings.sample_rate_hz`` (the acceleration magnitude, m/s^2).
        settings: the feature settings.
        chunk_windows: windows transformed at once (bounds memory: 512 x 4096 doubles = 16 MB).

    Returns:
        ``(features, ends)``: (W, n_bins) float32 amplitudes (m/s^2) and the (W,) index of each
        window's last sample (see :func:`window_ends`).

    Example:
        >>> s = SpectrumSettings()
        >>> t = np.arange(8192) / s.sample_rate_hz
        >>> f, ends = amplitude_spectra(2.0 + 0.5 * np.sin(2 * np.pi * 100 * s.bin_hz * t), s)
        >>> round(float(f[0, 0]), 6), round(float(f[0, 100]), 6), f.shape[1]
        (2.0, 0.5, 210)
    """
    x = np.asarray(signal, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f"signal must be 1-D (the acceleration magnitude), got shape {x.shape}")
    ends = window_ends(x.size, settings)
    size, bins = settings.window_samples, settings.n_bins
    out = np.empty((ends.size, bins), dtype=np.float32)
    amp_scale = amplitude_scale(settings)
    if ends.size == 0:  # shorter than one window
        return out, ends
    view = np.lib.stride_tricks.sliding_window_view(x, size)
    for a in range(0, ends.size, chunk_windows):
        starts = ends[a : a + chunk_windows] - size + 1
        spectrum = np.fft.rfft(view[starts], axis=1)[:, :bins]
        out[a : a + starts.size] = np.abs(spectrum) * amp_scale
    return out, ends


class SlidingDft(NamedTuple):
    """A sliding DFT's state, as :func:`slide` takes it (every array updated in place).

    Attributes:
        buffer: (N,) ring buffer of the last N samples.
        dft: (2, bins) real and imaginary parts of the running DFT of the wanted bins.
        twiddle: (2, bins) ``cos`` and ``sin`` of ``2 pi k / N``.
        scale: (bins,) single-sided amplitude scale per bin.
        features: (bins,) the amplitudes of the latest window that ended.
        counters: (3,) int64: samples seen, ring position, samples since the last exact refresh.
    """

    buffer: NDArray[np.float64]
    dft: NDArray[np.float64]
    twiddle: NDArray[np.float64]
    scale: NDArray[np.float64]
    features: NDArray[np.float64]
    counters: NDArray[np.int64]


class SlidingSpectrum:
    """Streaming features: a sliding DFT of the wanted bins over a ring buffer.

    Feed blocks of samples with :meth:`push`; after every ``hop_samples`` samples with a whole window
    behind them, :meth:`push` returns the features of the latest window (the same numbers
    :func:`amplitude_spectra` gives for it, to about 1e-9 relative). Rounding drift is removed by an
    exact recomputation every ``refresh_windows`` windows. The compiled update :func:`slide` on
    :attr:`args` (the :class:`SlidingDft` as a plain tuple) is the one
    :class:`detection.SpectrumDetector` runs inside its streaming cycle.

    Args:
        settings: the feature settings.
        refresh_windows: windows between exact recomputations of the running DFT.
    """

    def __init__(self, settings: SpectrumSettings, *, refresh_windows: int = 4096) -> None:
        self.settings = settings
        n, bins = settings.window_samples, settings.n_bins
        angle = 2 * np.pi * np.arange(bins) / n
        self.kernel = SlidingDft(
            np.zeros(n),
            np.zeros((2, bins)),
            np.stack((np.cos(angle), np.sin(angle))),
            amplitude_scale(settings),
            np.zeros(bins),
            np.zeros(3, dtype=np.int64),
        )
        self.args = tuple(self.kernel)  # what slide takes (a plain tuple: numba types it in C)
        self.refresh_samples = int(refresh_windows) * settings.hop_samples  # samples between exact refreshes
        self.reset()

    @property
    def features(self) -> NDArray[np.float64]:
        """(bins,) the amplitudes of the latest window that ended (reused: copy it to keep it)."""
        return self.kernel.features

    @property
    def counters(self) -> NDArray[np.int64]:
        """(3,) samples seen, ring position, samples since the last exact refresh."""
        return self.kernel.counters

    def reset(self) -> None:
        """Empty the window."""
        self.kernel.buffer[:] = 0.0
        self.kernel.dft[:] = 0.0
        self.kernel.counters[:] = 0

    @property
    def samples_seen(self) -> int:
        """Samples pushed since the last reset."""
        return int(self.kernel.counters[0])

    def push(self, samples: NDArray[np.floating]) -> NDArray[np.float64] | None:
        """Add samples (1-D); the latest window's features when a window ended in this block.

        The returned array is reused by the next call: copy it to keep it.
        """
        x = np.asarray(samples, dtype=np.float64)
        if x.ndim != 1:
            raise ValueError(f"samples must be 1-D, got shape {x.shape}")
        ready = slide(x, self.args, self.settings.hop_samples)
        self.refresh_if_due()
        return self.kernel.features if ready else None

    def refresh_if_due(self) -> None:
        """Recompute the running DFT from the buffer (removes accumulated rounding) once it is due."""
        counters = self.kernel.counters
        if counters[2] < self.refresh_samples:
            return
        pos = int(counters[1])
        buffer = self.kernel.buffer
        window = np.concatenate((buffer[pos:], buffer[:pos]))
        spectrum = np.fft.rfft(window)[: self.settings.n_bins]
        self.kernel.dft[0], self.kernel.dft[1] = spectrum.real, spectrum.imag
        counters[2] = 0


# The sliding DFT's arithmetic may be reassociated and fused (it is a long recursion whose exact
# refresh bounds the drift); the shipped models were trained and tested with it.
FASTMATH = {"reassoc", "contract"}


@njit(cache=True, fastmath=FASTMATH)
def slide(x, sdft, hop):  # pragma: no cover - compiled
    """:func:`slide_sample` for each sample of ``x`` (1-D); whether a window ended in ``x``."""
    ready = False
    for i in range(x.size):
        if slide_sample(x[i], sdft, hop):
            ready = True
    return ready


@njit(cache=True, fastmath=FASTMATH, inline="always")
def slide_sample(x, sdft, hop):  # pragma: no cover - compiled
    """One sample into the sliding DFT ``sdft`` (a :class:`SlidingDft` as a plain tuple, updated in place).

    ``X_k(n+1) = (X_k(n) + x[n+1] - x[n+1-N]) e^{+2 pi i k / N}`` keeps ``X_k`` the DFT of the last
    N samples with the oldest sample at index 0, which is the batch (rfft) convention. When a window
    ends on a hop boundary with this sample, ``features`` gets its amplitudes and the result is True.
    Inlined into its compiled callers (a streaming detector computes each sample just before).
    """
    buffer, dft, twiddle, scale, features, counters = sdft
    n = buffer.size
    pos = counters[1]
    d = x - buffer[pos]
    buffer[pos] = x
    pos += 1
    if pos == n:
        pos = 0
    counters[1] = pos
    re, im = dft[0], dft[1]
    cr, ci = twiddle[0], twiddle[1]
    for k in range(dft.shape[1]):  # X_k <- (X_k + d) e^{2 pi i k / N}
        a = re[k] + d
        b = im[k]
        re[k] = a * cr[k] - b * ci[k]
        im[k] = a * ci[k] + b * cr[k]
    counters[0] += 1
    counters[2] += 1
    seen = counters[0]
    if seen >= n and seen % hop == 0:
        for k in range(dft.shape[1]):
            features[k] = np.sqrt(re[k] * re[k] + im[k] * im[k]) * scale[k]
        return True
    return False

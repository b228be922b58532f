"""Sensor models: MEMS accelerometer/gyroscope chains and the link-side joint sensors.

A MEMS channel takes the true signal on the simulation's fine grid (bins of 25 us, 40 kHz), adds
white noise of the datasheet density, passes a second-order anti-alias filter, samples at the
sensor's own rate (any rate: samples fall on the sensor's clock, interpolated between bins),
clips at full scale and quantises to the register width. Every sensor is described by a frozen
spec and a mount (link and offset), so an env can carry several: the flange IMU of the IMU paper,
or the modal paper's uniaxial accelerometer near joint 2 and triaxial one at the end effector.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy.signal import butter

from envs.validate import check_int, check_non_negative, check_number, check_positive

__all__ = [
    "G0",
    "ImuSpec",
    "JointSensorKernel",
    "JointSensorSpec",
    "JointSensors",
    "MemsChannels",
    "MemsKernel",
    "joint_readings",
    "mems_block",
]

G0 = 9.80665  # standard gravity, m/s^2


@dataclass(frozen=True, kw_only=True)
class ImuSpec:
    """A MEMS IMU, by default the TDK ICM-42688-P of the IMU paper (docs/physics.md section 4).

    Attributes:
        sample_rate_hz: output rate (10 kHz in the paper's DAQ).
        accel_range_g: accelerometer full scale, +-g.
        accel_bits: register width.
        accel_noise_density_ug_per_sqrt_hz: white-noise density.
        gyro_range_dps: gyroscope full scale, +-deg/s.
        gyro_bits: register width.
        gyro_noise_density_mdps_per_sqrt_hz: white-noise density.
        aaf_cutoff_hz: -3 dB frequency of the 2nd-order anti-alias filter.
        noise_scale: multiplier on both noise densities (domain randomisation x1-1.5).
    """

    sample_rate_hz: float = 10_000.0  # IMU paper Sec. IV, DAQ at 10 kS/s/ch
    accel_range_g: float = 16.0  # IMU paper Sec. IV, +-16 g
    accel_bits: int = 16  # DS-000347: 16-bit data registers
    accel_noise_density_ug_per_sqrt_hz: float = 70.0  # DS-000347 v1.7, low-noise mode
    gyro_range_dps: float = 2000.0  # DS-000347
    gyro_bits: int = 16
    gyro_noise_density_mdps_per_sqrt_hz: float = 2.8  # DS-000347 v1.7
    aaf_cutoff_hz: float = 1962.0  # ICM-42688-P AAF table (Betaflight aafLUT42688) [V]
    noise_scale: float = 1.0

    def __post_init__(self) -> None:
        # The fine grid is 40 kHz: a sensor samples at most at its rate, and filters below its Nyquist.
        check_number("sample_rate_hz", self.sample_rate_hz, lo=0, hi=40_000, lo_open=True, unit="Hz")
        check_number("aaf_cutoff_hz", self.aaf_cutoff_hz, lo=0, hi=20_000, lo_open=True, hi_open=True, unit="Hz")
        for name in ("accel_range_g", "gyro_range_dps", "noise_scale"):
            check_positive(name, getattr(self, name))
        for name in ("accel_bits", "gyro_bits"):
            check_int(name, getattr(self, name), lo=2, hi=32)

    @property
    def accel_lsb_mps2(self) -> float:
        """Accelerometer resolution, m/s^2 per LSB (2048 LSB/g at +-16 g, 16 bit)."""
        return self.accel_range_g * G0 / 2 ** (self.accel_bits - 1)

    @property
    def gyro_lsb_radps(self) -> float:
        """Gyroscope resolution, rad/s per LSB."""
        return math.radians(self.gyro_range_dps) / 2 ** (self.gyro_bits - 1)


class MemsKernel(NamedTuple):
    """A MEMS chain on whole-bin sample instants, as :func:`mems_block` takes it.

    Attributes:
        fused_t: (2 + block_bins, n_out + 2) the picked outputs' and the next state's response to the
            filter state and the block's inputs (``[[obs, T], [A^n, ctrl]]`` at the picks), transposed:
            a row per input, so that :func:`mems_block` advances every output along one contiguous row.
        state: (2, n_channels) the anti-alias filter's state, updated in place.
        noise_sigma: (n_channels,) white-noise RMS per bin.
        full_scale: (n_channels,) clip level.
        lsb: (n_channels,) quantisation step.
    """

    fused_t: NDArray[np.float64]
    state: NDArray[np.float64]
    noise_sigma: NDArray[np.float64]
    full_scale: NDArray[np.float64]
    lsb: NDArray[np.float64]


class MemsChannels:
    """Noise, anti-alias filter, sampling on the sensor clock, clipping and quantisation.

    One instance handles ``n_channels`` channels that share rate and filter (for example the three
    accelerometer axes), each with its own full scale, LSB and noise.

    Args:
        bin_dt_s: width of the fine input grid, s.
        sample_rate_hz: output rate.
        aaf_cutoff_hz: anti-alias -3 dB frequency (2nd-order Butterworth, bilinear on the grid).
        full_scale: per-channel clip level, in signal units.
        lsb: per-channel quantisation step.
        noise_density: per-channel white-noise density, units/sqrt(Hz).
        block_bins: bins per call (the world step), to precompute the block response.
    """

    def __init__(
        self,
        *,
        bin_dt_s: float,
        sample_rate_hz: float,
        aaf_cutoff_hz: float,
        full_scale: NDArray[np.float64],
        lsb: NDArray[np.float64],
        noise_density: NDArray[np.float64],
        block_bins: int,
    ) -> None:
        fine_rate = 1.0 / bin_dt_s
        if sample_rate_hz > fine_rate:
            raise ValueError(f"sample_rate_hz {sample_rate_hz} exceeds the simulation grid {fine_rate} Hz")
        if aaf_cutoff_hz >= 0.5 * fine_rate:
            raise ValueError(f"aaf_cutoff_hz {aaf_cutoff_hz} must be below half the grid rate {fine_rate / 2}")
        self.full_scale = np.asarray(full_scale, dtype=float)
        self.lsb = np.asarray(lsb, dtype=float)
        self.noise_sigma = np.asarray(noise_density, dtype=float) * math.sqrt(0.5 * fine_rate)
        self.n_channels = self.full_scale.size
        self.bin_dt_s = bin_dt_s
        self.sample_period_bins = fine_rate / sample_rate_hz
        self.block_bins = block_bins
        b, a = butter(2, aaf_cutoff_hz / (0.5 * fine_rate))
        # State space of the biquad (direct form II transposed) and its block response.
        a_mat = np.array([[-a[1], 1.0], [-a[2], 0.0]])
        b_vec = np.array([b[1] - a[1] * b[0], b[2] - a[2] * b[0]])
        c_vec = np.array([1.0, 0.0])
        n = block_bins
        powers = [np.eye(2)]
        for _ in range(n):
            powers.append(a_mat @ powers[-1])
        # y_k = c A^k x0 + b0 u_k + sum_{j<k} c A^(k-1-j) B u_j
        self._obs = np.array([c_vec @ powers[k] for k in range(n)])  # (n, 2)
        impulse = np.array([b[0]] + [c_vec @ powers[k - 1] @ b_vec for k in range(1, n)])
        idx = np.arange(n)
        lag = idx[:, None] - idx[None, :]
        self._toeplitz = np.where(lag >= 0, impulse[np.clip(lag, 0, n - 1)], 0.0)  # (n, n)
        self._a_n = powers[n]
        self._ctrl = np.array([powers[n - 1 - j] @ b_vec for j in range(n)])  # (n, 2)
        self._ctrl_t = np.ascontiguousarray(self._ctrl.T)
        self._inv_lsb = 1.0 / self.lsb
        self._no_extra = np.zeros(self.n_channels)
        period = self.sample_period_bins
        # On a whole number of bins per sample, and whole samples per block, the picks never move.
        whole = abs(period - round(period)) < 1e-9 and abs(n / period - round(n / period)) < 1e-9
        self._fixed_picks = np.arange(round(period) - 1, n, round(period)) if whole else None
        self._state = np.zeros((2, self.n_channels))
        self.kernel: MemsKernel | None = None  # the compiled block's arguments, on fixed picks only
        self.args: tuple | None = None  # the same as the plain tuple the kernel takes
        if self._fixed_picks is not None:
            picks = self._fixed_picks
            fused = np.vstack(
                [
                    np.hstack([self._obs[picks], self._toeplitz[picks]]),
                    np.hstack([self._a_n, self._ctrl_t]),
                ]
            )
            fused_t = np.ascontiguousarray(fused.T)
            self.kernel = MemsKernel(fused_t, self._state, self.noise_sigma, self.full_scale, self.lsb)
            self.args = tuple(self.kernel)
        self.reset()

    def reset(self, *, initial: NDArray[np.float64] | None = None) -> None:
        """Start the filter settled at the constant input ``initial`` (zero if None), clock at 0."""
        x0 = np.zeros(self.n_channels) if initial is None else np.asarray(initial, dtype=float)
        # Block-periodic steady state: x = A^n x + sum_j ctrl_j x0.
        self._state[:] = np.linalg.solve(np.eye(2) - self._a_n, self._ctrl.sum(axis=0)[:, None] * x0[None, :])
        self._last = x0.copy()
        self._next = self.sample_period_bins  # position of the next sample, bins from the block start
        self._noise_left = 0

    def process(
        self, signal: NDArray[np.float64], rng: np.random.Generator, extra_noise: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        """Filter a block ``(block_bins, n_channels)`` and return the samples that fall in it.

        Samples fall every ``sample_period_bins`` on a clock that runs across blocks; at 10 kHz on a
        40 kHz grid that is exactly every 4th bin end, at other rates a linear interpolation between
        bin ends. The first sample of a stream falls one period after :meth:`reset`.

        Args:
            signal: true signal on the bins, (block_bins, n_channels).
            rng: the noise source.
            extra_noise: per-channel RMS of further white noise on the bins (added in quadrature),
                for example the drives' broadband vibration; None for none.
        """
        if signal.shape != (self.block_bins, self.n_channels):
            raise ValueError(f"signal must have shape {(self.block_bins, self.n_channels)}, got {signal.shape}")
        extra = self._no_extra if extra_noise is None else extra_noise
        if self.args is not None:
            # One product gives the picked outputs and the next state: [[obs, T], [A^n, ctrl]] @ [x; u].
            samples = np.empty((self._fixed_picks.size, self.n_channels))
            mems_block(self.args, signal, self.draw_noise(rng), extra, samples)
            self._last = samples[-1]
            return samples
        u = signal + self.draw_noise(rng) * np.sqrt(self.noise_sigma**2 + extra**2)
        # General rate: filter every bin, then sample on the sensor clock.
        y = self._obs @ self._state + self._toeplitz @ u
        self._state[:] = self._a_n @ self._state + self._ctrl_t @ u
        times = np.arange(self._next, self.block_bins + 1e-9, self.sample_period_bins)
        self._next = (times[-1] + self.sample_period_bins if times.size else self._next) - self.block_bins
        ends = np.vstack([self._last[None, :], y])  # values at positions 0 (last block's end) .. n
        lo = np.floor(times + 1e-9).astype(int)
        frac = np.minimum(np.maximum(times - lo, 0.0), 1.0)[:, None]
        samples = ends[lo] * (1.0 - frac) + ends[np.minimum(lo + 1, self.block_bins)] * frac
        self._last = y[-1]
        clipped = np.minimum(np.maximum(samples, -self.full_scale), self.full_scale - self.lsb)
        return np.rint(clipped * self._inv_lsb) * self.lsb

    @property
    def fixed_picks(self) -> bool:
        """Whether samples fall on whole bins at the same places in every block (the fast path)."""
        return self._fixed_picks is not None

    def draw_noise(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """Unit white noise (block_bins, n_channels) for the next block, drawn from ``rng`` in batches
        of blocks (it is the hot path); a view that a later draw may overwrite."""
        if self._noise_left == 0:
            self._noise_buf = rng.standard_normal((64, self.block_bins, self.n_channels))
            self._noise_left = 64
        self._noise_left -= 1
        return self._noise_buf[self._noise_left]


@dataclass(frozen=True, kw_only=True)
class JointSensorSpec:
    """Link-side joint torque sensors and encoders at the world rate.

    Attributes:
        torque_noise_nm: white noise of each torque sensor (docs/physics.md section 3 suggests 0.02-0.05) [R].
        torque_bias_nm: per-episode bias drawn uniformly in +-this (docs/physics.md section 3: 0.1-0.3) [R].
        position_resolution_rad: encoder quantisation (19-bit absolute encoder class) [R].
        velocity_noise_radps: white noise of the velocity estimate [R].
        velocity_range_radps: the velocity estimate saturates here [R].
        torque_range_nm: the torque sensors saturate here (above every joint's effort limit) [R].
    """

    torque_noise_nm: float = 0.03
    torque_bias_nm: float = 0.2
    position_resolution_rad: float = 2.0 * math.pi / 2**19
    velocity_noise_radps: float = 1e-3
    velocity_range_radps: float = 10.0
    torque_range_nm: float = 400.0

    def __post_init__(self) -> None:
        for name in ("torque_noise_nm", "torque_bias_nm", "velocity_noise_radps"):
            check_non_negative(name, getattr(self, name))
        for name in ("position_resolution_rad", "velocity_range_radps", "torque_range_nm"):
            check_positive(name, getattr(self, name))


class JointSensorKernel(NamedTuple):
    """The joint sensors' settings and biases, as :func:`joint_readings` takes them.

    Attributes:
        bias: (dof,) this episode's torque biases, Nm (written in place on reset).
        resolution: encoder quantisation, rad.
        vel_noise: velocity noise RMS, rad/s.
        torque_noise: torque noise RMS, Nm.
        vel_range: velocity saturation, rad/s.
        torque_range: torque saturation, Nm.
    """

    bias: NDArray[np.float64]
    resolution: float
    vel_noise: float
    torque_noise: float
    vel_range: float
    torque_range: float


class JointSensors:
    """Measured joint torque, position and velocity from the true ones."""

    def __init__(self, spec: JointSensorSpec, dof: int) -> None:
        self.spec = spec
        self.dof = dof
        self.bias = np.zeros(dof)
        self._noise_left = 0
        self.kernel = JointSensorKernel(
            self.bias,
            float(spec.position_resolution_rad),
            float(spec.velocity_noise_radps),
            float(spec.torque_noise_nm),
            float(spec.velocity_range_radps),
            float(spec.torque_range_nm),
        )
        self.args = tuple(self.kernel)  # what the kernels take

    def reset(self, rng: np.random.Generator) -> None:
        """Draw this episode's torque biases."""
        self.bias[:] = rng.uniform(-self.spec.torque_bias_nm, self.spec.torque_bias_nm, self.dof)
        self._noise_left = 0

    def measure(
        self,
        q: NDArray[np.float64],
        dq: NDArray[np.float64],
        tau: NDArray[np.float64],
        rng: np.random.Generator,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(q, dq, tau)`` as the sensors report them."""
        out = np.empty((3, self.dof))
        joint_readings(q, dq, tau, self.args, self.draw_noise(rng), out)
        return out[0], out[1], out[2]

    def draw_noise(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """Unit white noise (2, dof) for the next reading (velocity, torque), drawn in batches."""
        if self._noise_left == 0:  # drawn in batches: this runs every millisecond
            self._noise_buf = rng.standard_normal((256, 2, self.dof))
            self._noise_left = 256
        self._noise_left -= 1
        return self._noise_buf[self._noise_left]


@njit(cache=True)
def mems_block(mems, signal, noise, extra, out):  # pragma: no cover - compiled
    """Noise, filter and pick at whole-bin sample instants, clip, quantise; the filter state in place.

    Args:
        mems: the :class:`MemsKernel`.
        signal: (block_bins, n_channels) true input on the bins.
        noise: (block_bins, n_channels) unit white noise.
        extra: (n_channels,) RMS of further white noise (the drives' broadband part).
        out: (n_out, n_channels) the samples.

    Each output row is ``fused[r, :2] @ x0 + sum_j fused[r, 2 + j] u_j`` (``fused = fused_t.T``),
    accumulated in that order; the rows' sums advance together over the bins (independent chains, the
    same arithmetic each, along one contiguous row of ``fused_t`` per bin).
    """
    fused_t, state, noise_sigma, full_scale, lsb = mems
    n_out = out.shape[0]
    n_bins, n_ch = signal.shape
    n_rows = n_out + 2
    sigma = np.sqrt(noise_sigma**2 + extra**2)
    acc = np.empty(n_rows)
    for c in range(n_ch):
        x0, x1 = state[0, c], state[1, c]
        for r in range(n_rows):
            acc[r] = fused_t[0, r] * x0 + fused_t[1, r] * x1
        for j in range(n_bins):
            u = signal[j, c] + noise[j, c] * sigma[c]
            row = fused_t[2 + j]
            for r in range(n_rows):
                acc[r] += row[r] * u
        lo, hi, q = -full_scale[c], full_scale[c] - lsb[c], lsb[c]
        for r in range(n_out):
            out[r, c] = np.rint(min(max(acc[r], lo), hi) / q) * q
        state[0, c], state[1, c] = acc[n_out], acc[n_out + 1]


@njit(cache=True)
def joint_readings(q, dq, tau, sensors, noise, out):  # pragma: no cover - compiled
    """Quantised positions, noisy velocities, biased noisy torques, each within range (rows of ``out``).

    ``sensors`` is the :class:`JointSensorKernel`, ``noise`` (2, dof) unit noise (velocity, torque).
    """
    bias, resolution, vel_noise, torque_noise, vel_range, torque_range = sensors
    for i in range(q.size):
        out[0, i] = np.rint(q[i] / resolution) * resolution
        out[1, i] = min(max(dq[i] + vel_noise * noise[0, i], -vel_range), vel_range)
        out[2, i] = min(max(tau[i] + bias[i] + torque_noise * noise[1, i], -torque_range), torque_range)

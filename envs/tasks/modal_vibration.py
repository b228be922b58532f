"""The structural vibration of ModalTest-v0: impacts on the links, modal response, accelerometer chains.

Per control step, :meth:`ModalVibration.block` takes the configuration the simulation reached and
returns each accelerometer's samples of the step:

1. **Impacts** (:class:`ImpactEvent`, drawn by the task): at its onset an impact takes the modes of
   the configuration it meets (:meth:`envs.physics.link_modes.LinkStructure.modes`, eqs. 5-7) and
   its modal force ``Γ_i(t) = φ_iᵀ F(t)`` (force and moment at the contact point); the hammer's or the
   hand's force pulse (:mod:`envs.physics.impactors`) drives the modes on the 40 kHz grid
   (:data:`envs.world.timing.BIN_DT_S`) by exact modal integration (:func:`envs.physics.link_modes.modal_response`).
   An impact keeps its modes while it rings (:attr:`ModalVibrationSpec.ring_s`): over 0.6 s the arm
   moves a few degrees at most, and the frequencies move by a few per cent (the test of
   ``test_link_modes`` measures it); several ringing impacts superpose.
2. **Motion**: the sensor points' rigid-body acceleration along their axes (second difference of
   their positions over the control steps, held over the step); gravity is not sensed (IEPE
   piezoelectric accelerometers are AC coupled [R]). The drives' broadband roughness
   (:class:`envs.physics.drive_vibration.DriveVibrationSpec`, 0.05 m/s^2 RMS per rad/s of summed
   joint speed [R]) is white noise on the bins while the arm moves.
3. **Sensors**: each accelerometer through the project's MEMS chain (:class:`envs.world.sensors.MemsChannels`:
   noise, 2nd-order anti-alias filter, sampling on its own clock, clipping, quantisation), with
   :class:`AccelerometerSpec`'s IEPE sensor and NI-9232 values.

The modal model is driven by PyBullet's configuration at every step; it is not a PyBullet body
(PyBullet's rigid links have no modes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from envs.physics.drive_vibration import DriveVibrationSpec
from envs.physics.impactors import HammerImpact, HandImpact
from envs.physics.link_modes import LinkModes, LinkStructure, SensorMount, modal_response
from envs.world.sensors import G0, MemsChannels
from envs.world.timing import BIN_DT_S

__all__ = ["AccelerometerSpec", "ImpactEvent", "ModalVibration", "ModalVibrationSpec"]


@dataclass(frozen=True, kw_only=True)
class AccelerometerSpec:
    """An IEPE accelerometer on the NI-9232 (the modal paper's 1A113E / 1A114A, Sec. 2.2).

    Attributes:
        sample_rate_hz: the DAQ's rate (3.2 kHz, Sec. 3.1).
        range_g: full scale (IEPE 100 mV/g class: +-50 g [R]).
        bits: the DAQ's resolution (NI-9232: 24 bit [R]).
        noise_density_ug_per_sqrt_hz: sensor and DAQ noise (IEPE 100 mV/g class, about 10 ug/sqrt(Hz) [R]).
        aaf_cutoff_hz: the anti-alias filter's -3 dB frequency: the NI-9232's alias-free bandwidth
            0.45 fs [R] (1440 Hz at 3.2 kHz), modelled by the chain's 2nd-order Butterworth; None: 0.45 fs.
    """

    sample_rate_hz: float = 3200.0
    range_g: float = 50.0
    bits: int = 24
    noise_density_ug_per_sqrt_hz: float = 10.0
    aaf_cutoff_hz: float | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.sample_rate_hz, int | float) and 100.0 <= self.sample_rate_hz <= 20_000.0):
            raise ValueError(f"sample_rate_hz must be in [100, 20000] Hz, got {self.sample_rate_hz!r}")
        if not (isinstance(self.range_g, int | float) and self.range_g > 0):
            raise ValueError(f"range_g must be positive, got {self.range_g!r}")
        if not (isinstance(self.bits, int) and 8 <= self.bits <= 32):
            raise ValueError(f"bits must be an integer in [8, 32], got {self.bits!r}")
        if not self.noise_density_ug_per_sqrt_hz >= 0:
            raise ValueError(f"noise_density_ug_per_sqrt_hz must be >= 0, got {self.noise_density_ug_per_sqrt_hz!r}")
        if self.aaf_cutoff_hz is not None and not 0 < self.aaf_cutoff_hz < 0.5 * self.sample_rate_hz:
            raise ValueError(
                f"aaf_cutoff_hz must be in (0, {0.5 * self.sample_rate_hz:g}) Hz (below Nyquist), "
                f"got {self.aaf_cutoff_hz!r}"
            )

    @property
    def cutoff_hz(self) -> float:
        """The anti-alias filter's -3 dB frequency, Hz."""
        return 0.45 * self.sample_rate_hz if self.aaf_cutoff_hz is None else float(self.aaf_cutoff_hz)


@dataclass(frozen=True, kw_only=True)
class ImpactEvent:
    """One impact of an episode.

    Attributes:
        time_s: its first touch, episode time, s.
        contact: index into the structure's contact points.
        link: the struck URDF link.
        axis: 0, 1, 2: the base-frame axis of the force (x, y, z).
        sign: +1 or -1 along that axis.
        impactor: "hammer" or "hand".
        speed_mps: the impactor's speed at the touch.
    """

    time_s: float
    contact: int
    link: str
    axis: int
    sign: float
    impactor: str
    speed_mps: float

    @property
    def direction(self) -> NDArray[np.float64]:
        """The unit force direction, base frame."""
        d = np.zeros(3)
        d[self.axis] = self.sign
        return d


@dataclass(frozen=True, kw_only=True)
class ModalVibrationSpec:
    """How long impacts ring and what the drives add.

    Attributes:
        ring_s: how long an impact's modes are integrated after its touch (its lowest in-band mode,
            50 Hz at ζ = 1.6 %, has decayed by 20 dB after 0.46 s [D]), s.
        drive_broadband_mps2_per_radps: the drives' roughness, RMS per rad/s of summed joint speed.
    """

    ring_s: float = 0.6
    drive_broadband_mps2_per_radps: float = DriveVibrationSpec().broadband_mps2_per_radps

    def __post_init__(self) -> None:
        if not 0.05 <= self.ring_s <= 5.0:
            raise ValueError(f"ring_s must be in [0.05, 5] s, got {self.ring_s!r}")
        if not self.drive_broadband_mps2_per_radps >= 0:
            raise ValueError(
                f"drive_broadband_mps2_per_radps must be >= 0, got {self.drive_broadband_mps2_per_radps!r}"
            )


class _Ringing:
    """An impact being integrated: its modes, modal state and force pulse on the bins."""

    __slots__ = ("event", "force", "gamma", "modes", "peak", "point", "state", "t_c")

    def __init__(self, event: ImpactEvent, modes: LinkModes, point: NDArray[np.float64], model) -> None:
        self.event = event
        self.modes = modes
        self.point = point
        self.state = np.zeros((2, modes.freqs_hz.size))
        self.gamma = modes.modal_force(event.contact, event.direction, point)  # per newton along the direction
        self.force = model
        self.peak, self.t_c = model.peak_and_duration(event.speed_mps)


class ModalVibration:
    """Accelerometer blocks of the link structure under impacts and motion, one control step at a time.

    Args:
        structure: the link structure (sensors and contact points).
        accelerometer: the sensor chain shared by every mount.
        control_dt_s: the control period (a whole number of bins; ``rate x period`` whole samples).
        spec: ringing and drive noise.

    Raises:
        ValueError: the period does not give a whole number of samples per step.
    """

    def __init__(
        self,
        structure: LinkStructure,
        accelerometer: AccelerometerSpec,
        *,
        control_dt_s: float,
        spec: ModalVibrationSpec | None = None,
    ) -> None:
        self.structure = structure
        self.accelerometer = accelerometer
        self.spec = spec or ModalVibrationSpec()
        self.bins = round(control_dt_s / BIN_DT_S)
        k = accelerometer.sample_rate_hz * control_dt_s
        if abs(k - round(k)) > 1e-9 or round(k) < 1:
            raise ValueError(
                f"sample_rate_hz x control_dt_s must be a whole number of samples, got "
                f"{accelerometer.sample_rate_hz:g} Hz x {control_dt_s:g} s = {k:g}"
            )
        self.samples_per_step = round(k)
        self.control_dt_s = self.bins * BIN_DT_S
        self._hammer, self._hand = HammerImpact(), HandImpact()
        fs = accelerometer.range_g * G0
        lsb = 2 * fs / 2**accelerometer.bits
        noise = accelerometer.noise_density_ug_per_sqrt_hz * 1e-6 * G0
        self.mounts: tuple[SensorMount, ...] = structure.sensors
        self._chains = [
            MemsChannels(
                bin_dt_s=BIN_DT_S,
                sample_rate_hz=accelerometer.sample_rate_hz,
                aaf_cutoff_hz=accelerometer.cutoff_hz,
                full_scale=np.full(len(m.axes), fs),
                lsb=np.full(len(m.axes), lsb),
                noise_density=np.full(len(m.axes), noise),
                block_bins=self.bins,
            )
            for m in self.mounts
        ]
        self._split = np.cumsum([len(m.axes) for m in self.mounts])[:-1]
        self.reset([])

    def reset(self, events: list[ImpactEvent]) -> None:
        """A new episode with these impacts (time order); the chains settle at zero."""
        self.events = sorted(events, key=lambda e: e.time_s)
        self._next = 0
        self._ringing: list[_Ringing] = []
        self.time_s = 0.0
        self._pos_hist: list[NDArray[np.float64]] = []
        for c in self._chains:
            c.reset()
        self.last_force_n = np.zeros(self.bins)
        self.last_force_vec_n = np.zeros(3)
        self.started: list[tuple[ImpactEvent, NDArray[np.float64], float]] = []  # (event, point, peak force)

    def _model(self, impactor: str) -> HammerImpact | HandImpact:
        return self._hammer if impactor == "hammer" else self._hand

    def _motion(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Rigid-body acceleration along every channel's axis (second difference over the steps)."""
        place = self.structure._placements(q)
        pos, axes = [], []
        for m in self.mounts:
            rot, org = place[m.link]
            pos.append(org + rot @ np.asarray(m.offset_m))
            axes.extend(np.asarray(m.axes) @ rot.T)
        pos = np.asarray(pos)
        self._pos_hist = [*self._pos_hist[-2:], pos]
        if len(self._pos_hist) < 3:
            return np.zeros(len(axes))
        p0, p1, p2 = self._pos_hist
        acc = (p2 - 2 * p1 + p0) / self.control_dt_s**2
        per_channel = np.repeat(acc, [len(m.axes) for m in self.mounts], axis=0)
        return np.einsum("ij,ij->i", per_channel, np.asarray(axes))

    def prime(self, q: NDArray[np.float64]) -> None:
        """Start the motion history at rest at ``q`` (the episode's first configuration)."""
        self._pos_hist = []
        for _ in range(2):
            self._motion(np.asarray(q, dtype=np.float64))

    def block(
        self, q: NDArray[np.float64], dq: NDArray[np.float64], rng: np.random.Generator
    ) -> dict[str, NDArray[np.float64]]:
        """The samples of the next control step, per mount name: ``(K,)`` uniaxial, ``(K, 3)`` triaxial.

        Args:
            q: the configuration at the step's end, rad.
            dq: joint velocities, rad/s (the drives' noise).
            rng: the noise source.
        """
        t0 = self.time_s
        n = self.bins
        t_bins = t0 + (np.arange(n) + 0.5) * BIN_DT_S
        # impacts that start in this block
        while self._next < len(self.events) and self.events[self._next].time_s < t0 + n * BIN_DT_S:
            ev = self.events[self._next]
            self._next += 1
            modes = self.structure.modes(q)
            point = self.structure.contact_surface_point(q, ev.contact, ev.direction)
            ring = _Ringing(ev, modes, point, self._model(ev.impactor))
            self._ringing.append(ring)
            self.started.append((ev, point, ring.peak))
        signal = np.zeros((n, self.structure.n_channels))
        force = np.zeros(n)
        fvec = np.zeros(3)
        keep = []
        for r in self._ringing:
            f, _ = r.force.force(r.event.speed_mps, t_bins - r.event.time_s)
            force += f
            fvec += f.max() * r.event.direction
            acc, _ = modal_response(r.modes, f[:, None] * r.gamma[None, :], BIN_DT_S, r.state)
            signal += acc
            if t0 + n * BIN_DT_S - r.event.time_s < self.spec.ring_s:
                keep.append(r)
        self._ringing = keep
        self.last_force_n, self.last_force_vec_n = force, fvec
        signal += self._motion(np.asarray(q, dtype=np.float64))[None, :]
        self.time_s = t0 + n * BIN_DT_S
        speed = float(np.abs(dq).sum())
        extra = np.full(self.structure.n_channels, self.spec.drive_broadband_mps2_per_radps * speed)
        parts = np.split(signal, self._split, axis=1)
        extras = np.split(extra, self._split)
        out = {}
        for m, chain, sig, ex in zip(self.mounts, self._chains, parts, extras, strict=True):
            s = chain.process(np.ascontiguousarray(sig), rng, ex)
            out[m.name] = s[:, 0] if len(m.axes) == 1 else s
        return out

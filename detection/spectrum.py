"""The streaming vibration-spectrum material classifier of the IMU paper, as a :class:`Detector`.

Per 1 ms observation block (10 IMU samples) one compiled call does the whole cycle: the sensor's
orientation from the measured joint positions and the resting reading there
(:func:`detection.gravity.resting_reading`, on the robot-model layer's forward kinematics), gravity
compensation (eq. 1) and magnitude (eq. 2) of each sample, the sliding DFT of the wanted bins
(:func:`detection.features.slide`, the kernel of :class:`detection.features.SlidingSpectrum`), and
the network (softplus hidden layer, softmax). A detected class is held for 50 ms after
the network last reported it (Sec. III-C.2).

Example:
    >>> det = SpectrumDetector.pretrained()
    >>> det.model.classes[:3]
    ('no_collision', 'foam', 'cardboard')
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from detection.base import NO_COLLISION, Detection
from detection.features import FASTMATH, SlidingSpectrum, slide_sample
from detection.gravity import compensated_magnitude, resting_reading
from detection.model import ModelError, SpectrumModel, load_model
from detection.streams import float_array
from envs.model.kinematics import SerialChain
from envs.model.robots import check_robot, urdf_path
from envs.validate import check_int

__all__ = ["PRETRAINED_MODEL", "PRETRAINED_MODELS", "SpectrumDetector"]

PRETRAINED_MODEL = "spectrum_panda.pt"  # in detection/weights, made by scripts/train_spectrum.py
PRETRAINED_MODELS = (PRETRAINED_MODEL,)  # the spectrum models shipped in detection/weights


class SpectrumDetector:
    """Material classification from the flange IMU, one update per control step.

    Args:
        model: a trained :class:`detection.model.SpectrumModel`.
        frame: the IMU frame of the instrumented URDF.
        confirm_cycles: consecutive network outputs of a material before it is reported (1: at
            once, as in the paper). A few cycles suppress single-cycle misclassifications at the
            start of a contact, which the 50 ms hold would otherwise stretch to 50 ms.

    ``update`` returns a :class:`Detection` whose label is a material while one is detected (or
    held), and None while the class is "no collision" or the first window is still filling
    (0.41 s after a reset). One detection phase returns one object: its ``time_s`` is when the
    class was first decided and its ``confidence`` the network's probability then.
    """

    def __init__(
        self,
        model: SpectrumModel,
        *,
        frame: str = "imu_link",
        confirm_cycles: int = 1,
    ) -> None:
        self.confirm_cycles = check_int("confirm_cycles", confirm_cycles, lo=1)
        self.model = model
        s = self.settings = model.settings
        if tuple(model.classes[:1]) != (NO_COLLISION,):
            raise ModelError(f"class 0 must be {NO_COLLISION!r}, got classes {list(model.classes)}")
        spec = check_robot(s.robot)
        text, _ = urdf_path(spec)
        self._chain = SerialChain(text, spec.joint_names, (frame,)).args
        self.dof = spec.dof
        w1, b1, w2, b2 = model.folded_weights()
        self._w1, self._b1, self._w2, self._b2 = w1, b1, w2, b2
        self.spectrum = SlidingSpectrum(s)  # an exact refresh every 4096 windows
        self._refresh = self.spectrum.refresh_samples
        self._features = self.spectrum.features
        self._state = self.spectrum.counters  # samples seen, ring position, samples since refresh
        self._probs = np.zeros(len(model.classes))
        self._work = np.zeros(w1.shape[0])  # hidden activations
        self._reading = np.zeros(3)  # the resting reading at the block's joint positions
        self._rate, self._hold_s = s.sample_rate_hz, s.hold_s
        self._kernel_args = (
            self._chain,
            self.spectrum.args,
            s.hop_samples,
            self._w1,
            self._b1,
            self._w2,
            self._b2,
            self._work,
            self._probs,
            self._reading,
        )
        self.reset()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_file(
        cls,
        path: str | os.PathLike[str],
        *,
        confirm_cycles: int = 1,
    ) -> SpectrumDetector:
        """A detector from a model file (see :func:`detection.model.load_model`)."""
        return cls(load_model(path), confirm_cycles=confirm_cycles)

    @classmethod
    def pretrained(
        cls,
        *,
        confirm_cycles: int = 1,
        model: str = PRETRAINED_MODEL,
    ) -> SpectrumDetector:
        """A small model shipped in the package (Panda, 10 kHz IMU, 1 ms steps).

        ``model`` is one of :data:`PRETRAINED_MODELS`; the default, :data:`PRETRAINED_MODEL`, is
        trained by the paper's recipe (K-means labelling).

        Raises:
            ValueError: ``model`` is not one of :data:`PRETRAINED_MODELS`.
            ModelError: the file is missing from the package.
        """
        if model not in PRETRAINED_MODELS:
            raise ValueError(f"unknown shipped model {model!r}; allowed: {', '.join(PRETRAINED_MODELS)}")
        ref = resources.files("detection") / "weights" / model
        with resources.as_file(ref) as path:
            if not Path(path).is_file():
                raise ModelError(
                    f"the shipped model {model} is missing from the package; "
                    "make it with `python -m scripts.train_spectrum`"
                )
            return cls.from_file(path, confirm_cycles=confirm_cycles)

    def check_env(self, env: Any) -> None:
        """Refuse an env whose sensors or robot differ from the model's settings.

        Raises:
            ModelError: the IMU rate, the samples per step or the robot do not match (the message
                names both values).
        """
        base = getattr(env, "unwrapped", env)
        s = self.settings
        imu = getattr(base, "imu_spec", None)
        if imu is not None and abs(float(imu.sample_rate_hz) - s.sample_rate_hz) > 1e-6:
            raise ModelError(
                f"the model was trained on a {s.sample_rate_hz:g} Hz IMU; this env's IMU runs at "
                f"{imu.sample_rate_hz:g} Hz"
            )
        space = getattr(base, "observation_space", None)
        if space is not None and "imu_acc" in getattr(space, "spaces", {}):
            k = int(np.prod(space["imu_acc"].shape)) // 3
            if k < 1 or (s.hop_samples % k and k % s.hop_samples):
                raise ModelError(
                    f"the model computes features every {s.hop_samples} samples; this env delivers {k} "
                    "IMU samples per step (one must divide the other)"
                )
        scenario = getattr(base, "scenario", None)
        robot = getattr(scenario, "robot", None)
        if robot is not None and robot != s.robot:
            raise ModelError(f"the model was trained on the {s.robot} arm; this env runs the {robot}")

    # ------------------------------------------------------------------ Detector protocol
    def reset(self) -> None:
        """Forget the stream (the window refills: no output for 0.41 s)."""
        self.spectrum.reset()
        self._probs[:] = 0.0
        self._held: int = 0
        self._held_until = -math.inf
        self._detection: Detection | None = None
        self._streak_class, self._streak = 0, 0
        self.last_class: int | None = None

    @property
    def probabilities(self) -> NDArray[np.float64]:
        """The network's class probabilities at the latest window (zeros before the first)."""
        return self._probs

    def update(self, obs: Mapping[str, NDArray[np.floating]], info: Mapping[str, Any]) -> Detection | None:
        """One control step: the IMU block and the joint positions of ``obs``.

        Raises:
            ValueError: ``obs`` lacks ``imu_acc`` or ``joint_pos``, or they have the wrong shape.
        """
        try:
            acc, q = obs["imu_acc"], obs["joint_pos"]
        except KeyError as exc:
            raise ValueError(f"observation lacks {exc.args[0]!r}; the detector needs imu_acc and joint_pos") from None
        if not isinstance(acc, np.ndarray) or not isinstance(q, np.ndarray):
            acc, q = float_array("imu_acc", acc), float_array("joint_pos", q)
        if acc.ndim == 1 and acc.size % 3 == 0:
            acc = acc.reshape(-1, 3)
        if acc.ndim != 2 or acc.shape[1] != 3 or q.shape != (self.dof,):
            raise ValueError(
                f"imu_acc must be (K, 3) or (3K,) and joint_pos ({self.dof},); got {np.shape(obs['imu_acc'])} "
                f"and {np.shape(q)}"
            )
        cls = _cycle(acc, q, *self._kernel_args)
        if cls == -2:
            raise ValueError(f"imu_acc and joint_pos must be finite, got {np.asarray(acc).tolist()} and {q.tolist()}")
        if self._state[2] >= self._refresh:
            self.spectrum.refresh_if_due()
        t = info.get("time_s")
        now = float(t) if t is not None else self._state[0] / self._rate
        if cls >= 0:  # a window ended: the network's class, and how many cycles in a row it has said it
            self.last_class = cls
            self._streak = self._streak + 1 if cls == self._streak_class else 1
            self._streak_class = cls
        if cls > 0 and self._streak >= self.confirm_cycles:
            if cls == self._held:
                self._held_until = now + self._hold_s
            elif now >= self._held_until:
                self._held, self._held_until = cls, now + self._hold_s
                self._detection = Detection(
                    time_s=now, label=self.model.classes[cls], confidence=float(self._probs[cls])
                )
        if self._held and now < self._held_until + 1e-12:
            return self._detection
        self._held, self._detection = 0, None
        return None


@njit(cache=True, fastmath=FASTMATH)
def _cycle(acc, q, chain, sdft, hop, w1, b1, w2, b2, work, probs, reading):  # pragma: no cover - compiled
    """Gravity compensation, magnitude, sliding DFT and network for one block; the class or -1.

    ``chain`` is the sensor frame's :class:`~envs.model.kinematics.ChainModel` (frame 0), ``sdft``
    the :class:`~detection.features.SlidingDft`, both as plain tuples. Returns -1 when no window ended in this block
    (still filling, or between hops), and -2, changing nothing, when an input is not finite.
    """
    nh = w1.shape[0]
    for i in range(acc.shape[0]):
        for a in range(3):
            if not np.isfinite(acc[i, a]):
                return -2
    for i in range(q.size):
        if not np.isfinite(q[i]):
            return -2
    resting_reading(q, chain, 0, reading)
    gx, gy, gz = reading[0], reading[1], reading[2]
    ready = False
    for i in range(acc.shape[0]):  # each sample's magnitude straight into the sliding DFT
        if slide_sample(compensated_magnitude(acc[i, 0], acc[i, 1], acc[i, 2], gx, gy, gz), sdft, hop):
            ready = True
    if not ready:
        return -1
    features = sdft[4]  # SlidingDft.features
    bins = features.size
    for j in range(nh):
        h = b1[j]
        for k in range(bins):
            h += w1[j, k] * features[k]
        work[j] = h + np.log1p(np.exp(-h)) if h > 0 else np.log1p(np.exp(h))  # softplus, overflow-safe
    best, top = 0, -np.inf
    for c in range(probs.size):
        z = b2[c]
        for j in range(nh):
            z += w2[c, j] * work[j]
        probs[c] = z
        if z > top:
            best, top = c, z
    total = 0.0
    for c in range(probs.size):
        probs[c] = np.exp(probs[c] - top)
        total += probs[c]
    for c in range(probs.size):
        probs[c] /= total
    return best

"""The modal paper's detector (Fig. 7): BP1 detects, BP2 isolates the part, BP3 names the direction.

:class:`ModalModels` holds the three trained networks with the :class:`detection.modal.ModalSettings`
that made their inputs, and saves them as one ``.npz``; :meth:`ModalModels.classify` runs Fig. 7's
procedure on a batch of modal estimates (what an evaluation script scores), and
:class:`ModalDetector` runs it on the stream, one 0.05 s cycle per window.

Observation keys :class:`ModalDetector` reads, per env step:

- every ``settings.sensors`` key: that step's block of accelerometer samples at
  ``settings.sample_rate_hz``, oldest first, m/s^2: ``acc_j2`` ``(K,)`` (uniaxial beside joint 2,
  perpendicular to joints 1 and 2) and ``acc_ee`` ``(K, 3)`` (triaxial beside the end effector, its
  x, y, z axes) by default; float32 or float64. ``K`` may vary from step to step but is the same for
  every sensor; a flattened ``(3K,)`` triaxial block is also taken. The direction classes are the
  labels' axes (the base frame's, :func:`detection.modal.direction_class`); the networks learn the
  sensor-to-base mapping from ``q2, q3``, so a sensor whose axes stay near the base axes over the
  working poses makes it easiest.
- ``joint_pos_key`` (default ``joint_pos``): ``(dof,)`` joint positions at the step's end, rad;
  ``settings.joint_indices`` (default 1, 2) pick joints 2 and 3.

``info["time_s"]`` (if present) stamps the detections; nothing else of ``info`` is read.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection.base import COLLISION, NO_COLLISION, Detection
from detection.bpnet import BPNetwork, BPNetworkError, LMSettings, TrainingReport, read_npz, train_network
from detection.modal import (
    DIRECTIONS,
    ISOLATION_CLASSES,
    ModalEstimate,
    ModalSettings,
    estimate_modes,
    feature_count,
    features,
    stack_channels,
    window_spectra,
)

__all__ = [
    "DEFAULT_ARCHITECTURES",
    "DETECTION_CLASSES",
    "MODELS_FORMAT",
    "ModalDetector",
    "ModalModels",
    "train_modal_models",
]

DETECTION_CLASSES = (NO_COLLISION, COLLISION)  # BP1's classes, in code order (0, 1)
MODELS_FORMAT = "impactgym-modal-models"
MODELS_FORMAT_VERSION = 1
# The two-hidden-layer networks of Tables 5-7 (27-6-4-1 is also Sec. 4.3's "typical structure").
DEFAULT_ARCHITECTURES = {"detection": "27-6-4-1", "isolation": "27-10-5-1", "direction": "33-10-6-2"}
_TASK_CLASSES = {"detection": DETECTION_CLASSES, "isolation": ISOLATION_CLASSES, "direction": DIRECTIONS}


@dataclass(frozen=True, kw_only=True, eq=False)  # networks: compared by identity
class ModalModels:
    """BP1, BP2 and (optionally) BP3 with the settings of their features.

    Attributes:
        settings: the modal settings every network's inputs were built with.
        detection: BP1, classes :data:`DETECTION_CLASSES`, ``feature_count("detection")`` inputs.
        isolation: BP2, classes ``ISOLATION_CLASSES``, one output (its raw value feeds BP3).
        direction: BP3, classes ``DIRECTIONS``, or None (no direction identified).

    Raises:
        BPNetworkError: a network's inputs, outputs or classes do not fit (the message names both).
    """

    settings: ModalSettings
    detection: BPNetwork
    isolation: BPNetwork
    direction: BPNetwork | None = None

    def __post_init__(self) -> None:
        for task in ("detection", "isolation", "direction"):
            net = getattr(self, task)
            if net is None:
                continue
            want = feature_count(task, self.settings)
            if net.arch.n_inputs != want:
                raise BPNetworkError(
                    f"the {task} network {net.architecture} takes {net.arch.n_inputs} inputs; the {task} "
                    f"features of these settings are {want}"
                )
            if tuple(net.classes) != _TASK_CLASSES[task]:
                raise BPNetworkError(
                    f"the {task} network's classes are {list(net.classes)}; expected {_TASK_CLASSES[task]}"
                )
        if self.direction is not None and self.isolation.arch.n_outputs != 1:
            raise BPNetworkError(
                f"BP3 takes BP2's single output; the isolation network {self.isolation.architecture} has "
                f"{self.isolation.arch.n_outputs}"
            )

    # ------------------------------------------------------------------ Fig. 7 on a batch
    def classify(self, joint_pos: NDArray[np.floating], estimate: ModalEstimate) -> dict[str, NDArray[Any]]:
        """Fig. 7's procedure for every window of ``estimate``.

        Args:
            joint_pos: ``(W, dof)`` (or ``(dof,)``) joint positions at the windows' ends, rad.
            estimate: the windows' modal estimate.

        Returns:
            Arrays of ``W``: ``collision`` (bool, BP1), ``collision_confidence``; ``part`` (BP2's class
            index, -1 where BP1 saw no collision), ``bp2_output``; ``direction`` (BP3's class index, -1
            where not run: no collision, no BP3, or a part without a direction sensor) and
            ``direction_confidence``.
        """
        s = self.settings
        w = estimate.frequencies_hz.shape[0]
        y1 = self.detection.forward(features("detection", joint_pos, estimate, s))
        c1, conf1 = self.detection.decide(y1)
        hit = c1 == 1
        part = np.full(w, -1, dtype=np.int64)
        y2 = np.full(w, np.nan)
        direction = np.full(w, -1, dtype=np.int64)
        conf3 = np.full(w, np.nan)
        q = np.asarray(joint_pos, dtype=np.float64)
        q = np.broadcast_to(q, (w, q.shape[-1])) if q.ndim == 1 else q
        if hit.any():
            sub = _rows(estimate, hit)
            out2 = self.isolation.forward(features("isolation", q[hit], sub, s))
            part[hit] = self.isolation.decide(out2)[0]
            y2[hit] = out2[:, 0]
            if self.direction is not None:
                has = np.array([d is not None for d in s.direction_sensors])
                run = hit & (part >= 0) & has[np.maximum(part, 0)]
                if run.any():
                    x3 = features("direction", q[run], _rows(estimate, run), s, bp2_output=y2[run], part=part[run])
                    direction[run], conf3[run] = self.direction.decide(self.direction.forward(x3))
        return {
            "collision": hit,
            "collision_confidence": conf1,
            "part": part,
            "bp2_output": y2,
            "direction": direction,
            "direction_confidence": conf3,
        }

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the networks and settings as one ``.npz`` (no pickles). Returns the path."""
        path = Path(path)
        header: dict[str, Any] = {
            "format": MODELS_FORMAT,
            "version": MODELS_FORMAT_VERSION,
            "settings": self.settings.to_dict(),
            "networks": {},
        }
        arrays: dict[str, NDArray[np.float64]] = {}
        for task in ("detection", "isolation", "direction"):
            net = getattr(self, task)
            if net is None:
                continue
            h, a = net.to_arrays()
            header["networks"][task] = h
            arrays |= {f"{task}.{k}": v for k, v in a.items()}
        with path.open("wb") as fh:
            np.savez(fh, header=np.array(json.dumps(header)), **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str], *, architectures: Mapping[str, str] | None = None) -> ModalModels:
        """Read models written by :meth:`save`.

        Args:
            path: the ``.npz`` file.
            architectures: where given, per task the architecture the file must hold
                (``{"detection": "27-6-4-1"}``).

        Raises:
            BPNetworkError: not a models file, a missing network, or another architecture.
        """
        header, arrays = read_npz(path)
        if header.get("format") != MODELS_FORMAT or header.get("version") != MODELS_FORMAT_VERSION:
            raise BPNetworkError(
                f"{path} is not a version-{MODELS_FORMAT_VERSION} {MODELS_FORMAT} file "
                f"(format {header.get('format')!r}, version {header.get('version')!r})"
            )
        want = dict(architectures or {})
        unknown = sorted(set(want) - set(_TASK_CLASSES))
        if unknown:
            raise ValueError(f"unknown tasks {unknown}; allowed: {', '.join(_TASK_CLASSES)}")
        try:
            return cls._from_header(path, header, arrays, want)
        except BPNetworkError:
            raise
        except (AttributeError, KeyError, TypeError, ValueError) as exc:  # a header field of the wrong kind
            raise BPNetworkError(f"{path}: inconsistent models file contents ({type(exc).__name__}: {exc})") from None

    @classmethod
    def _from_header(
        cls, path: Any, header: dict[str, Any], arrays: dict[str, NDArray[np.float64]], want: dict[str, str]
    ) -> ModalModels:
        nets: dict[str, BPNetwork | None] = {}
        for task in ("detection", "isolation", "direction"):
            h = header["networks"].get(task)
            if h is None:
                if task != "direction" or task in want:
                    raise BPNetworkError(f"{path} holds no {task} network")
                nets[task] = None
                continue
            prefix = f"{task}."
            a = {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}
            nets[task] = BPNetwork.from_arrays(
                h, a, source=f"{path} ({task})", architecture=want.get(task), classes=_TASK_CLASSES[task]
            )
        return cls(settings=ModalSettings.from_dict(header["settings"]), **nets)  # type: ignore[arg-type]


def train_modal_models(
    joint_pos: NDArray[np.floating],
    estimate: ModalEstimate,
    *,
    collision: NDArray[np.bool_],
    part: NDArray[np.integer],
    direction: NDArray[np.integer],
    settings: ModalSettings,
    architectures: Mapping[str, str] | None = None,
    lm: LMSettings | None = None,
) -> tuple[ModalModels, dict[str, TrainingReport]]:
    """Train BP1, BP2 and BP3 on labelled windows as Sec. 4 does.

    BP1 learns every window; BP2 the collision windows (Sec. 4.2: "all the vibration modal data of
    actual collision"); BP3 the collision windows on a part with a direction sensor (links 4-6 by
    default, Table 7) that BP2 also places on such a part, its ``bp2`` column being BP2's own
    output on them, as it will be in use.

    Args:
        joint_pos: ``(W, dof)`` joint positions at the windows' ends, rad.
        estimate: the windows' modal estimate (made with ``settings``).
        collision: ``(W,)`` whether each window holds a collision.
        part: ``(W,)`` index into ``ISOLATION_CLASSES`` of each collision's part (ignored elsewhere).
        direction: ``(W,)`` index into ``DIRECTIONS`` (ignored where no collision).
        settings: the modal settings of ``estimate``.
        architectures: per task the architecture name (default :data:`DEFAULT_ARCHITECTURES`); a
            task mapped to None (``direction`` only) is not trained.
        lm: Levenberg-Marquardt settings for all three.

    Returns:
        The models and each task's :class:`TrainingReport`.

    Raises:
        ValueError: bad shapes or architectures, or too few samples of a task to train it.
    """
    arch = dict(DEFAULT_ARCHITECTURES) | dict(architectures or {})
    unknown = sorted(set(arch) - set(_TASK_CLASSES))
    if unknown:
        raise ValueError(f"unknown tasks {unknown}; allowed: {', '.join(_TASK_CLASSES)}")
    w = estimate.frequencies_hz.shape[0]
    hit = np.asarray(collision, dtype=bool).reshape(-1)
    part = np.asarray(part).reshape(-1)
    direction = np.asarray(direction).reshape(-1)
    if not (hit.size == part.size == direction.size == w):
        raise ValueError(
            f"collision, part and direction must have {w} entries, got {hit.size}, {part.size}, {direction.size}"
        )
    q = np.asarray(joint_pos, dtype=np.float64)
    q = np.broadcast_to(q, (w, q.shape[-1])) if q.ndim == 1 else q
    reports: dict[str, TrainingReport] = {}

    def fit(task: str, x: NDArray[np.float64], y: NDArray[np.integer]) -> BPNetwork:
        if np.unique(y).size < 2:
            raise ValueError(f"the {task} network needs samples of at least two classes, got {np.unique(y).tolist()}")
        net, reports[task] = train_network(
            arch[task], x, y, classes=_TASK_CLASSES[task], settings=lm, metadata={"task": task}
        )
        return net

    bp1 = fit("detection", features("detection", q, estimate, settings), hit.astype(np.int64))
    sub = _rows(estimate, hit)
    x2 = features("isolation", q[hit], sub, settings)
    bp2 = fit("isolation", x2, part[hit])
    bp3 = None
    if arch.get("direction") is not None:
        if bp2.arch.n_outputs != 1:
            raise ValueError(f"BP3 takes BP2's single output; {bp2.architecture} has {bp2.arch.n_outputs}")
        y2 = bp2.forward(x2)[:, 0]
        decided = bp2.predict(x2)
        has = np.array([d is not None for d in settings.direction_sensors])
        use = has[part[hit]] & has[decided]
        x3 = features("direction", q[hit][use], _rows(sub, use), settings, bp2_output=y2[use], part=decided[use])
        bp3 = fit("direction", x3, direction[hit][use])
    return ModalModels(settings=settings, detection=bp1, isolation=bp2, direction=bp3), reports


def _rows(estimate: ModalEstimate, rows: NDArray[np.bool_]) -> ModalEstimate:
    return ModalEstimate(
        frequencies_hz=estimate.frequencies_hz[rows],
        modal=estimate.modal[rows],
        peak_freqs_hz=estimate.peak_freqs_hz[rows],
        peak_power=estimate.peak_power[rows],
    )


class ModalDetector:
    """Collision detection, isolation and direction from accelerometer modes, one 0.05 s cycle per window.

    Args:
        models: the trained networks and their settings (sensor keys, sample rate, windows).
        joint_pos_key: the observation key of the joint positions.

    Every ``settings.hop_samples`` samples (160 = 0.05 s at 3.2 kHz) with a whole window (320) behind
    them, the window's spectra, modes and features are computed and Fig. 7 runs on them: BP1, then
    BP2 and BP3 on a collision. The cycle's decision holds until the next window: ``update`` returns a
    :class:`Detection` (label "collision", BP1's confidence, ``link`` the part BP2 names, "link3" or
    "link4-6", ``direction`` BP3's "x", "y" or "z" or None) while the latest window reads as a
    collision, else None. When one block ends several windows, the latest collision window is
    reported. No output during the first 0.1 s after a reset (the window fills).
    """

    def __init__(self, models: ModalModels, *, joint_pos_key: str = "joint_pos") -> None:
        if not isinstance(models, ModalModels):
            raise TypeError(f"models must be ModalModels, got {type(models).__name__}")
        if not isinstance(joint_pos_key, str) or not joint_pos_key:
            raise ValueError(f"joint_pos_key must be a non-empty string, got {joint_pos_key!r}")
        self.models = models
        self.settings = models.settings
        self.joint_pos_key = joint_pos_key
        self.reset()

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], *, joint_pos_key: str = "joint_pos") -> ModalDetector:
        """A detector from a file written by :meth:`ModalModels.save`."""
        return cls(ModalModels.load(path), joint_pos_key=joint_pos_key)

    def check_env(self, env: Any) -> None:
        """Refuse an env whose observations or accelerometer rate do not fit the models' settings.

        Reads ``env.unwrapped.observation_space`` (a Dict with the sensor and joint keys) and, where
        the env has it, ``env.unwrapped.accelerometer_rate_hz``.

        Raises:
            ValueError: a key is missing, a block's shape is wrong, or the rate differs (both named).
        """
        base = getattr(env, "unwrapped", env)
        s = self.settings
        rate = getattr(base, "accelerometer_rate_hz", None)
        if rate is not None and abs(float(rate) - s.sample_rate_hz) > 1e-6:
            raise ValueError(
                f"the modal models were trained at {s.sample_rate_hz:g} Hz; this env's accelerometers run at "
                f"{rate:g} Hz"
            )
        spaces = getattr(getattr(base, "observation_space", None), "spaces", None)
        if spaces is None:
            return
        for key in [k for k, _ in s.sensors] + [self.joint_pos_key]:
            if key not in spaces:
                raise ValueError(f"the env's observations lack {key!r}; the modal detector reads {sorted(spaces)}")
        for key, axes in s.sensors:
            shape = tuple(spaces[key].shape)
            ok = (len(shape) == 1 and (axes == 1 or shape[0] % 3 == 0)) or (
                len(shape) == 2 and shape[1] == axes and axes in (1, 3)
            )
            if not ok:
                raise ValueError(f"observation {key!r} must be (K,) or (K, {axes}) samples, got shape {shape}")

    # ------------------------------------------------------------------ Detector protocol
    def reset(self) -> None:
        """Forget the stream (the window refills: no output for 0.1 s)."""
        self._tail = np.zeros((0, self.settings.n_channels))
        self._seen = 0
        self._detection: Detection | None = None
        self.last_estimate: ModalEstimate | None = None
        self.last_result: dict[str, NDArray[Any]] | None = None

    @property
    def samples_seen(self) -> int:
        """Accelerometer samples per channel since the last reset."""
        return self._seen

    def update(self, obs: Mapping[str, Any], info: Mapping[str, Any]) -> Detection | None:
        """One env step: its accelerometer blocks and joint positions; the current detection or None.

        Raises:
            ValueError: a key is missing, a shape is wrong, or a value is not finite.
        """
        s = self.settings
        blocks = {}
        for key, axes in s.sensors:
            if key not in obs:
                raise ValueError(f"observation lacks {key!r}; the modal detector reads {[k for k, _ in s.sensors]}")
            try:
                a = np.asarray(obs[key], dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"observation {key!r} must be an array of numbers, got {obs[key]!r:.80}") from None
            blocks[key] = a.reshape(-1, 3) if axes == 3 and a.ndim == 1 and a.size % 3 == 0 else a
        try:
            q = np.asarray(obs[self.joint_pos_key], dtype=np.float64)
        except KeyError:
            raise ValueError(f"observation lacks {self.joint_pos_key!r} (the joint positions)") from None
        except (TypeError, ValueError):
            raise ValueError(f"{self.joint_pos_key} must be numbers, got {obs[self.joint_pos_key]!r:.80}") from None
        if q.ndim != 1 or q.size <= max(s.joint_indices) or not np.isfinite(q).all():
            raise ValueError(f"{self.joint_pos_key} must be finite (dof,), got {q.tolist()}")
        block = stack_channels(blocks, s)
        before = self._seen
        data = np.concatenate((self._tail, block), axis=0)
        self._seen += block.shape[0]
        start = before - self._tail.shape[0]  # absolute index of data[0]
        hop, n = s.hop_samples, s.window_samples
        first = -(-n // hop) * hop
        lo = max(first, -(-(before + 1) // hop) * hop)
        stops = np.arange(lo, self._seen + 1, hop, dtype=np.int64)
        self._tail = data[-(n - 1) :] if n > 1 else data[:0]
        if stops.size:
            freqs, amp, _ = window_spectra(data, s, stops=stops - start)
            est = estimate_modes(amp, freqs, s)
            result = self.models.classify(q, est)
            self.last_estimate, self.last_result = est, result
            hits = np.flatnonzero(result["collision"])
            if hits.size == 0:
                self._detection = None
            else:
                i = int(hits[-1])
                t = info.get("time_s")
                now = float(t) if t is not None else self._seen / s.sample_rate_hz
                part, d = int(result["part"][i]), int(result["direction"][i])
                self._detection = Detection(
                    time_s=now,
                    label=COLLISION,
                    confidence=float(result["collision_confidence"][i]),
                    link=ISOLATION_CLASSES[part] if part >= 0 else None,
                    direction=DIRECTIONS[d] if d >= 0 else None,
                )
        return self._detection

"""Reading an impact dataset: select experiments, load their streams, align them, cut windows.

The format is :mod:`envs.datasets.format`'s. ``detection.datasets`` re-exports this module, so
``from detection.datasets import ImpactDataset`` works as well; neither loads PyBullet.

Example (a file made by ``impactgym-dataset``; a grid also holds collision-free runs, material
"none", whose ``onset_time_s`` is ``inf``)::

    with ImpactDataset("impacts.h5") as ds:
        hits = ds.select(material=("foam", "metal"), location="C2", collision=True)
        exp = ds.load(hits[0])                       # repr: the scenario and the stream shapes
        a = exp.aligned(["imu_acc", "joint_torque"])  # every stream on the 10 kHz time base, with "time_s"
        for batch in ds.windows(hits, size=4096, step=10):  # read-only views, nothing copied
            spectra = np.abs(np.fft.rfft(np.linalg.norm(batch.data, axis=2), axis=1))

Labelled windows, as the classifier is trained: :func:`detection.training.build_training_set`.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from numpy.typing import NDArray

from envs.datasets.format import (
    EXPERIMENTS_GROUP,
    STREAMS,
    DatasetError,
    ExperimentKey,
    check_experiment_group,
    check_stream,
    decode_attr,
    read_header,
    stream_rate,
)
from envs.validate import check_int

__all__ = ["Experiment", "ExperimentInfo", "ImpactDataset", "Windows", "sliding_windows"]


@dataclass(frozen=True, kw_only=True)
class ExperimentInfo(ExperimentKey):
    """What one experiment was: its scenario and ground truth (from the group's attributes).

    The fields of :class:`envs.datasets.format.ExperimentKey` (name, index, robot, material,
    location, direction_deg, speed_mps, repetition, seed), and:

    Attributes:
        onset_time_s: first contact, s; ``math.inf`` for no contact, as the env's
            ``info["onset_time_s"]`` (the file stores NaN there).
        peak_force_n: largest true contact force, N.
        iso_limit_n: ISO/TS 15066 transient limit of a body surrogate, N (NaN otherwise).
        n_steps: control steps after the reset (the streams have ``n_steps + 1`` joint rows).
        scenario_json: the episode's scenario as JSON (with the episode seed the env drew).
        specimen_json: the drawn specimen's contact law as JSON ("null" without a target).
    """

    onset_time_s: float
    peak_force_n: float
    iso_limit_n: float
    n_steps: int
    scenario_json: str = field(repr=False)
    specimen_json: str = field(repr=False)

    @property
    def collision(self) -> bool:
        """True unless this is a collision-free run."""
        return self.material != "none"

    @property
    def label(self) -> str:
        """Class label: the material, or "no_collision" for a collision-free run."""
        return self.material if self.collision else "no_collision"

    @property
    def scenario(self) -> dict[str, Any]:
        """The episode's scenario as a dict."""
        return json.loads(self.scenario_json)

    @property
    def specimen(self) -> dict[str, Any] | None:
        """The drawn specimen's parameters, or None."""
        return json.loads(self.specimen_json)

    @classmethod
    def from_group(cls, group: h5py.Group) -> ExperimentInfo:
        """Read the attributes of an experiment group."""
        a = {k: decode_attr(v) for k, v in group.attrs.items()}
        try:
            onset = float(a["onset_time_s"])
            return cls(
                **ExperimentKey.key_from_attrs(a),
                onset_time_s=onset if math.isfinite(onset) else math.inf,
                peak_force_n=float(a["peak_force_n"]),
                iso_limit_n=float(a.get("iso_limit_n", math.nan)),
                n_steps=int(a["n_steps"]),
                scenario_json=str(a["scenario"]),
                specimen_json=str(a.get("specimen", "null")),
            )
        except KeyError as e:
            raise DatasetError(f"{group.file.filename}: experiment {group.name} lacks attribute {e}") from None
        except (TypeError, ValueError) as e:  # an attribute of the wrong type
            raise DatasetError(f"{group.file.filename}: experiment {group.name} has a bad attribute ({e})") from None


@dataclass(frozen=True, kw_only=True, eq=False)
class Windows:
    """Sliding windows over one stream of one experiment.

    Attributes:
        info: the experiment.
        stream: the stream's name.
        data: (n, size, ...) read-only view into the stream: ``data[i] == stream[stop[i] - size : stop[i]]``.
        stop: (n,) index one past each window's last row.
        time_s: (n,) time of each window's last row, s.
    """

    info: ExperimentInfo
    stream: str
    data: NDArray[np.float32]
    stop: NDArray[np.int64]
    time_s: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.stop)

    def __repr__(self) -> str:
        return f"Windows({self.info.name!r}, {self.stream!r}, data {self.data.shape} {self.data.dtype})"


@dataclass(frozen=True, kw_only=True, eq=False)
class Experiment:
    """One experiment's streams (see the module docstring for shapes, units and time base).

    Attributes:
        info: scenario and ground truth.
        streams: stream name to array, every name of :data:`STREAMS`.
        imu_rate_hz: rate of :data:`IMU_STREAMS`.
        joint_rate_hz: rate of :data:`JOINT_STREAMS`.
        imu_t0_s: time of IMU row 0, s.
        joint_t0_s: time of joint row 0, s.
    """

    info: ExperimentInfo
    streams: Mapping[str, NDArray[np.float32]]
    imu_rate_hz: float
    joint_rate_hz: float
    imu_t0_s: float
    joint_t0_s: float

    def __getitem__(self, stream: str) -> NDArray[np.float32]:
        return self.streams[check_stream(stream)]

    def __repr__(self) -> str:
        """The scenario and the stream shapes, not the arrays.

        >>> info = ExperimentInfo(name="foam_1", index=1, robot="panda", material="foam", location="C2",
        ...     direction_deg=90.0, speed_mps=0.2, repetition=0, seed=5, onset_time_s=0.4, peak_force_n=3.0,
        ...     iso_limit_n=math.nan, n_steps=1, scenario_json="{}", specimen_json="null")
        >>> streams = {"imu_acc": np.zeros((20, 3), np.float32), "ee_pos": np.zeros((2, 3), np.float32)}
        >>> Experiment(info=info, streams=streams, imu_rate_hz=1e4, joint_rate_hz=1e3, imu_t0_s=-9e-4, joint_t0_s=0.0)
        Experiment('foam_1': panda, foam at C2, 90 deg, 0.2 m/s, repetition 0, seed 5; imu_acc (20, 3), ee_pos (2, 3))
        """
        i = self.info
        shapes = ", ".join(f"{k} {tuple(np.shape(v))}" for k, v in self.streams.items())
        return (
            f"Experiment({i.name!r}: {i.robot}, {i.material} at {i.location}, {i.direction_deg:g} deg, "
            f"{i.speed_mps:g} m/s, repetition {i.repetition}, seed {i.seed}; {shapes})"
        )

    @property
    def samples_per_step(self) -> int:
        """IMU rows per joint row (10)."""
        return round(self.imu_rate_hz / self.joint_rate_hz)

    def rate_hz(self, stream: str) -> float:
        """Sample rate of ``stream``, Hz."""
        return self.imu_rate_hz if stream_rate(check_stream(stream)) == "imu" else self.joint_rate_hz

    def time_s(self, stream: str) -> NDArray[np.float64]:
        """Time of every row of ``stream``, s."""
        n = len(self[stream])
        if stream_rate(stream) == "imu":
            return self.imu_t0_s + np.arange(n) / self.imu_rate_hz
        return self.joint_t0_s + np.arange(n) / self.joint_rate_hz

    def aligned(self, streams: Sequence[str] | None = None) -> dict[str, NDArray[Any]]:
        """The streams on the IMU's time base: a 1 kHz row is held over its 10 IMU rows.

        Row n of every returned array belongs to IMU row n; ``"time_s"`` is added.
        """
        names = STREAMS if streams is None else tuple(check_stream(s) for s in streams)
        k = self.samples_per_step
        out: dict[str, NDArray[Any]] = {"time_s": self.time_s("imu_acc")}
        for name in names:
            x = self.streams[name]
            out[name] = x if stream_rate(name) == "imu" else np.repeat(x, k, axis=0)
        return out

    def windows(self, stream: str = "imu_acc", *, size: int = 4096, step: int = 10) -> Windows:
        """Sliding windows of ``size`` rows every ``step`` rows, ending on multiples of ``step``.

        With the defaults (the IMU paper's 4096 samples every 10) a window ends with each control
        step's last IMU sample: window i holds what an online detector has seen at ``time_s[i]``.
        """
        data, stop = sliding_windows(self[stream], size=size, step=step)
        t0 = self.imu_t0_s if stream_rate(stream) == "imu" else self.joint_t0_s
        rate = self.rate_hz(stream)
        return Windows(info=self.info, stream=stream, data=data, stop=stop, time_s=t0 + (stop - 1) / rate)


def sliding_windows(x: NDArray[Any], *, size: int, step: int) -> tuple[NDArray[Any], NDArray[np.int64]]:
    """Windows of ``size`` rows of ``x`` whose ends are the multiples of ``step`` from ``size`` on.

    Returns a read-only view ``w`` of shape (n, size, *x.shape[1:]) and ``stop`` (n,) with
    ``w[i] == x[stop[i] - size : stop[i]]``; no data is copied.

    >>> w, stop = sliding_windows(np.arange(12.0), size=4, step=3)
    >>> stop.tolist(), w[0].tolist()
    ([6, 9, 12], [2.0, 3.0, 4.0, 5.0])
    """
    check_int("size", size, lo=1)
    check_int("step", step, lo=1)
    x = np.asarray(x)
    first = -(-size // step) * step
    stop = np.arange(first, len(x) + 1, step, dtype=np.int64)
    if stop.size == 0:
        return np.empty((0, size, *x.shape[1:]), dtype=x.dtype), stop
    view = np.lib.stride_tricks.sliding_window_view(x, size, axis=0)  # (len - size + 1, *rest, size)
    view = np.moveaxis(view, -1, 1)[first - size :: step]
    return view, stop


def _matches(value: Any, wanted: Any) -> bool:
    if isinstance(value, float):
        return any(math.isclose(value, float(w), rel_tol=0.0, abs_tol=1e-9) for w in wanted)
    return value in wanted


def _as_tuple(value: Any) -> tuple[Any, ...]:
    if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
        return (value,)
    return tuple(value)


class ImpactDataset:
    """A dataset file opened for reading (a context manager).

    Args:
        path: the HDF5 file.

    Raises:
        DatasetError: the file is missing, not HDF5, damaged, or not an impactgym dataset.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise DatasetError(f"{self.path}: no such dataset file")
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as e:
            raise DatasetError(
                f"{self.path} cannot be read as HDF5 ({e}); it is not a dataset, it is damaged, "
                "or a run is still writing it"
            ) from e
        try:
            self.header = read_header(self._file)
            group = self._file.get(EXPERIMENTS_GROUP)
            if not isinstance(group, h5py.Group):
                raise DatasetError(f"{self.path}: no '{EXPERIMENTS_GROUP}' group")
            infos = [ExperimentInfo.from_group(group[name]) for name in group]
        except Exception:
            self._file.close()
            raise
        self.infos: tuple[ExperimentInfo, ...] = tuple(sorted(infos, key=lambda i: (i.index, i.name)))
        self._by_name = {i.name: i for i in self.infos}

    # ------------------------------------------------------------------ file
    def close(self) -> None:
        """Close the file; safe to call twice."""
        self._file.close()

    def __enter__(self) -> ImpactDataset:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __len__(self) -> int:
        return len(self.infos)

    @property
    def settings(self) -> dict[str, Any]:
        """The generator's settings (the grid) the file was made with."""
        return dict(self.header.get("settings", {}))

    @property
    def complete(self) -> bool:
        """True when every experiment of the grid is in the file."""
        return bool(self.header.get("complete", False))

    @property
    def names(self) -> tuple[str, ...]:
        """Experiment names, in grid order."""
        return tuple(i.name for i in self.infos)

    # ------------------------------------------------------------------ selection
    def select(
        self,
        *,
        robot: str | Iterable[str] | None = None,
        material: str | Iterable[str] | None = None,
        location: str | Iterable[str] | None = None,
        direction_deg: float | Iterable[float] | None = None,
        speed_mps: float | Iterable[float] | None = None,
        repetition: int | Iterable[int] | None = None,
        collision: bool | None = None,
    ) -> list[ExperimentInfo]:
        """The experiments whose scenario matches every given filter, in grid order.

        Each filter is None (any), one value, or several; floats match within 1e-9.

        Raises:
            ValueError: a filter value that no experiment in the file has (the message lists those present).
        """
        filters = {
            "robot": robot,
            "material": material,
            "location": location,
            "direction_deg": direction_deg,
            "speed_mps": speed_mps,
            "repetition": repetition,
        }
        chosen = list(self.infos)
        for name, wanted in filters.items():
            if wanted is None:
                continue
            values = _as_tuple(wanted)
            present = sorted({getattr(i, name) for i in self.infos})
            unknown = [v for v in values if not any(_matches(p, (v,)) for p in present)]
            if unknown:
                shown = ", ".join(repr(p) for p in present)
                raise ValueError(f"no experiment in {self.path} has {name} {unknown[0]!r}; present: {shown}")
            chosen = [i for i in chosen if _matches(getattr(i, name), values)]
        if collision is not None:
            chosen = [i for i in chosen if i.collision == bool(collision)]
        return chosen

    # ------------------------------------------------------------------ data
    def info(self, name: str) -> ExperimentInfo:
        """The info of experiment ``name``; a KeyError names a few present."""
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"no experiment {name!r} in {self.path}; e.g. {', '.join(self.names[:3])}") from None

    def load(self, experiment: str | ExperimentInfo) -> Experiment:
        """Read one experiment's streams into memory."""
        info = self.info(experiment if isinstance(experiment, str) else experiment.name)
        group = self._file[EXPERIMENTS_GROUP][info.name]
        h = self.header
        problem = check_experiment_group(group, round(h["imu_rate_hz"] / h["joint_rate_hz"]))
        bad = [k for k in STREAMS if problem is None and group[k].dtype.kind != "f"]
        if problem is not None or bad:
            why = problem or f"non-float streams {bad}"
            raise DatasetError(f"{self.path}: experiment {info.name!r} is damaged: {why}")
        return Experiment(
            info=info,
            streams={k: group[k][()] for k in STREAMS},
            imu_rate_hz=float(h["imu_rate_hz"]),
            joint_rate_hz=float(h["joint_rate_hz"]),
            imu_t0_s=float(h["imu_t0_s"]),
            joint_t0_s=float(h["joint_t0_s"]),
        )

    def experiments(self, selection: Iterable[str | ExperimentInfo] | None = None) -> Iterator[Experiment]:
        """Yield the experiments of ``selection`` (default: all), one at a time."""
        for item in self.infos if selection is None else selection:
            yield self.load(item)

    def aligned(
        self,
        selection: Iterable[str | ExperimentInfo] | None = None,
        *,
        streams: Sequence[str] | None = None,
    ) -> Iterator[tuple[ExperimentInfo, dict[str, NDArray[Any]]]]:
        """Yield, per experiment of ``selection`` (default: all), its info and :meth:`Experiment.aligned`."""
        for experiment in self.experiments(selection):
            yield experiment.info, experiment.aligned(streams)

    def windows(
        self,
        selection: Iterable[str | ExperimentInfo] | None = None,
        *,
        stream: str = "imu_acc",
        size: int = 4096,
        step: int = 10,
    ) -> Iterator[Windows]:
        """Yield, per experiment of ``selection`` (default: all), the windows of :meth:`Experiment.windows`."""
        check_stream(stream)
        for experiment in self.experiments(selection):
            yield experiment.windows(stream, size=size, step=step)

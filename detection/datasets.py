"""Impact datasets: the HDF5 format that ``impactgym-dataset`` writes, and the reader detectors use.

One file holds one dataset, one group per experiment (one protocol run)::

    /                      attrs: format ("impactgym-dataset"), format_version, fingerprint, settings (JSON),
                           envs_version, n_experiments (size of the grid), complete, imu_rate_hz,
                           joint_rate_hz, imu_t0_s, joint_t0_s
    /experiments/<name>    a finished experiment: the streams below, and its metadata as attributes
    /_incomplete/<name>    an experiment being written; moved to /experiments once whole

Streams of an experiment (float32, SI units, sensor or base frame as in the env's observations):

* at ``imu_rate_hz`` (10 kHz), N = 10 T rows: ``imu_acc`` (N, 3) specific force, m/s^2;
  ``imu_gyro`` (N, 3), rad/s; ``contact_force_n`` (N,) true normal force, N (ground truth);
* at ``joint_rate_hz`` (1 kHz), T rows: ``joint_pos``, ``joint_vel``, ``joint_torque`` (T, dof) in rad,
  rad/s and Nm (link side); ``ee_pos``, ``ee_vel`` (T, 3), m and m/s.

Time base: joint row k is the reading at ``t = joint_t0_s + k / joint_rate_hz`` (k = 0 is the reading
that ``reset`` returns, t = 0); IMU rows 10 k ... 10 k + 9 are the block delivered with it, covering
the millisecond that ends at that time, so IMU row n is at ``t = imu_t0_s + n / imu_rate_hz`` with
``imu_t0_s = 1 / imu_rate_hz - 1 / joint_rate_hz`` (-0.9 ms).

Attributes of an experiment: ``name``, ``index`` (position in the grid), ``robot``, ``material``
("none" for a collision-free run), ``location``, ``direction_deg``, ``speed_mps``, ``repetition``,
``seed`` (the ``reset`` seed), ``scenario`` (JSON of the episode's scenario, with the episode seed
the env drew from it), ``specimen`` (JSON of the drawn contact law), ``onset_time_s`` (NaN without
contact), ``peak_force_n``, ``iso_limit_n`` (NaN unless a body surrogate), ``n_steps``,
``envs_version`` and ``complete``.

Writes are atomic per experiment: a group is filled under ``/_incomplete``, marked complete, moved
to ``/experiments`` and the file flushed, so a reader (or a resumed run) sees whole experiments only.

Example (a file made by ``impactgym-dataset``)::

    with ImpactDataset("impacts.h5") as ds:
        for batch in ds.windows(ds.select(material=("foam", "metal"), location="C2"), size=4096, step=10):
            spectra = np.abs(np.fft.rfft(np.linalg.norm(batch.data, axis=2), axis=1))
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from numpy.typing import NDArray

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "IMU_STREAMS",
    "JOINT_STREAMS",
    "STREAMS",
    "DatasetError",
    "Experiment",
    "ExperimentInfo",
    "ExperimentRecord",
    "ImpactDataset",
    "Windows",
    "check_experiment_group",
    "create_dataset_file",
    "read_header",
    "sliding_windows",
    "write_experiment",
]

FORMAT = "impactgym-dataset"
FORMAT_VERSION = 1
IMU_STREAMS: tuple[str, ...] = ("imu_acc", "imu_gyro", "contact_force_n")
JOINT_STREAMS: tuple[str, ...] = ("joint_pos", "joint_vel", "joint_torque", "ee_pos", "ee_vel")
STREAMS: tuple[str, ...] = IMU_STREAMS + JOINT_STREAMS
EXPERIMENTS_GROUP = "experiments"
INCOMPLETE_GROUP = "_incomplete"
# Byte shuffling helps the smooth 1 kHz streams and hurts the quantised IMU and force (measured on
# protocol runs: gzip 4 gives about 0.48 MB per 3 s experiment this way, 0.60 MB with shuffle everywhere).
_SHUFFLE = {"joint_vel", "joint_torque", "ee_pos", "ee_vel"}
# gzip 1, not 4: writing one 3 s experiment costs 45 ms instead of 65 ms (the writer is the parent
# process, which shares the cores with the workers) for 0.55 MB instead of 0.52 MB. lzf would
# take 26 ms, but at 0.69 MB and readable only where h5py's own filter is installed.
_GZIP_LEVEL = 1
_CHUNK_ROWS = {"imu": 16384, "joint": 4096}
_HEADER_KEYS = (
    "fingerprint",
    "settings",
    "envs_version",
    "n_experiments",
    "imu_rate_hz",
    "joint_rate_hz",
    "imu_t0_s",
    "joint_t0_s",
    "complete",
)


class DatasetError(Exception):
    """A file that is not a readable impactgym dataset, or not the one asked for."""


def _rate(stream: str) -> str:
    return "imu" if stream in IMU_STREAMS else "joint"


def _check_stream(stream: str) -> str:
    if stream not in STREAMS:
        raise ValueError(f"unknown stream {stream!r}; allowed: {', '.join(STREAMS)}")
    return stream


# ---------------------------------------------------------------------------------------------- writing
@dataclass(frozen=True, kw_only=True, eq=False)
class ExperimentRecord:
    """One experiment as it goes into a file: its streams and its metadata.

    Attributes:
        name: group name, unique in the dataset.
        streams: every name of :data:`STREAMS` to its float32 array (shapes in the module docstring).
        attrs: metadata (JSON-simple values: str, int, float, bool); written as group attributes.
    """

    name: str
    streams: Mapping[str, NDArray[np.float32]]
    attrs: Mapping[str, Any]

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name or self.name.startswith("."):
            raise ValueError(f"experiment name must be non-empty without '/' or a leading '.', got {self.name!r}")
        missing = sorted(set(STREAMS) - set(self.streams))
        extra = sorted(set(self.streams) - set(STREAMS))
        if missing or extra:
            raise ValueError(f"streams must be exactly {', '.join(STREAMS)}; missing {missing}, unknown {extra}")
        reason = _shape_problem({k: np.shape(v) for k, v in self.streams.items()})
        if reason:
            raise ValueError(f"experiment {self.name!r}: {reason}")


def _shape_problem(shapes: Mapping[str, tuple[int, ...]], samples_per_step: int = 10) -> str | None:
    """Why these stream shapes are inconsistent, or None."""
    t = shapes["joint_pos"][0] if len(shapes["joint_pos"]) == 2 else -1
    dof = shapes["joint_pos"][1] if len(shapes["joint_pos"]) == 2 else -1
    want = {
        "imu_acc": (samples_per_step * t, 3),
        "imu_gyro": (samples_per_step * t, 3),
        "contact_force_n": (samples_per_step * t,),
        "joint_pos": (t, dof),
        "joint_vel": (t, dof),
        "joint_torque": (t, dof),
        "ee_pos": (t, 3),
        "ee_vel": (t, 3),
    }
    if t < 1 or dof < 1:
        return f"joint_pos must have shape (T >= 1, dof >= 1), got {shapes['joint_pos']}"
    bad = [f"{k} {tuple(shapes[k])} (want {want[k]})" for k in STREAMS if tuple(shapes[k]) != want[k]]
    return "inconsistent shapes: " + ", ".join(bad) if bad else None


def _attr(value: Any) -> Any:
    if value is None:
        return math.nan
    if isinstance(value, (dict, list, tuple)):
        return json.dumps(value, sort_keys=True)
    return value


def write_experiment(file: h5py.File, record: ExperimentRecord) -> None:
    """Write ``record`` into ``file`` atomically: fill a temporary group, mark it, move it, flush.

    Raises:
        DatasetError: the file already holds a finished experiment of that name.
    """
    final = f"{EXPERIMENTS_GROUP}/{record.name}"
    if final in file:
        raise DatasetError(f"{file.filename}: experiment {record.name!r} is already written")
    tmp = f"{INCOMPLETE_GROUP}/{record.name}"
    if tmp in file:
        del file[tmp]
    group = file.require_group(INCOMPLETE_GROUP).create_group(record.name)
    for key in STREAMS:
        data = np.ascontiguousarray(record.streams[key], dtype=np.float32)
        rows = min(len(data), _CHUNK_ROWS[_rate(key)])
        group.create_dataset(
            key,
            data=data,
            chunks=(max(rows, 1), *data.shape[1:]),
            compression="gzip",
            compression_opts=_GZIP_LEVEL,
            shuffle=key in _SHUFFLE,
        )
    for key, value in record.attrs.items():
        group.attrs[key] = _attr(value)
    group.attrs["name"] = record.name
    group.attrs["complete"] = True  # written last: a group without it was cut short
    file.require_group(EXPERIMENTS_GROUP)
    file.move(tmp, final)
    file.flush()
    try:
        os.fsync(file.id.get_vfd_handle())
    except (OSError, TypeError, ValueError):  # a driver without a file descriptor: flushed is all we get
        pass


def create_dataset_file(
    path: str | os.PathLike[str],
    *,
    settings: Mapping[str, Any],
    fingerprint: str,
    envs_version: str,
    n_experiments: int,
    imu_rate_hz: float = 10_000.0,
    joint_rate_hz: float = 1_000.0,
    envs_source_sha256: str = "",
) -> None:
    """Create a new, empty dataset file at ``path``.

    The file appears whole or not at all (written beside ``path``, then renamed onto it).

    Args:
        path: where the file goes; missing parent folders are created.
        settings: the generator's settings (JSON-simple), stored as JSON.
        fingerprint: identifies the settings and the envs version; a resumed run must match it.
        envs_version: version of the simulator that makes the data.
        n_experiments: size of the grid.
        imu_rate_hz: rate of :data:`IMU_STREAMS`.
        joint_rate_hz: rate of :data:`JOINT_STREAMS`.
        envs_source_sha256: hash of the simulator's source, for the record.

    Raises:
        FileExistsError: ``path`` exists (an existing file is never replaced).
    """
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists; refusing to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.creating")
    with h5py.File(tmp, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["fingerprint"] = fingerprint
        f.attrs["settings"] = json.dumps(settings, sort_keys=True)
        f.attrs["envs_version"] = envs_version
        f.attrs["envs_source_sha256"] = envs_source_sha256
        f.attrs["n_experiments"] = int(n_experiments)
        f.attrs["imu_rate_hz"] = float(imu_rate_hz)
        f.attrs["joint_rate_hz"] = float(joint_rate_hz)
        f.attrs["imu_t0_s"] = 1.0 / imu_rate_hz - 1.0 / joint_rate_hz
        f.attrs["joint_t0_s"] = 0.0
        f.attrs["complete"] = False
        f.create_group(EXPERIMENTS_GROUP)
        f.create_group(INCOMPLETE_GROUP)
    os.replace(tmp, path)


def read_header(file: h5py.File) -> dict[str, Any]:
    """The root attributes of an open dataset file, JSON fields decoded.

    Raises:
        DatasetError: the file is not an impactgym dataset of a version this code reads.
    """
    attrs = file.attrs
    fmt = attrs.get("format")
    if fmt != FORMAT:
        raise DatasetError(
            f"{file.filename} is an HDF5 file but not an impactgym dataset "
            f"(root attribute 'format' is {fmt!r}, expected {FORMAT!r})"
        )
    version = int(attrs.get("format_version", -1))
    if version != FORMAT_VERSION:
        raise DatasetError(
            f"{file.filename} has dataset format version {version}; this code reads version {FORMAT_VERSION}"
        )
    header = {k: _decode(v) for k, v in attrs.items()}
    missing = [k for k in _HEADER_KEYS if k not in header]
    if missing:
        raise DatasetError(f"{file.filename}: the dataset header lacks {', '.join(missing)}; the file is damaged")
    try:
        header["settings"] = json.loads(header["settings"])
    except (TypeError, ValueError):
        raise DatasetError(
            f"{file.filename}: the dataset header's settings are not JSON; the file is damaged"
        ) from None
    return header


def check_experiment_group(group: h5py.Group) -> str | None:
    """Why ``group`` is not a whole experiment, or None when it is."""
    if not bool(group.attrs.get("complete", False)):
        return "not marked complete"
    missing = [k for k in STREAMS if not isinstance(group.get(k), h5py.Dataset)]
    if missing:
        return f"missing streams {missing}"
    return _shape_problem({k: group[k].shape for k in STREAMS})


def _decode(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


# ---------------------------------------------------------------------------------------------- reading
@dataclass(frozen=True, kw_only=True)
class ExperimentInfo:
    """What one experiment was: its scenario and ground truth (from the group's attributes).

    Attributes:
        name: group name.
        index: position in the dataset's grid (the order the reader lists experiments in).
        robot: robot name.
        material: material name, "none" for a collision-free run.
        location: "C2" or "C3".
        direction_deg: angle between path and surface, deg.
        speed_mps: path speed, m/s.
        repetition: repetition index of the scenario (0-based).
        seed: the ``reset`` seed of the run.
        onset_time_s: first contact, s (NaN for no contact).
        peak_force_n: largest true contact force, N.
        iso_limit_n: ISO/TS 15066 transient limit of a body surrogate, N (NaN otherwise).
        n_steps: control steps after the reset (the streams have ``n_steps + 1`` joint rows).
        scenario_json: the episode's scenario as JSON (with the episode seed the env drew).
        specimen_json: the drawn specimen's contact law as JSON ("null" without a target).
    """

    name: str
    index: int
    robot: str
    material: str
    location: str
    direction_deg: float
    speed_mps: float
    repetition: int
    seed: int
    onset_time_s: float
    peak_force_n: float
    iso_limit_n: float
    n_steps: int
    scenario_json: str
    specimen_json: str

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
        a = {k: _decode(v) for k, v in group.attrs.items()}
        try:
            return cls(
                name=str(a["name"]),
                index=int(a["index"]),
                robot=str(a["robot"]),
                material=str(a["material"]),
                location=str(a["location"]),
                direction_deg=float(a["direction_deg"]),
                speed_mps=float(a["speed_mps"]),
                repetition=int(a["repetition"]),
                seed=int(a["seed"]),
                onset_time_s=float(a["onset_time_s"]),
                peak_force_n=float(a["peak_force_n"]),
                iso_limit_n=float(a.get("iso_limit_n", math.nan)),
                n_steps=int(a["n_steps"]),
                scenario_json=str(a["scenario"]),
                specimen_json=str(a.get("specimen", "null")),
            )
        except KeyError as e:
            raise DatasetError(f"{group.file.filename}: experiment {group.name} lacks attribute {e}") from None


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
        return self.streams[_check_stream(stream)]

    @property
    def samples_per_step(self) -> int:
        """IMU rows per joint row (10)."""
        return round(self.imu_rate_hz / self.joint_rate_hz)

    def rate_hz(self, stream: str) -> float:
        """Sample rate of ``stream``, Hz."""
        return self.imu_rate_hz if _rate(_check_stream(stream)) == "imu" else self.joint_rate_hz

    def time_s(self, stream: str) -> NDArray[np.float64]:
        """Time of every row of ``stream``, s."""
        n = len(self[stream])
        if _rate(stream) == "imu":
            return self.imu_t0_s + np.arange(n) / self.imu_rate_hz
        return self.joint_t0_s + np.arange(n) / self.joint_rate_hz

    def aligned(self, streams: Sequence[str] | None = None) -> dict[str, NDArray[Any]]:
        """The streams on the IMU's time base: a 1 kHz row is held over its 10 IMU rows.

        Row n of every returned array belongs to IMU row n; ``"time_s"`` is added.
        """
        names = STREAMS if streams is None else tuple(_check_stream(s) for s in streams)
        k = self.samples_per_step
        out: dict[str, NDArray[Any]] = {"time_s": self.time_s("imu_acc")}
        for name in names:
            x = self.streams[name]
            out[name] = x if _rate(name) == "imu" else np.repeat(x, k, axis=0)
        return out

    def windows(self, stream: str = "imu_acc", *, size: int = 4096, step: int = 10) -> Windows:
        """Sliding windows of ``size`` rows every ``step`` rows, ending on multiples of ``step``.

        With the defaults (the IMU paper's 4096 samples every 10) a window ends with each control
        step's last IMU sample: window i holds what an online detector has seen at ``time_s[i]``.
        """
        data, stop = sliding_windows(self[stream], size=size, step=step)
        t0 = self.imu_t0_s if _rate(stream) == "imu" else self.joint_t0_s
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
    for name, value in (("size", size), ("step", step)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {value!r}")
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
        for field, wanted in filters.items():
            if wanted is None:
                continue
            values = _as_tuple(wanted)
            present = sorted({getattr(i, field) for i in self.infos})
            unknown = [v for v in values if not any(_matches(p, (v,)) for p in present)]
            if unknown:
                shown = ", ".join(repr(p) for p in present)
                raise ValueError(f"no experiment in {self.path} has {field} {unknown[0]!r}; present: {shown}")
            chosen = [i for i in chosen if _matches(getattr(i, field), values)]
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
        _check_stream(stream)
        for experiment in self.experiments(selection):
            yield experiment.windows(stream, size=size, step=step)

"""The HDF5 format of an impact dataset: what ``impactgym-dataset`` writes and :mod:`envs.datasets.reader` reads.

One file holds one dataset, one group per experiment (one protocol run)::

    /                      attrs: format ("impactgym-dataset"), format_version, fingerprint, settings (JSON),
                           envs_version, envs_source_sha256, n_experiments (size of the grid), complete,
                           imu_rate_hz, joint_rate_hz, imu_t0_s, joint_t0_s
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

Attributes of an experiment: the fields of :class:`ExperimentKey` (``name``, ``index`` (position in
the grid), ``robot``, ``material`` ("none" for a collision-free run), ``location``,
``direction_deg``, ``speed_mps``, ``repetition``, ``seed`` (the ``reset`` seed)), then ``scenario``
(JSON of the episode's scenario, with the episode seed the env drew from it), ``specimen`` (JSON of
the drawn contact law), ``onset_time_s``, ``peak_force_n``, ``iso_limit_n`` (NaN unless a body
surrogate), ``n_steps``, ``envs_version`` and ``complete``.

``onset_time_s`` without contact: the file stores NaN (format version 1); the reader
(:class:`envs.datasets.ExperimentInfo`) returns ``math.inf`` for it, the meaning the env's
``info["onset_time_s"]`` has ("not yet, or never"), so ``t >= info.onset_time_s`` is False for every
``t`` of a collision-free run, in a file as in a live episode.

Writes are atomic per experiment: a group is filled under ``/_incomplete``, marked complete, moved
to ``/experiments`` and the file flushed, so a reader (or a resumed run) sees whole experiments only.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from numpy.typing import NDArray

__all__ = [
    "EXPERIMENTS_GROUP",
    "FORMAT",
    "FORMAT_VERSION",
    "IMU_STREAMS",
    "INCOMPLETE_GROUP",
    "JOINT_STREAMS",
    "STREAMS",
    "DatasetError",
    "ExperimentKey",
    "ExperimentRecord",
    "check_experiment_group",
    "check_stream",
    "create_dataset_file",
    "decode_attr",
    "read_header",
    "stream_rate",
    "write_experiment",
]

FORMAT = "impactgym-dataset"
FORMAT_VERSION = 1
IMU_STREAMS: tuple[str, ...] = ("imu_acc", "imu_gyro", "contact_force_n")  # the env's sensor keys at 10 kHz + truth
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


def stream_rate(stream: str) -> str:
    """ "imu" for a stream at the IMU's rate, "joint" for one at the control rate."""
    return "imu" if stream in IMU_STREAMS else "joint"


def check_stream(stream: str) -> str:
    """Return ``stream`` if it names a stream, else raise a ValueError naming the streams."""
    if stream not in STREAMS:
        raise ValueError(f"unknown stream {stream!r}; allowed: {', '.join(STREAMS)}")
    return stream


@dataclass(frozen=True, kw_only=True)
class ExperimentKey:
    """Which run of a grid an experiment is: the attributes that the grid sets and the reader selects by.

    The grid's :class:`envs.datasets.ExperimentTask` and the reader's
    :class:`envs.datasets.ExperimentInfo` both extend it, so the two cannot disagree on them.

    Attributes:
        name: group name, unique in the dataset.
        index: position in the dataset's grid (the order the reader lists experiments in).
        robot: robot name.
        material: material name, "none" for a collision-free run.
        location: "C2" or "C3".
        direction_deg: angle between path and surface, deg.
        speed_mps: path speed, m/s.
        repetition: repetition index of the scenario (0-based).
        seed: the ``reset`` seed of the run.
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

    def key_attrs(self) -> dict[str, Any]:
        """The key as group attributes, ``name`` left out (:func:`write_experiment` writes it)."""
        return {f.name: getattr(self, f.name) for f in fields(ExperimentKey) if f.name != "name"}

    @classmethod
    def key_from_attrs(cls, attrs: Mapping[str, Any]) -> dict[str, Any]:
        """The key's fields from decoded group attributes, cast to their types.

        Raises:
            KeyError: an attribute is missing.
        """
        return {f.name: _KEY_TYPES[f.name](attrs[f.name]) for f in fields(ExperimentKey)}


_KEY_TYPES: dict[str, type] = {f.name: {"str": str, "int": int, "float": float}[f.type] for f in fields(ExperimentKey)}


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
        rows = min(len(data), _CHUNK_ROWS[stream_rate(key)])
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
    version = decode_attr(attrs.get("format_version", -1))
    if isinstance(version, bool) or not isinstance(version, int) or version != FORMAT_VERSION:
        raise DatasetError(
            f"{file.filename} has dataset format version {version!r}; this code reads version {FORMAT_VERSION}"
        )
    header = {k: decode_attr(v) for k, v in attrs.items()}
    missing = [k for k in _HEADER_KEYS if k not in header]
    if missing:
        raise DatasetError(f"{file.filename}: the dataset header lacks {', '.join(missing)}; the file is damaged")
    try:
        header["settings"] = json.loads(header["settings"])
    except (TypeError, ValueError):
        raise DatasetError(
            f"{file.filename}: the dataset header's settings are not JSON; the file is damaged"
        ) from None
    _check_time_base(file.filename, header)
    return header


def _check_time_base(filename: str, header: Mapping[str, Any]) -> None:
    """The rates must be positive, the IMU's a whole multiple of the joints' (up to 1000), the origins finite."""
    values = {k: header[k] for k in ("imu_rate_hz", "joint_rate_hz", "imu_t0_s", "joint_t0_s")}
    ok = all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in values.values())
    if ok and values["imu_rate_hz"] > 0 and values["joint_rate_hz"] > 0:
        ratio = values["imu_rate_hz"] / values["joint_rate_hz"]
        ok = 1 <= round(ratio) <= 1000 and abs(ratio - round(ratio)) < 1e-9
    else:
        ok = False
    if not ok:
        raise DatasetError(f"{filename}: the dataset header's time base {values} is not valid; the file is damaged")


def check_experiment_group(group: h5py.Group, samples_per_step: int = 10) -> str | None:
    """Why ``group`` is not a whole experiment (``samples_per_step`` IMU rows per joint row), or None when it is."""
    if not bool(group.attrs.get("complete", False)):
        return "not marked complete"
    missing = [k for k in STREAMS if not isinstance(group.get(k), h5py.Dataset)]
    if missing:
        return f"missing streams {missing}"
    return _shape_problem({k: group[k].shape for k in STREAMS}, samples_per_step)


def decode_attr(value: Any) -> Any:
    """An HDF5 attribute value as a plain Python value (str, int, float, list)."""
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value

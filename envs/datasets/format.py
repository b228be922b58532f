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

Part files (crash safety): HDF5 is not crash-consistent, and a process killed in the middle of
a write or flush can leave a file whose metadata is damaged, older experiments included. So while a
run is going, every finished experiment is first committed to a part file of its own in the folder
``<file>.parts/`` (:func:`parts_dir`): ``<name>.h5``, with root attributes ``format``
("impactgym-dataset-part"), ``format_version`` and ``fingerprint`` (the dataset's), and the
experiment at ``/experiments/<name>`` exactly as in the dataset file. A part is written as
``<name>.h5.tmp``, fsync'd, renamed onto its name (``os.replace``, atomic on POSIX) and the folder
fsync'd: it is there whole or not at all. The dataset file is a working copy built from the parts
(:func:`copy_experiment`) and, once the grid is complete, rebuilt from them into a temporary file
that replaces it atomically (:func:`build_dataset_file`); then the folder is removed.
:class:`envs.datasets.DatasetWriter` has the resume rules.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from collections.abc import Iterable, Mapping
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
    "PART_FORMAT",
    "STREAMS",
    "DatasetError",
    "ExperimentKey",
    "ExperimentRecord",
    "build_dataset_file",
    "check_experiment_group",
    "check_stream",
    "copy_experiment",
    "create_dataset_file",
    "decode_attr",
    "fsync_dir",
    "fsync_file",
    "part_experiment",
    "parts_dir",
    "read_header",
    "stream_rate",
    "temporary_paths",
    "write_experiment",
    "write_part_file",
]

FORMAT = "impactgym-dataset"
FORMAT_VERSION = 1
PART_FORMAT = "impactgym-dataset-part"  # root attribute ``format`` of a part file (see the module docstring)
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


def write_experiment(file: h5py.File, record: ExperimentRecord, *, fsync: bool = True) -> None:
    """Write ``record`` into ``file`` atomically: fill a temporary group, mark it, move it, flush.

    Args:
        file: an open dataset (or part) file.
        record: the experiment.
        fsync: also fsync the file (on disk, not only in the operating system's cache).

    Raises:
        DatasetError: the file already holds a finished experiment of that name.
    """
    group = _begin(file, record.name)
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
    _commit(file, record.name, fsync=fsync)


def copy_experiment(source: h5py.Group, file: h5py.File, *, fsync: bool = False) -> None:
    """Copy the finished experiment ``source`` (a group of another file) into ``file`` atomically.

    HDF5's object copy: the streams go as stored (compressed chunks, filters, attributes), nothing
    is decompressed or recompressed; under ``/_incomplete`` first, then moved, then flushed.

    Args:
        source: an experiment group, e.g. a part file's ``/experiments/<name>``.
        file: the dataset file to copy it into.
        fsync: also fsync ``file``.

    Raises:
        DatasetError: ``source`` is not a whole experiment, or ``file`` already holds one of its name.
    """
    name = source.name.rsplit("/", 1)[-1]
    problem = check_experiment_group(source)
    if problem:
        raise DatasetError(f"{source.file.filename}: experiment {name!r} is damaged ({problem})")
    _begin(file, name, create=False)
    file.copy(source, file[INCOMPLETE_GROUP], name=name)
    _commit(file, name, fsync=fsync)


def _begin(file: h5py.File, name: str, *, create: bool = True) -> h5py.Group | None:
    """Make room for ``name`` under ``/_incomplete`` (a leftover of it removed); its new group if ``create``."""
    if f"{EXPERIMENTS_GROUP}/{name}" in file:
        raise DatasetError(f"{file.filename}: experiment {name!r} is already written")
    incomplete = file.require_group(INCOMPLETE_GROUP)
    if name in incomplete:
        del incomplete[name]
    return incomplete.create_group(name) if create else None


def _commit(file: h5py.File, name: str, *, fsync: bool) -> None:
    """Move ``/_incomplete/<name>`` into ``/experiments`` and flush (and fsync)."""
    file.require_group(EXPERIMENTS_GROUP)
    file.move(f"{INCOMPLETE_GROUP}/{name}", f"{EXPERIMENTS_GROUP}/{name}")
    file.flush()
    if fsync:
        try:
            os.fsync(file.id.get_vfd_handle())
        except (OSError, TypeError, ValueError):  # a driver without a file descriptor: flushed is all we get
            pass


def fsync_file(path: str | os.PathLike[str]) -> None:
    """Flush a closed file's data to the disk (fsync)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(path: str | os.PathLike[str]) -> None:
    """Make the renames and removals in folder ``path`` durable (fsync of the folder; skipped where a
    folder cannot be opened, as on Windows)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems refuse to fsync a folder
        pass
    finally:
        os.close(fd)


def parts_dir(path: str | os.PathLike[str]) -> Path:
    """The folder of part files of the dataset file ``path``: ``<path>.parts`` (module docstring)."""
    path = Path(path)
    return path.with_name(path.name + ".parts")


def write_part_file(
    folder: str | os.PathLike[str], experiment: ExperimentRecord | h5py.Group, *, fingerprint: str
) -> Path:
    """Commit an experiment to its part file ``<folder>/<name>.h5``: there whole, or not at all.

    Written as ``<name>.h5.tmp``, fsync'd, renamed onto ``<name>.h5`` (replacing a part of that
    name) and the folder fsync'd; the temporary file is removed if anything fails before the rename.

    Args:
        folder: the parts folder (:func:`parts_dir`), existing.
        experiment: a finished experiment: a record, or a whole group of a dataset file (copied as stored).
        fingerprint: the dataset's fingerprint, recorded in the part.

    Returns:
        The part file.

    Raises:
        DatasetError: ``experiment`` is a group that is not a whole experiment.
    """
    folder = Path(folder)
    name = experiment.name if isinstance(experiment, ExperimentRecord) else experiment.name.rsplit("/", 1)[-1]
    final, tmp = folder / f"{name}.h5", folder / f"{name}.h5.tmp"
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = PART_FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["fingerprint"] = fingerprint
            if isinstance(experiment, ExperimentRecord):
                write_experiment(f, experiment, fsync=False)
            else:
                copy_experiment(experiment, f)
        fsync_file(tmp)
        os.replace(tmp, final)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_dir(folder)
    return final


def _write_header(
    f: h5py.File,
    *,
    settings: Mapping[str, Any],
    fingerprint: str,
    envs_version: str,
    n_experiments: int,
    imu_rate_hz: float,
    joint_rate_hz: float,
    envs_source_sha256: str,
    complete: bool,
) -> None:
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
    f.attrs["complete"] = bool(complete)
    f.create_group(EXPERIMENTS_GROUP)
    f.create_group(INCOMPLETE_GROUP)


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

    The file appears whole or not at all (written beside ``path`` as ``.<name>.creating``,
    fsync'd, then renamed onto it).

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
    tmp = temporary_paths(path)[0]
    with h5py.File(tmp, "w") as f:
        _write_header(
            f,
            settings=settings,
            fingerprint=fingerprint,
            envs_version=envs_version,
            n_experiments=n_experiments,
            imu_rate_hz=imu_rate_hz,
            joint_rate_hz=joint_rate_hz,
            envs_source_sha256=envs_source_sha256,
            complete=False,
        )
    fsync_file(tmp)
    os.replace(tmp, path)
    fsync_dir(path.parent)


def build_dataset_file(
    path: str | os.PathLike[str],
    parts: Iterable[str | os.PathLike[str]],
    *,
    complete: bool,
    settings: Mapping[str, Any],
    fingerprint: str,
    envs_version: str,
    n_experiments: int,
    imu_rate_hz: float = 10_000.0,
    joint_rate_hz: float = 1_000.0,
    envs_source_sha256: str = "",
    keep_old: str | os.PathLike[str] | None = None,
) -> None:
    """Build the dataset file ``path`` from part files, replacing what is there atomically.

    Written beside ``path`` as ``.<name>.rebuilding`` (the header, then every part's experiment
    copied as stored, :func:`copy_experiment`), fsync'd, renamed onto ``path`` and the folder
    fsync'd: ``path`` holds the old file or the new one, never a mixture. The arguments after
    ``complete`` are :func:`create_dataset_file`'s.

    Args:
        path: the dataset file.
        parts: part files (:func:`write_part_file`), each of ``fingerprint``.
        complete: the root attribute ``complete``.
        keep_old: where the file at ``path`` goes before the new one replaces it (None: it is
            replaced). Between the two renames there is no file at ``path``.

    Raises:
        DatasetError: a part is not a part file of ``fingerprint`` or its experiment is not whole
            (``path`` is then left as it was).
    """
    path = Path(path)
    tmp = temporary_paths(path)[1]
    try:
        with h5py.File(tmp, "w") as f:
            _write_header(
                f,
                settings=settings,
                fingerprint=fingerprint,
                envs_version=envs_version,
                n_experiments=n_experiments,
                imu_rate_hz=imu_rate_hz,
                joint_rate_hz=joint_rate_hz,
                envs_source_sha256=envs_source_sha256,
                complete=complete,
            )
            for part in parts:
                with h5py.File(part, "r") as p:
                    copy_experiment(part_experiment(p, fingerprint), f)
        fsync_file(tmp)
        if keep_old is not None and (path.exists() or path.is_symlink()):
            os.replace(path, keep_old)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_dir(path.parent)


def part_experiment(part: h5py.File, fingerprint: str) -> h5py.Group:
    """The experiment group of an open part file, checked to be a whole one of ``fingerprint``.

    Raises:
        DatasetError: the file is not a part file, is of another dataset, or its experiment is not whole.
    """
    fmt, found = decode_attr(part.attrs.get("format")), decode_attr(part.attrs.get("fingerprint"))
    if fmt != PART_FORMAT:
        raise DatasetError(f"{part.filename} is not a dataset part file (format {fmt!r}, expected {PART_FORMAT!r})")
    if found != fingerprint:
        raise DatasetError(f"{part.filename} is a part of another dataset (fingerprint {found!r}, not {fingerprint!r})")
    group = part.get(EXPERIMENTS_GROUP)
    names = list(group) if isinstance(group, h5py.Group) else []
    if len(names) != 1 or f"{names[0]}.h5" != Path(part.filename).name:
        raise DatasetError(f"{part.filename} holds experiments {names}, not the one its name says")
    experiment = group[names[0]]
    problem = check_experiment_group(experiment) if isinstance(experiment, h5py.Group) else "not a group"
    if problem:
        raise DatasetError(f"{part.filename}: experiment {names[0]!r} is damaged ({problem})")
    return experiment


def temporary_paths(path: str | os.PathLike[str]) -> tuple[Path, Path]:
    """The temporary files beside the dataset file ``path``: ``.<name>.creating`` and ``.<name>.rebuilding``."""
    path = Path(path)
    return path.with_name(f".{path.name}.creating"), path.with_name(f".{path.name}.rebuilding")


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

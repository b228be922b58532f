"""Writing a dataset file: create it, resume it, verify what is in it, and refuse a file that is not its.

A file's fingerprint (:func:`dataset_fingerprint`) covers the format, the grid's settings, the
envs version and a hash of the envs source (:func:`envs_source_hash`): a rerun with the same
arguments on the same code resumes the file; anything else is refused with the difference in words.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py

import envs
from envs.datasets.experiment import IMU_RATE_HZ, JOINT_RATE_HZ
from envs.datasets.format import (
    EXPERIMENTS_GROUP,
    FORMAT,
    FORMAT_VERSION,
    INCOMPLETE_GROUP,
    DatasetError,
    ExperimentRecord,
    check_experiment_group,
    create_dataset_file,
    read_header,
    write_experiment,
)
from envs.datasets.grid import ExperimentTask, GridSpec

__all__ = ["DatasetWriter", "dataset_fingerprint", "envs_source_hash"]


def envs_source_hash() -> str:
    """SHA-256 of the simulator's source files: data made by different code must not be mixed."""
    h = hashlib.sha256()
    root = Path(envs.__file__).parent
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def dataset_fingerprint(settings: Mapping[str, Any], envs_version: str, source_hash: str) -> str:
    """SHA-256 of the format, the simulator's version and source hash, and the grid's settings."""
    blob = json.dumps(
        {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "envs_version": envs_version,
            "envs_source_sha256": source_hash,
            "settings": settings,
        },
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()


class DatasetWriter:
    """The dataset file as the parent process writes it: validated, resumable, written atomically.

    A new file is created with the grid's header. An existing one is resumed only when it is this
    grid's dataset made by this code (same fingerprint) and every experiment in it is whole and has
    its task's seed; otherwise a :class:`DatasetError` says why and the file is left untouched.
    Experiments of an interrupted run left under ``/_incomplete`` are discarded (and redone).

    Args:
        path: the HDF5 file.
        grid: the dataset's grid.
        tasks: its runs (:func:`envs.datasets.grid.build_tasks`).

    Raises:
        DatasetError: the file is not this grid's dataset, is damaged, or cannot be opened for writing.
    """

    def __init__(self, path: Path, grid: GridSpec, tasks: Sequence[ExperimentTask]) -> None:
        self.path = path
        self.tasks = {t.name: t for t in tasks}
        settings = grid.settings()
        source_hash = envs_source_hash()
        fingerprint = dataset_fingerprint(settings, envs.__version__, source_hash)
        self.discarded = 0
        if path.exists() or path.is_symlink():
            self._check_existing(settings, fingerprint, source_hash)
        else:
            create_dataset_file(
                path,
                settings=settings,
                fingerprint=fingerprint,
                envs_version=envs.__version__,
                n_experiments=len(tasks),
                imu_rate_hz=IMU_RATE_HZ,
                joint_rate_hz=JOINT_RATE_HZ,
                envs_source_sha256=source_hash,
            )
        try:
            self.file = h5py.File(path, "r+")
        except OSError as e:
            raise DatasetError(f"cannot open {path} for writing ({e}); is another run using it?") from e
        self.done = set(self.file[EXPERIMENTS_GROUP])
        incomplete = self.file.get(INCOMPLETE_GROUP)
        if incomplete is not None and len(incomplete):
            # Our own experiments cut short by an interruption: never moved into place, redone now.
            for name in list(incomplete):
                del incomplete[name]
                self.discarded += 1
            self.file.flush()

    def _check_existing(self, settings: Mapping[str, Any], fingerprint: str, source_hash: str) -> None:
        advice = "it was left untouched; move it away or choose another --out"
        try:
            self._check_contents(settings, fingerprint, source_hash, advice)
        except DatasetError:
            raise
        except Exception as e:  # h5py raises OSError, KeyError, RuntimeError... on damaged files
            raise DatasetError(f"{self.path} is damaged ({type(e).__name__}: {e}); {advice}") from e

    def _check_contents(self, settings: Mapping[str, Any], fingerprint: str, source_hash: str, advice: str) -> None:
        path = self.path
        if not path.is_file():
            raise DatasetError(f"{path} exists and is not a regular file; {advice}")
        if not h5py.is_hdf5(path):
            raise DatasetError(f"{path} exists and is not an HDF5 file (no HDF5 signature); {advice}")
        try:
            f = h5py.File(path, "r")
        except OSError as e:
            raise DatasetError(f"{path} cannot be opened as HDF5 ({e}); it may be damaged or in use; {advice}") from e
        with f:
            try:
                header = read_header(f)
            except DatasetError as e:
                raise DatasetError(f"{e}; {advice}") from None
            if header["fingerprint"] != fingerprint:
                raise DatasetError(f"{path} {_difference(header, settings, source_hash)}; {advice}")
            group = f.get(EXPERIMENTS_GROUP)
            if not isinstance(group, h5py.Group):
                raise DatasetError(f"{path} lacks its '{EXPERIMENTS_GROUP}' group; it is damaged; {advice}")
            for name in group:
                task = self.tasks.get(name)
                problem = check_experiment_group(group[name])
                if task is None:
                    problem = "not an experiment of this grid"
                elif problem is None and int(group[name].attrs.get("seed", -1)) != task.seed:
                    problem = f"seed {group[name].attrs.get('seed')} differs from the grid's {task.seed}"
                if problem:
                    raise DatasetError(f"{path}: experiment {name!r} is damaged ({problem}); {advice}")

    def write(self, record: ExperimentRecord) -> None:
        """Write one finished experiment (atomically, flushed)."""
        write_experiment(self.file, record)
        self.done.add(record.name)

    def close(self) -> None:
        """Record whether the grid is complete and close the file; safe to call twice."""
        if self.file.id.valid:
            self.done = set(self.file[EXPERIMENTS_GROUP])
            complete = self.done >= set(self.tasks)
            if bool(self.file.attrs.get("complete", False)) != complete:
                self.file.attrs["complete"] = complete
            self.file.close()


def _difference(header: Mapping[str, Any], settings: Mapping[str, Any], source_hash: str) -> str:
    """Why an existing file's fingerprint differs from this run's, in words."""
    old = header.get("settings", {})
    changed = [
        f"{k}: file {old.get(k)!r}, now {settings.get(k)!r}"
        for k in sorted(set(old) | set(settings))
        if old.get(k) != settings.get(k)
    ]
    if changed:
        return "was made with other settings (" + "; ".join(changed) + "); resuming needs the same arguments"
    if header.get("envs_version") != envs.__version__:
        return f"was made by envs {header.get('envs_version')}, this is envs {envs.__version__}"
    if header.get("envs_source_sha256") != source_hash:
        return (
            "was made by other simulator code (envs source changed since the file was started); "
            "finish it with that code or start a new file"
        )
    return "has a fingerprint this run does not reproduce"

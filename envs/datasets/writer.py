"""Writing a dataset file: create it, resume it, verify what is in it, and refuse a file that is not its.

A file's fingerprint (:func:`dataset_fingerprint`) covers the format, the grid's settings, the
envs version and a hash of the envs source (:func:`envs_source_hash`): a rerun with the same
arguments on the same code resumes the file; anything else is refused with the difference in words.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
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
    PART_FORMAT,
    DatasetError,
    ExperimentRecord,
    build_dataset_file,
    check_experiment_group,
    copy_experiment,
    create_dataset_file,
    decode_attr,
    part_experiment,
    parts_dir,
    read_header,
    temporary_paths,
    write_part_file,
)
from envs.datasets.grid import ExperimentTask, GridSpec

try:
    import fcntl
except ImportError:  # Windows: no advisory lock
    fcntl = None  # type: ignore[assignment]

__all__ = ["DatasetWriter", "dataset_fingerprint", "envs_source_hash"]

_LOCK = ".lock"  # in the parts folder
_ADVICE = "it was left untouched; move it away or choose another --out"
_ADVICE_PARTS = "nothing was touched; move the folder away or choose another --out"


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


class _Refused(DatasetError):
    """The file is not this run's to touch: foreign, another grid or code, another format version, in use."""


class _Damaged(DatasetError):
    """The file is this dataset's (or cannot be told apart from it) but is not whole."""


class DatasetWriter:
    """The dataset file as the parent process writes it: validated, resumable, crash-safe.

    Every finished experiment is committed first to its own part file in ``<path>.parts/``
    (:func:`envs.datasets.format.write_part_file`: written to a temporary name, fsync'd, renamed),
    then copied into the dataset file, a working copy that a run killed at any moment leaves
    readable in all but rare cases. Once the grid is complete, :meth:`close` rebuilds the file from
    the parts into a temporary file that replaces it atomically, then removes the parts folder.
    A kill at any moment, even in the middle of an HDF5 write, loses no committed experiment.

    Opening an existing file (a resume), with the parts folder locked against a second run:

    * a file of another grid, other code, another format version, not an impactgym dataset, or a
      foreign part in the parts folder: a :class:`DatasetError` says why; nothing is touched;
    * a damaged file (truncated, overwritten, an HDF5 structure cut by a kill, an experiment not
      whole): rebuilt from the parts if there are any (the damaged one kept as ``<path>.damaged``);
      without parts it is refused untouched, as it then holds data nothing else has;
    * temporary leftovers (``*.h5.tmp`` parts, half-written ``/_incomplete`` groups, an unfinished
      rebuild) are removed and their experiments redone; committed parts the file lacks are copied
      in; experiments of the file that lack a part get one (a file from before part files).

    Args:
        path: the HDF5 file.
        grid: the dataset's grid.
        tasks: its runs (:func:`envs.datasets.grid.build_tasks`).

    Raises:
        DatasetError: the file is not this grid's dataset, is damaged with no parts to rebuild it
            from, or cannot be opened for writing (another run holds it).
    """

    def __init__(self, path: Path, grid: GridSpec, tasks: Sequence[ExperimentTask]) -> None:
        self.path = Path(path)
        self.parts_dir = parts_dir(self.path)
        self.tasks = {t.name: t for t in tasks}
        self._order = [t.name for t in tasks]
        settings = grid.settings()
        source_hash = envs_source_hash()
        self.fingerprint = dataset_fingerprint(settings, envs.__version__, source_hash)
        self._header: dict[str, Any] = {
            "settings": settings,
            "fingerprint": self.fingerprint,
            "envs_version": envs.__version__,
            "n_experiments": len(tasks),
            "imu_rate_hz": IMU_RATE_HZ,
            "joint_rate_hz": JOINT_RATE_HZ,
            "envs_source_sha256": source_hash,
        }
        self.discarded = 0  # half-written experiments removed (to be redone)
        self.restored = 0  # committed parts the file lacked, copied in
        self.rebuilt: str | None = None  # why the file was rebuilt from its parts on opening
        self.damaged_copy: Path | None = None  # where the damaged file was kept
        self._parts: dict[str, Path] = {}
        self._lock_fd: int | None = None
        self.file: h5py.File | None = None
        existed = self.parts_dir.is_dir()
        self._lock()
        try:
            self._open(settings, source_hash)
        except BaseException:
            if self.file is not None:
                self.file.close()
            self._unlock(remove=not existed and not self._parts)
            raise

    # ------------------------------------------------------------------ opening
    def _lock(self) -> None:
        """Create the parts folder and lock it (an advisory lock: one run per file at a time)."""
        try:
            self.parts_dir.mkdir(parents=True, exist_ok=True)
        except FileExistsError:
            raise DatasetError(f"{self.parts_dir} exists and is not a folder; move it away") from None
        fd = os.open(self.parts_dir / _LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise DatasetError(
                    f"{self.path} is being written by another run ({self.parts_dir / _LOCK} is locked)"
                ) from None
        self._lock_fd = fd

    def _unlock(self, *, remove: bool) -> None:
        """Release the lock; with ``remove``, delete the lock file and the parts folder if it is then empty."""
        if self._lock_fd is None:
            return
        if remove:
            with contextlib.suppress(OSError):
                (self.parts_dir / _LOCK).unlink()
            with contextlib.suppress(OSError):
                self.parts_dir.rmdir()  # not empty (a file that is not ours): left
        os.close(self._lock_fd)
        self._lock_fd = None

    def _open(self, settings: Mapping[str, Any], source_hash: str) -> None:
        exists = self.path.exists() or self.path.is_symlink()
        damage = None
        if exists:
            try:
                self._check_existing(settings, source_hash)
            except _Damaged as e:
                damage = e
        parts, leftovers, broken = self._scan_parts()
        if damage is not None and not parts:
            raise DatasetError(f"{damage}; {_ADVICE}") from damage.__cause__
        # From here on the file and the folder are this run's.
        for path in [*leftovers, *temporary_paths(self.path)]:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
        for path in broken:
            os.replace(path, path.with_name(path.name + ".damaged"))
        self.discarded += len(leftovers) + len(broken)
        self._parts = parts
        if damage is not None or (not exists and parts):
            self._rebuild(str(damage) if damage is not None else f"{self.path} is missing", keep=damage is not None)
        elif not exists:
            create_dataset_file(self.path, **self._header)
        try:
            self.file = h5py.File(self.path, "r+")
        except OSError as e:
            raise DatasetError(f"cannot open {self.path} for writing ({e}); is another program using it?") from e
        incomplete = self.file.get(INCOMPLETE_GROUP)
        if incomplete is not None and len(incomplete):
            # Our own experiments cut short by an interruption: never moved into place, redone now.
            for name in list(incomplete):
                del incomplete[name]
                self.discarded += 1
            self.file.flush()
        self.done = set(self.file[EXPERIMENTS_GROUP])
        for name in self._order:  # committed, but the run was killed before it reached the file
            if name in parts and name not in self.done:
                self._copy_in(name)
                self.restored += 1
        if not self.done >= set(self.tasks):
            for name in self._order:  # experiments of the file without a part (made before part files)
                if name in self.done and name not in parts:
                    self._parts[name] = write_part_file(
                        self.parts_dir, self.file[f"{EXPERIMENTS_GROUP}/{name}"], fingerprint=self.fingerprint
                    )

    def _scan_parts(self) -> tuple[dict[str, Path], list[Path], list[Path]]:
        """The parts folder's committed parts (name to file), its temporary leftovers and its damaged parts.

        A damaged part (not HDF5, truncated, its experiment not whole) cannot come from a kill (a
        part is renamed into place only once whole and fsync'd); it is set aside, not deleted.

        Raises:
            DatasetError: a part of another dataset or grid, or an HDF5 file that is not a part, is
                there (nothing is touched).
        """
        parts: dict[str, Path] = {}
        leftovers, damaged = [], []
        for entry in sorted(self.parts_dir.iterdir()):
            if entry.name.endswith(".h5.tmp"):
                leftovers.append(entry)
                continue
            if not entry.name.endswith(".h5") or not entry.is_file():
                continue  # the lock, a damaged part set aside, or not ours: left alone
            name = entry.name[: -len(".h5")]
            try:
                f = h5py.File(entry, "r")
            except Exception:
                damaged.append(entry)
                continue
            with f:
                try:
                    fmt, found = decode_attr(f.attrs.get("format")), decode_attr(f.attrs.get("fingerprint"))
                except Exception:
                    damaged.append(entry)
                    continue
                if fmt != PART_FORMAT:
                    raise _Refused(f"{self.parts_dir} holds {entry.name}, which is not a part file; {_ADVICE_PARTS}")
                if found != self.fingerprint:
                    raise _Refused(
                        f"{self.parts_dir} holds {entry.name}, a part of another dataset (other settings or "
                        f"code); {_ADVICE_PARTS}"
                    )
                try:
                    seed = int(part_experiment(f, self.fingerprint).attrs.get("seed", -1))
                except Exception:
                    damaged.append(entry)
                    continue
                task = self.tasks.get(name)
                if task is None or seed != task.seed:
                    raise _Refused(
                        f"{self.parts_dir} holds {entry.name}, not an experiment of this grid; {_ADVICE_PARTS}"
                    )
            parts[name] = entry
        return parts, leftovers, damaged

    def _rebuild(self, reason: str, *, keep: bool) -> None:
        """Build the file from the parts, replacing it atomically (the old one kept as ``<path>.damaged``)."""
        names = [n for n in self._order if n in self._parts]
        damaged = self.path.with_name(self.path.name + ".damaged") if keep else None
        build_dataset_file(
            self.path,
            [self._parts[n] for n in names],
            complete=len(names) == len(self._order),
            keep_old=damaged,
            **self._header,
        )
        self.rebuilt, self.damaged_copy = reason, damaged

    def _copy_in(self, name: str) -> None:
        with h5py.File(self._parts[name], "r") as p:
            copy_experiment(part_experiment(p, self.fingerprint), self.file)
        self.done.add(name)

    def _check_existing(self, settings: Mapping[str, Any], source_hash: str) -> None:
        try:
            self._check_contents(settings, source_hash)
        except DatasetError:
            raise
        except Exception as e:  # h5py raises OSError, KeyError, RuntimeError... on damaged files
            raise _Damaged(f"{self.path} is damaged ({type(e).__name__}: {e})") from e

    def _check_contents(self, settings: Mapping[str, Any], source_hash: str) -> None:
        """Raise :class:`_Refused` (with the advice) or :class:`_Damaged` (without) unless the file is whole."""
        path = self.path
        if not path.is_file():
            raise _Refused(f"{path} exists and is not a regular file; {_ADVICE}")
        if not h5py.is_hdf5(path):
            raise _Damaged(f"{path} exists and is not an HDF5 file (no HDF5 signature)")
        try:
            f = h5py.File(path, "r")
        except OSError as e:
            if "unable to lock file" in str(e).lower():  # HDF5's file locking: a writer has it open
                raise _Refused(f"{path} is open in another program ({e}); {_ADVICE}") from e
            raise _Damaged(f"{path} cannot be opened as HDF5 ({e}); it may be damaged or in use") from e
        with f:
            fmt = decode_attr(f.attrs.get("format"))
            if fmt != FORMAT:
                raise _Refused(
                    f"{path} is an HDF5 file but not an impactgym dataset "
                    f"(root attribute 'format' is {fmt!r}, expected {FORMAT!r}); {_ADVICE}"
                )
            version = decode_attr(f.attrs.get("format_version", -1))
            if version != FORMAT_VERSION or isinstance(version, bool):
                raise _Refused(f"{path} has dataset format version {version!r}, not {FORMAT_VERSION}; {_ADVICE}")
            try:
                header = read_header(f)
            except DatasetError as e:
                raise _Damaged(str(e)) from None
            if header["fingerprint"] != self.fingerprint:
                raise _Refused(f"{path} {_difference(header, settings, source_hash)}; {_ADVICE}")
            group = f.get(EXPERIMENTS_GROUP)
            if not isinstance(group, h5py.Group):
                raise _Damaged(f"{path} lacks its '{EXPERIMENTS_GROUP}' group; it is damaged")
            for name in group:
                task = self.tasks.get(name)
                problem = check_experiment_group(group[name])
                if task is None:
                    raise _Refused(f"{path}: experiment {name!r} is not an experiment of this grid; {_ADVICE}")
                if problem is None and int(group[name].attrs.get("seed", -1)) != task.seed:
                    problem = f"seed {group[name].attrs.get('seed')} differs from the grid's {task.seed}"
                if problem:
                    raise _Damaged(f"{path}: experiment {name!r} is damaged ({problem})")

    # ------------------------------------------------------------------ writing
    def write(self, record: ExperimentRecord) -> None:
        """Commit one finished experiment to its part file, then copy it into the dataset file.

        Raises:
            DatasetError: the file already holds an experiment of that name.
        """
        if record.name in self.done:
            raise DatasetError(f"{self.path}: experiment {record.name!r} is already written")
        self._parts[record.name] = write_part_file(self.parts_dir, record, fingerprint=self.fingerprint)
        self._copy_in(record.name)

    def close(self) -> None:
        """Record whether the grid is complete and close the file; safe to call twice.

        A complete grid's file is rebuilt from the parts (atomically replaced), then the parts
        folder is removed; an incomplete one keeps its parts for the next run.
        """
        if self._lock_fd is None:
            return
        complete = False
        try:
            if self.file is not None and self.file.id.valid:
                self.done = set(self.file[EXPERIMENTS_GROUP])
                complete = self.done >= set(self.tasks)
                if bool(self.file.attrs.get("complete", False)) != complete:
                    self.file.attrs["complete"] = complete
                self.file.close()
            if complete:
                if set(self._parts) >= set(self.tasks):
                    build_dataset_file(self.path, [self._parts[n] for n in self._order], complete=True, **self._header)
                # The file is whole and in place: the parts are not needed any more.
                for path in self._parts.values():
                    with contextlib.suppress(FileNotFoundError):
                        path.unlink()
                self._parts = {}
        finally:
            self._unlock(remove=complete)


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

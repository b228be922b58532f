"""Crash safety of dataset runs: kill a run with SIGKILL at random moments, resume, compare.

:func:`crash_test` makes a small grid uninterrupted (the reference), then in rounds: each round
makes the grid from no file in a subprocess that is killed with SIGKILL at a random moment and
restarted with the same grid (a resume), until a run ends by itself; rounds follow one another
until ``kills`` SIGKILLs have hit runs still working (a run that ends before its kill moment ends
its round). Kills alternate between the run's whole process group (a job killed with its workers)
and its parent alone (the OOM killer's choice; the workers notice and exit). A kill's moment,
counted from the run's start, is drawn uniformly over the reference run's time to its first write
plus one interval between its writes, so kills fall in the start-up, while workers simulate, and
during the parent's writes, and each run makes little progress. After each round the file must
hold every experiment of the grid exactly once, each readable through
:class:`envs.datasets.ImpactDataset` and bit-identical (streams and attributes) to the reference,
with no part files or temporary files left beside it; :class:`CrashReport` says what was found
(for the first round that fails, else the last).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from envs.datasets.format import EXPERIMENTS_GROUP, INCOMPLETE_GROUP, STREAMS, DatasetError
from envs.datasets.grid import GridSpec, build_tasks
from envs.datasets.reader import ImpactDataset
from envs.validate import check_int, check_positive, check_seed

__all__ = ["CrashReport", "crash_test", "run_in_subprocess"]

_CHILD = (
    "import json, sys\n"
    "from envs.datasets import GridSpec, RunOptions, generate\n"
    "grid, out, workers = json.loads(sys.argv[1]), sys.argv[2], int(sys.argv[3])\n"
    "grid = {k: tuple(tuple(x) if isinstance(x, list) else x for x in v) if isinstance(v, list) else v\n"
    "        for k, v in grid.items()}\n"
    "s = generate(GridSpec(**grid), RunOptions(out=out, workers=workers, progress=False, verbose=True))\n"
    "print(json.dumps(s.to_dict()))\n"
)


def _grid_json(grid: GridSpec) -> str:
    d = grid.settings()
    d["speed_limits_mps"] = [[m, v] for m, v in d["speed_limits_mps"].items()]
    return json.dumps(d)


def _start(grid: GridSpec, out: Path, workers: int, log: Path) -> subprocess.Popen[bytes]:
    """The dataset run in a new session (its own process group), stdout and stderr to ``log``."""
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with log.open("ab") as fh:
        return subprocess.Popen(
            [sys.executable, "-c", _CHILD, _grid_json(grid), str(out), str(workers)],
            cwd=root,
            env=env,
            stdout=fh,
            stderr=fh,
            start_new_session=True,
        )


def run_in_subprocess(
    grid: GridSpec, out: Path, *, workers: int = 1, timeout_s: float = 3600.0
) -> tuple[float, list[float]]:
    """Make ``grid`` into ``out`` in a subprocess, uninterrupted.

    Returns:
        Its wall time, s, and the times of its writes since its start, s.

    Raises:
        RuntimeError: the run failed (its log's tail in the message).
    """
    log = out.with_suffix(".log")
    log.unlink(missing_ok=True)
    t0 = time.monotonic()
    proc = _start(grid, out, workers, log)
    writes: list[float] = []
    try:
        deadline = t0 + timeout_s
        while proc.poll() is None and time.monotonic() < deadline:
            n = _writes(log)
            writes += [time.monotonic() - t0] * (n - len(writes))
            time.sleep(0.01)
        code = proc.poll()
    finally:
        _kill_group(proc)
    if code != 0:
        raise RuntimeError(f"the dataset run into {out} exited {code}: {log.read_text(errors='replace')[-2000:]}")
    return time.monotonic() - t0, writes


def _writes(log: Path) -> int:
    """How many experiments the run logging into ``log`` has written ("wrote NAME" lines)."""
    try:
        text = log.read_text(errors="replace")
    except OSError:
        return 0
    return sum(line.startswith("wrote ") for line in text.splitlines())


def _count(log: Path, text: str) -> int:
    """Lines of ``log`` that hold ``text``."""
    try:
        return sum(text in line for line in log.read_text(errors="replace").splitlines())
    except OSError:
        return 0


def _kill_group(proc: subprocess.Popen[bytes]) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=30)


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _wait_group_gone(pgid: int, timeout_s: float = 60.0) -> bool:
    """Wait until no process of the group is left (the workers of a killed parent exit by themselves)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not _group_alive(pgid):
            return True
        time.sleep(0.05)
    return False


@dataclass(frozen=True, kw_only=True)
class CrashReport:
    """What a crash test found (JSON-simple through :meth:`to_dict`).

    Attributes:
        experiments: experiments of the grid.
        rounds: times the grid was made from no file (each killed and resumed until a run ended by itself).
        kills: SIGKILLs sent; kills_group / kills_parent: of the whole process group / of the parent only.
        kills_during_run: kills that hit a run still working: all of them (a run that ends before its
            kill moment ends its round instead).
        restarts: runs started after the first of their round (resumes).
        workers_left_behind: kills after which a worker outlived its killed parent for 60 s.
        present_once: every grid experiment is in the file, none twice, nothing else, nothing under
            ``/_incomplete``; missing / extra: names that are not / should not be there.
        readable: every experiment loads through ImpactDataset.
        equal_to_reference: every experiment's streams and attributes are bit-identical to the
            uninterrupted run's; differing: the names that are not.
        complete: the file's header says the grid is complete.
        leftovers: files left beside the finished file (its parts folder, temporary files); a
            damaged file kept by a rebuild (``crashed.h5.damaged``) is not one, it is reported in
            damaged_copy.
        rebuilt_from_parts: resumes that found the file damaged (or missing) and rebuilt it from its parts.
        damaged_copy: a rebuild kept a damaged file beside the finished one.
        resume_error: why a resumed run failed (the tail of its log), or None; a file a run
            refuses to resume is not checked further.
        reference_wall_s, crash_wall_s: wall time of the uninterrupted run and of the killed runs, s.
        kill_horizon_s: the kills' moments are uniform over this time from a run's start, s.
    """

    experiments: int
    rounds: int
    kills: int
    kills_group: int
    kills_parent: int
    kills_during_run: int
    restarts: int
    workers_left_behind: int
    present_once: bool
    missing: list[str]
    extra: list[str]
    readable: bool
    equal_to_reference: bool
    differing: list[str]
    complete: bool
    leftovers: list[str]
    rebuilt_from_parts: int
    damaged_copy: bool
    resume_error: str | None
    reference_wall_s: float
    crash_wall_s: float
    kill_horizon_s: float

    @property
    def ok(self) -> bool:
        """Whether the resumed file is what an uninterrupted run makes."""
        ok = self.present_once and self.readable and self.equal_to_reference and self.complete
        return ok and not self.leftovers and self.resume_error is None

    def to_dict(self) -> dict[str, Any]:
        """The fields and ``ok``."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["ok"] = self.ok
        return d


def _contents(path: Path) -> dict[str, tuple[dict[str, bytes], dict[str, Any]]]:
    """Every experiment's streams (bytes) and attributes (NaN as a string, so it compares equal)."""
    out = {}
    with h5py.File(path, "r") as f:
        for name, g in f[EXPERIMENTS_GROUP].items():
            streams = {k: g[k][()].tobytes() for k in STREAMS}
            attrs = {}
            for k, v in g.attrs.items():
                v = v.item() if isinstance(v, np.generic) else v
                attrs[k] = "nan" if isinstance(v, float) and math.isnan(v) else v
            out[name] = (streams, attrs)
    return out


def crash_test(
    grid: GridSpec,
    workdir: Path,
    *,
    kills: int = 20,
    workers: int = 2,
    seed: int = 0,
    timeout_s: float = 3600.0,
) -> CrashReport:
    """Run the crash test of the module docstring in ``workdir`` (it writes ``reference.h5`` and ``crashed.h5``).

    Args:
        grid: the grid (a small one: it is made ``rounds`` times, with ``kills + rounds`` runs in all).
        workdir: a directory for the files and the runs' logs.
        kills: SIGKILLs to send, each to a run still working.
        workers: worker processes of each run.
        seed: seed of the kill moments and kinds.
        timeout_s: the longest a single run may take, s.

    Raises:
        RuntimeError: the reference run failed.
    """
    check_int("kills", kills, lo=0)
    check_int("workers", workers, lo=1)
    check_seed(seed)
    check_positive("timeout_s", timeout_s, unit="s")
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    reference, crashed = workdir / "reference.h5", workdir / "crashed.h5"
    _remove(workdir, ("reference.", "crashed.", ".reference.", ".crashed."))  # an earlier test's files and logs
    ref_wall, writes = run_in_subprocess(grid, reference, workers=workers, timeout_s=timeout_s)
    first = writes[0] if writes else ref_wall
    gap = (writes[-1] - writes[0]) / (len(writes) - 1) if len(writes) > 1 else 0.0
    horizon_s = first + gap
    names = {t.name for t in build_tasks(grid)}
    ref_contents = _contents(reference)

    rng = np.random.default_rng(seed)
    log = workdir / "crashed.log"
    sent = group_kills = restarts = left_behind = rounds = 0
    damaged_copy = False
    resume_error, check = None, None
    t0 = time.monotonic()
    while resume_error is None and (rounds == 0 or sent < kills) and rounds <= 2 * kills:
        _remove(workdir, (crashed.name, f".{crashed.name}"))  # a round starts from no file
        rounds += 1
        starts = 0
        while True:
            proc = _start(grid, crashed, workers, log)
            starts += 1
            delay = float(rng.uniform(0.0, horizon_s)) if sent < kills else timeout_s
            try:
                code = proc.wait(timeout=delay)
            except subprocess.TimeoutExpired:
                code = None
            if code is None and sent < kills:
                whole = sent % 2 == 0
                with contextlib.suppress(ProcessLookupError):
                    if whole:
                        os.killpg(proc.pid, signal.SIGKILL)
                    else:
                        os.kill(proc.pid, signal.SIGKILL)
                proc.wait()
                sent += 1
                group_kills += whole
                if not _wait_group_gone(proc.pid):
                    left_behind += 1
                    _kill_group(proc)
                    _wait_group_gone(proc.pid)
                continue
            _kill_group(proc)  # ended by itself (or ran past timeout_s): this round's last run
            if code != 0:  # the run refused to resume (or failed)
                resume_error = f"exit {code}: {log.read_text(errors='replace')[-1500:]}"
            break
        restarts += starts - 1
        damaged_copy = damaged_copy or crashed.with_name(crashed.name + ".damaged").exists()
        if resume_error is None:
            check = _check(crashed, names, ref_contents)
            if not all(check[k] for k in ("present_once", "readable", "equal_to_reference", "complete")):
                break
            if check["leftovers"]:
                break
    common = {
        "experiments": len(names),
        "rounds": rounds,
        "kills": sent,
        "kills_group": group_kills,
        "kills_parent": sent - group_kills,
        "kills_during_run": sent,
        "restarts": restarts,
        "workers_left_behind": left_behind,
        "rebuilt_from_parts": _count(log, "rebuilt it from its"),
        "damaged_copy": damaged_copy,
        "resume_error": resume_error,
        "reference_wall_s": round(ref_wall, 2),
        "crash_wall_s": round(time.monotonic() - t0, 2),
        "kill_horizon_s": round(horizon_s, 2),
    }
    if resume_error is not None or check is None:
        return CrashReport(
            **common,
            present_once=False,
            missing=[],
            extra=[],
            readable=False,
            equal_to_reference=False,
            differing=[],
            complete=False,
            leftovers=[],
        )
    return CrashReport(**common, **check)


def _remove(workdir: Path, prefixes: tuple[str, ...]) -> None:
    """Delete the files and folders of ``workdir`` whose names start with one of ``prefixes``."""
    for p in workdir.iterdir():
        if p.name.startswith(prefixes):
            if p.is_dir():
                shutil.rmtree(p)
            else:
                p.unlink()


def _check(crashed: Path, names: set[str], reference: dict[str, Any]) -> dict[str, Any]:
    """The file checks of :class:`CrashReport` for a finished ``crashed`` file."""
    with h5py.File(crashed, "r") as f:
        present = list(f[EXPERIMENTS_GROUP])
        leftover = list(f.get(INCOMPLETE_GROUP, {}))
    missing, extra = sorted(names - set(present)), sorted(set(present) - names)
    once = not missing and not extra and len(present) == len(set(present)) and not leftover
    readable, complete = True, False
    try:
        with ImpactDataset(crashed) as ds:
            complete = ds.complete
            for info in ds.infos:
                ds.load(info)
    except DatasetError:
        readable = False
    damaged = crashed.with_name(crashed.name + ".damaged")
    leftovers = sorted(
        p.name
        for p in crashed.parent.iterdir()
        if p.name.startswith((crashed.name, f".{crashed.name}")) and p not in (crashed, damaged)
    )
    got = _contents(crashed)
    differing = sorted(n for n in reference if got.get(n) != reference[n])
    return {
        "present_once": once,
        "missing": missing,
        "extra": extra,
        "readable": readable,
        "equal_to_reference": not differing and set(got) == set(reference),
        "differing": differing,
        "complete": complete,
        "leftovers": leftovers,
    }

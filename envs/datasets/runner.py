"""Making a dataset: run every experiment of a grid on a backend and write them into one HDF5 file.

:func:`generate` is what ``impactgym-dataset`` calls: it creates or resumes the file
(:class:`envs.datasets.writer.DatasetWriter`), runs the pending experiments on worker processes
or Ray tasks (:mod:`envs.datasets.backends`), writes each as it arrives, restarts a pool that lost
a worker, and returns a :class:`Summary`. A run stopped in any way, SIGKILL included, resumes on
the next call with the same grid: every finished experiment is committed to a part file in
``<out>.parts/`` before it goes into the file, a damaged file is rebuilt from the parts, and the
complete file is rebuilt from them and put in place atomically (``docs/datasets_crash_safety.md``).

Example::

    from envs.datasets import GridSpec, RunOptions, generate

    grid = GridSpec(materials=("foam", "metal"), locations=("C2",), directions_deg=(90.0,),
                    speeds_mps=(0.2,), repetitions=1, no_collision_repetitions=1)
    summary = generate(grid, RunOptions(out="small.h5", workers=2, progress=False))
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from envs.datasets import backends
from envs.datasets.backends import BACKENDS
from envs.datasets.grid import GridSpec, build_tasks
from envs.datasets.writer import DatasetWriter
from envs.validate import check_choice, check_int

__all__ = ["RunOptions", "Summary", "generate"]

_POOL_RESTARTS = 3  # a pool whose worker died is restarted this often in one run


@dataclass(frozen=True, kw_only=True)
class RunOptions:
    """How a dataset is made (none of it changes the data).

    Attributes:
        out: the HDF5 file (while it is not complete, its part files are in ``<out>.parts/``).
        workers: parallel simulations (worker processes or Ray tasks in flight).
        backend: "process" (worker processes on this machine) or "ray" (Ray tasks).
        ray_address: address for ``ray.init`` (None: start a local Ray instance; "auto": a running one).
        progress: show a progress bar with an ETA on stderr.
        verbose: print one line per written experiment on stderr.
    """

    out: Path = Path("impact_dataset.h5")
    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    backend: str = "process"
    ray_address: str | None = None
    progress: bool = True
    verbose: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "out", Path(self.out))
        object.__setattr__(self, "workers", check_int("workers", self.workers, lo=1))
        check_choice("backend", self.backend, BACKENDS)
        if self.ray_address is not None and not isinstance(self.ray_address, str):
            raise ValueError(f"ray_address must be a string or None, got {self.ray_address!r}")


@dataclass(frozen=True, kw_only=True)
class Summary:
    """What a call did.

    Attributes:
        out: the file.
        experiments: size of the grid.
        written: experiments written by this call.
        skipped: experiments already in the file.
        discarded_incomplete: half-written experiments of an interrupted run, removed and redone.
        restored_from_parts: experiments an interrupted run had committed (part files) but not yet
            copied into the file; copied in by this call and counted in ``skipped``.
        rebuilt: why the file was rebuilt from its part files at the start (damaged, missing), or None.
        damaged_copy: where the damaged file was kept when it was rebuilt, or None.
        failed: (name, error) of experiments whose simulation raised; rerun to retry them.
        seconds: wall time of the call, s.
        bytes: file size, bytes.
        dataset_bytes_per_impact: file size over the experiments in it, bytes.
        complete: every experiment of the grid is in the file.
        interrupted: stopped by Ctrl-C.
        error: why the call stopped early, or None.
        workers: parallel simulations.
        backend: "process" or "ray".
        worker_restarts: times the worker pool was restarted after losing a worker.
    """

    out: str
    experiments: int
    written: int
    skipped: int
    discarded_incomplete: int
    restored_from_parts: int
    rebuilt: str | None
    damaged_copy: str | None
    failed: tuple[tuple[str, str], ...]
    seconds: float
    bytes: int
    dataset_bytes_per_impact: float
    complete: bool
    interrupted: bool
    error: str | None
    workers: int
    backend: str
    worker_restarts: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-simple dict."""
        d = asdict(self)
        d["failed"] = [list(x) for x in self.failed]
        return d


def generate(grid: GridSpec, options: RunOptions) -> Summary:
    """Make (or resume) the dataset of ``grid`` in ``options.out``.

    Raises:
        DatasetError: the file exists and is not this grid's dataset, or is damaged (it is left untouched).
    """
    start = time.perf_counter()
    tasks = build_tasks(grid)
    dataset = DatasetWriter(options.out, grid, tasks)
    if dataset.rebuilt is not None:
        kept = f"; the damaged file is kept as {dataset.damaged_copy}" if dataset.damaged_copy else ""
        print(
            f"impactgym-dataset: {dataset.rebuilt}; rebuilt it from its {len(dataset.done)} part files in "
            f"{dataset.parts_dir}{kept}",
            file=sys.stderr,
        )
    skipped = len(dataset.done)
    pending = [t for t in tasks if t.name not in dataset.done]
    written, restarts = 0, 0
    failed: list[tuple[str, str]] = []
    interrupted, error = False, None
    bar = tqdm(
        total=len(tasks),
        initial=skipped,
        unit="exp",
        desc=options.out.name,
        disable=not options.progress,
        file=sys.stderr,
        smoothing=0.05,
    )
    try:
        while pending:
            handled: set[str] = set()
            try:
                if options.backend == "ray":
                    source = backends.ray_results(pending, options.workers, options.ray_address)
                else:
                    source = backends.process_results(pending, options.workers)
                with contextlib.closing(source) as outcomes:  # closing stops the workers, whatever happens here
                    for task, result in outcomes:
                        handled.add(task.name)
                        if isinstance(result, BaseException):
                            failed.append((task.name, f"{type(result).__name__}: {result}"))
                            print(f"impactgym-dataset: {task.name} failed: {result!r}", file=sys.stderr)
                        else:
                            dataset.write(result)
                            written += 1
                            if options.verbose:
                                print(
                                    f"wrote {task.name} ({len(dataset.done)}/{len(tasks)})", file=sys.stderr, flush=True
                                )
                        bar.update(1)
                pending = []
            except backends.WorkersLost as e:
                pending = [t for t in pending if t.name not in handled]
                if restarts >= _POOL_RESTARTS:
                    error = f"worker processes died {restarts + 1} times ({e}); {len(pending)} experiments not run"
                    break
                restarts += 1
                print(
                    f"impactgym-dataset: a worker died ({e}); restarting for the {len(pending)} remaining experiments",
                    file=sys.stderr,
                )
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
        dataset.close()
    n_in_file = len(dataset.done)
    size = options.out.stat().st_size
    return Summary(
        out=str(options.out),
        experiments=len(tasks),
        written=written,
        skipped=skipped,
        discarded_incomplete=dataset.discarded,
        restored_from_parts=dataset.restored,
        rebuilt=dataset.rebuilt,
        damaged_copy=None if dataset.damaged_copy is None else str(dataset.damaged_copy),
        failed=tuple(failed),
        seconds=time.perf_counter() - start,
        bytes=size,
        dataset_bytes_per_impact=size / n_in_file if n_in_file else math.nan,
        complete=n_in_file == len(tasks),
        interrupted=interrupted,
        error=error,
        workers=options.workers,
        backend=options.backend,
        worker_restarts=restarts,
    )

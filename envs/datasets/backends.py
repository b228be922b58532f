"""Where the experiments of a dataset run: spawned worker processes on this machine, or Ray tasks.

Both backends take the pending :class:`envs.datasets.grid.ExperimentTask` s and yield
``(task, record or exception)`` in task order, at most two tasks per worker in flight, so that
finished records do not pile up in the parent. Each worker keeps one env (its own PyBullet
client) and reuses it across tasks; only the parent writes the file.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import envs
from envs.datasets.experiment import ENV_ID, run_experiment
from envs.datasets.format import DatasetError, ExperimentRecord
from envs.datasets.grid import ExperimentTask

__all__ = ["BACKENDS", "Outcome", "WorkersLost", "process_results", "ray_results"]

BACKENDS: tuple[str, ...] = ("process", "ray")
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
_RAY_TASK_RETRIES = 3  # Ray reruns a task whose worker died this often


_WORKER_ENVS: dict[tuple[str, float | None], Any] = {}


def _worker_init(parent: int) -> None:
    """Workers leave Ctrl-C to the parent, which stops them in order, and keep stdout for the parent.

    PyBullet's C code prints to file descriptor 1; in a worker that goes to stderr, so that the
    parent's ``--json`` output stays one JSON object. ``parent`` is the parent's pid, passed by the
    parent itself: a parent killed while the worker still imported has already left the worker to
    init, whose pid ``os.getppid()`` would then give (and the worker would wait for it for ever).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with contextlib.suppress(OSError, ValueError):
        sys.stdout.flush()
        os.dup2(2, 1)
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()


def _exit_with_parent(parent: int) -> None:
    """End this worker once its parent is gone (a killed parent leaves its pool's workers blocked forever)."""
    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(1)


def _run_in_worker(task: ExperimentTask) -> ExperimentRecord:
    """Worker side: one env per process (its own PyBullet client), reused across tasks."""
    key = (task.robot, task.episode_s)
    env = _WORKER_ENVS.get(key)
    if env is None:
        import gymnasium as gym

        for old in _WORKER_ENVS.values():
            old.close()
        _WORKER_ENVS.clear()
        kwargs: dict[str, Any] = {"robot": task.robot, "material": "none"}
        if task.episode_s is not None:
            kwargs["episode_s"] = task.episode_s
        env = _WORKER_ENVS[key] = gym.make(ENV_ID, **kwargs)
    return run_experiment(task, env)


@contextlib.contextmanager
def _one_thread_per_worker() -> Iterator[None]:
    """Children started inside inherit single-threaded BLAS: a threaded BLAS in each of several
    workers slowed the episodes about 30 % on 2 cores (measured)."""
    added = [k for k in _THREAD_VARS if k not in os.environ]
    for k in added:
        os.environ[k] = "1"
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


class WorkersLost(Exception):
    """The pool lost a worker; every result that had arrived was yielded before this."""


Outcome = tuple[ExperimentTask, ExperimentRecord | BaseException]


def process_results(tasks: Sequence[ExperimentTask], workers: int) -> Iterator[Outcome]:
    """Run ``tasks`` in spawned worker processes; yield (task, record or exception) in task order.

    At most two tasks per worker are in flight, so finished records do not pile up in the parent
    (a full grid's records would take gigabytes).
    """
    context = multiprocessing.get_context("spawn")  # never fork a PyBullet client
    window = 2 * max(workers, 1)
    pending = iter(tasks)
    in_flight: deque[tuple[ExperimentTask, Any]] = deque()
    with _one_thread_per_worker():
        pool = ProcessPoolExecutor(
            max_workers=min(workers, len(tasks)),
            mp_context=context,
            initializer=_worker_init,
            initargs=(os.getpid(),),
        )
        try:
            for task in pending:  # spawns the workers, here
                in_flight.append((task, pool.submit(_run_in_worker, task)))
                if len(in_flight) >= window:
                    break
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    try:
        while in_flight:
            task, future = in_flight.popleft()
            try:
                result = future.result()
            except BrokenProcessPool as e:
                for later, f in in_flight:
                    if f.done() and not f.cancelled() and f.exception() is None:
                        yield later, f.result()
                raise WorkersLost(str(e) or "a worker process died") from e
            except Exception as e:
                result = e
            nxt = next(pending, None)
            if nxt is not None:
                in_flight.append((nxt, pool.submit(_run_in_worker, nxt)))
            yield task, result
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _ray_runtime_env() -> dict[str, Any]:
    return {
        "env_vars": {k: os.environ.get(k, "1") for k in _THREAD_VARS},
        # Ship this checkout's simulator to the workers (the cluster needs the dependencies installed).
        "py_modules": [envs],
    }


def ray_results(tasks: Sequence[ExperimentTask], workers: int, address: str | None) -> Iterator[Outcome]:
    """Run ``tasks`` as Ray tasks, at most ``workers`` in flight; yield outcomes in task order."""
    try:
        import ray
    except ImportError:
        raise DatasetError("--backend ray needs Ray: pip install 'impactgym[ray]' (or pip install ray)") from None
    started = not ray.is_initialized()
    if started:
        local = address is None and not os.environ.get("RAY_ADDRESS")
        ray.init(
            address=address,
            num_cpus=workers if local else None,  # a new local instance gets ``workers`` CPUs
            include_dashboard=False,
            log_to_driver=False,
            runtime_env=_ray_runtime_env(),
        )
    remote = ray.remote(num_cpus=1, max_retries=_RAY_TASK_RETRIES)(_run_in_worker)
    in_flight: deque[tuple[ExperimentTask, Any]] = deque()
    todo = iter(tasks)
    try:
        for task in todo:
            in_flight.append((task, remote.remote(task)))
            if len(in_flight) < 2 * workers:
                continue
            yield _ray_get(ray, *in_flight.popleft())
        while in_flight:
            yield _ray_get(ray, *in_flight.popleft())
    finally:
        for _, ref in in_flight:
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


def _ray_get(ray: Any, task: ExperimentTask, ref: Any) -> Outcome:
    try:
        return task, ray.get(ref)
    except ray.exceptions.RayError as e:
        return task, e

"""``impactgym-dataset``: run ImpactProtocol-v0 over a grid of scenarios and store every experiment.

The default grid is Table I of the IMU paper (Sec. III-A): 8 materials, locations C2 and C3,
directions 90, 75, 60, 45 and 30 deg, speeds 0.10-0.25 m/s except 0.25 m/s for wood and metal,
20 repetitions: 6000 impacts; collision-free protocol runs (material "none") are added for the
"no collision" class. Flags or a TOML file (``--config``) give smaller grids.

Each experiment runs in a worker process (its own PyBullet client) under the
:class:`envs.ProtocolController`; the parent alone writes the HDF5 file (format:
:mod:`detection.datasets`), one experiment at a time and atomically. Seeds are a hash of the
scenario and the repetition, so the data do not depend on the number of workers or their
scheduling. A run stopped in any way resumes on the next call with the same arguments.

Examples::

    impactgym-dataset --out impacts.h5                      # Table I, all cores
    impactgym-dataset --materials foam,metal --locations C2 --directions 90,45 \\
        --speeds 0.1,0.2 --repetitions 2 --workers 2 --out small.h5 --json
    impactgym-dataset --config scripts/configs/table1.toml
    impactgym-dataset --backend ray --ray-address auto --out impacts.h5   # on a Ray cluster
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import math
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from tqdm import tqdm

import envs
from detection.datasets import (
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
from envs.model.robots import check_robot
from envs.physics.materials import check_material
from envs.tasks.scenario import DIRECTION_RANGE_DEG, LOCATIONS, SPEED_RANGE_MPS

__all__ = [
    "BACKENDS",
    "TABLE_I_MATERIALS",
    "ExperimentTask",
    "GridSpec",
    "RunOptions",
    "Summary",
    "build_tasks",
    "experiment_seed",
    "generate",
    "load_config",
    "main",
    "run_experiment",
    "settings_from_args",
]

ENV_ID = "ImpactGym/ImpactProtocol-v0"
# IMU paper Table I: the eight materials; Sec. III-A: 0.25 m/s was not used for wood and metal.
TABLE_I_MATERIALS: tuple[str, ...] = (
    "foam",
    "cardboard",
    "wood",
    "metal",
    "plastic",
    "hand",
    "lower_arm",
    "upper_arm",
)
BACKENDS: tuple[str, ...] = ("process", "ray")
IMU_RATE_HZ = 10_000.0  # IMU paper Sec. IV, the env's ImuSpec
JOINT_RATE_HZ = 1_000.0  # the env's default 1 ms control step
_OBS_STREAMS = ("imu_acc", "imu_gyro", "joint_pos", "joint_vel", "joint_torque", "ee_pos", "ee_vel")
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
_POOL_RESTARTS = 3  # a pool whose worker died is restarted this often in one run
_RAY_TASK_RETRIES = 3  # Ray reruns a task whose worker died this often
_MAX_STEPS = 120_000  # 60 s episodes (the env's longest) are 60 000 steps


# ---------------------------------------------------------------------------------------------- settings
def _check_int(name: str, value: Any, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ValueError(f"{name} must be an int >= {lo}, got {value!r}")
    return int(value)


def _check_floats(name: str, values: Any, lo: float, hi: float, unit: str) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numbers in [{lo}, {hi}] {unit}, got {values!r}") from None
    bad = [v for v in out if not (math.isfinite(v) and lo <= v <= hi)]
    if bad:
        raise ValueError(f"{name} must be in [{lo}, {hi}] {unit}, got {bad[0]!r}")
    if not out:
        raise ValueError(f"{name} must not be empty")
    if len(set(out)) != len(out):
        raise ValueError(f"{name} has duplicates: {list(out)}")
    return out


def _check_names(name: str, values: Any, check: Any) -> tuple[str, ...]:
    """A non-empty tuple of distinct names, each passed through ``check`` (which raises naming the allowed)."""
    out = (values,) if isinstance(values, str) else tuple(values)
    if not out:
        raise ValueError(f"{name} must not be empty")
    for v in out:
        check(v)
    if len(set(out)) != len(out):
        raise ValueError(f"{name} has duplicates: {list(out)}")
    return out


def _check_location(name: Any) -> None:
    if name not in LOCATIONS:
        raise ValueError(f"unknown location {name!r}; allowed: {', '.join(LOCATIONS)}")


@dataclass(frozen=True, kw_only=True)
class GridSpec:
    """What a dataset holds: the grid of scenarios, its repetitions and the seed they derive from.

    Attributes:
        robot: "panda" or "iiwa".
        materials: materials hit (not "none"; collision-free runs come from ``no_collision_repetitions``).
        locations: impact locations, "C2" and/or "C3".
        directions_deg: angles between path and surface, 30-90 deg.
        speeds_mps: path speeds, 0.05-0.45 m/s.
        speed_limits_mps: (material, fastest speed in m/s) pairs; faster grid speeds are skipped for
            that material (IMU paper Sec. III-A: no 0.25 m/s for wood and metal).
        repetitions: runs of each scenario; they differ by seed (specimen spread and noise).
        no_collision_repetitions: collision-free runs of each location, direction and speed.
        episode_s: episode length, s; None: the env's own (at least 3 s).
        seed: dataset seed, from which every run's seed is hashed.
    """

    robot: str = "panda"
    materials: tuple[str, ...] = TABLE_I_MATERIALS
    locations: tuple[str, ...] = LOCATIONS
    directions_deg: tuple[float, ...] = (90.0, 75.0, 60.0, 45.0, 30.0)
    speeds_mps: tuple[float, ...] = (0.10, 0.15, 0.20, 0.25)
    speed_limits_mps: tuple[tuple[str, float], ...] = (("metal", 0.20), ("wood", 0.20))
    repetitions: int = 20
    no_collision_repetitions: int = 2
    episode_s: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        check_robot(self.robot)
        materials = (self.materials,) if isinstance(self.materials, str) else tuple(self.materials)
        if "none" in materials:
            raise ValueError(
                "materials must not include 'none': collision-free runs are set by no_collision_repetitions "
                "(--no-collision-repetitions)"
            )
        check = lambda m: check_material(m, allow_none=False)
        object.__setattr__(self, "materials", _check_names("materials", materials, check))
        object.__setattr__(self, "locations", _check_names("locations", self.locations, _check_location))
        object.__setattr__(
            self, "directions_deg", _check_floats("directions_deg", self.directions_deg, *DIRECTION_RANGE_DEG, "deg")
        )
        object.__setattr__(self, "speeds_mps", _check_floats("speeds_mps", self.speeds_mps, *SPEED_RANGE_MPS, "m/s"))
        limits = dict(self.speed_limits_mps)  # pairs or a mapping
        for m, v in limits.items():
            check_material(m, allow_none=False)
            _check_floats(f"speed_limits_mps[{m!r}]", (v,), 0.0, math.inf, "m/s")
        object.__setattr__(self, "speed_limits_mps", tuple(sorted((m, float(v)) for m, v in limits.items())))
        object.__setattr__(self, "repetitions", _check_int("repetitions", self.repetitions, 1))
        object.__setattr__(
            self, "no_collision_repetitions", _check_int("no_collision_repetitions", self.no_collision_repetitions, 0)
        )
        if self.episode_s is not None:
            ok = not isinstance(self.episode_s, bool) and isinstance(self.episode_s, (int, float))
            if not (ok and 0.0 < self.episode_s <= 60.0):
                raise ValueError(f"episode_s must be None or in (0, 60] s, got {self.episode_s!r}")
            object.__setattr__(self, "episode_s", float(self.episode_s))
        object.__setattr__(self, "seed", _check_int("seed", self.seed, 0))

    def settings(self) -> dict[str, Any]:
        """The grid as a JSON-simple dict (stored in the file; part of its fingerprint)."""
        d = asdict(self)
        d["speed_limits_mps"] = dict(self.speed_limits_mps)
        for key in ("materials", "locations", "directions_deg", "speeds_mps"):
            d[key] = list(d[key])
        return d

    def speed_allowed(self, material: str, speed_mps: float) -> bool:
        """False when ``speed_mps`` exceeds the material's speed limit."""
        limit = dict(self.speed_limits_mps).get(material, math.inf)
        return speed_mps <= limit + 1e-9


@dataclass(frozen=True, kw_only=True)
class RunOptions:
    """How a dataset is made (none of it changes the data).

    Attributes:
        out: the HDF5 file.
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
        object.__setattr__(self, "workers", _check_int("workers", self.workers, 1))
        if self.backend not in BACKENDS:
            raise ValueError(f"unknown backend {self.backend!r}; allowed: {', '.join(BACKENDS)}")
        if self.ray_address is not None and not isinstance(self.ray_address, str):
            raise ValueError(f"ray_address must be a string or None, got {self.ray_address!r}")


@dataclass(frozen=True, kw_only=True)
class ExperimentTask:
    """One protocol run of the grid.

    Attributes:
        index: position in the grid.
        name: group name in the file.
        robot: robot name.
        material: material, or "none" for a collision-free run.
        location: "C2" or "C3".
        direction_deg: angle between path and surface, deg.
        speed_mps: path speed, m/s.
        repetition: repetition index (0-based).
        seed: the ``reset`` seed.
        episode_s: episode length, s (None: the env's own).
    """

    index: int
    name: str
    robot: str
    material: str
    location: str
    direction_deg: float
    speed_mps: float
    repetition: int
    seed: int
    episode_s: float | None


def _num(x: float) -> str:
    """A float for a name: shortest round-trip form, without a trailing ".0"."""
    return repr(float(x)).removesuffix(".0")


def experiment_seed(
    *, grid_seed: int, robot: str, material: str, location: str, direction_deg: float, speed_mps: float, repetition: int
) -> int:
    """The run's ``reset`` seed: a 63-bit hash of the scenario and the repetition.

    It depends on nothing else (not the grid's other entries, not the worker), so a run has the same
    data in any grid, with any number of workers.

    >>> experiment_seed(grid_seed=0, robot="panda", material="foam", location="C2", direction_deg=90.0,
    ...                 speed_mps=0.1, repetition=0) == experiment_seed(grid_seed=0, robot="panda",
    ...                 material="foam", location="C2", direction_deg=90, speed_mps=0.1, repetition=0)
    True
    """
    key = "|".join(
        (
            FORMAT,
            str(grid_seed),
            robot,
            material,
            location,
            repr(float(direction_deg)),
            repr(float(speed_mps)),
            str(repetition),
        )
    )
    return int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "big") >> 1


def build_tasks(grid: GridSpec) -> list[ExperimentTask]:
    """Every run of ``grid`` in its canonical order: impacts by material, location, direction, speed,
    repetition; then the collision-free runs by location, direction, speed, repetition."""
    combos: list[tuple[str, str, float, float, int]] = [
        (m, loc, d, v, r)
        for m in grid.materials
        for loc in grid.locations
        for d in grid.directions_deg
        for v in grid.speeds_mps
        if grid.speed_allowed(m, v)
        for r in range(grid.repetitions)
    ]
    combos += [
        ("none", loc, d, v, r)
        for loc in grid.locations
        for d in grid.directions_deg
        for v in grid.speeds_mps
        for r in range(grid.no_collision_repetitions)
    ]
    tasks = []
    for i, (m, loc, d, v, r) in enumerate(combos):
        tasks.append(
            ExperimentTask(
                index=i,
                name=f"{m}_{loc}_dir{_num(d)}_v{_num(v)}_rep{r:02d}",
                robot=grid.robot,
                material=m,
                location=loc,
                direction_deg=d,
                speed_mps=v,
                repetition=r,
                seed=experiment_seed(
                    grid_seed=grid.seed,
                    robot=grid.robot,
                    material=m,
                    location=loc,
                    direction_deg=d,
                    speed_mps=v,
                    repetition=r,
                ),
                episode_s=grid.episode_s,
            )
        )
    return tasks


def _envs_source_hash() -> str:
    """SHA-256 of the simulator's source files: data made by different code must not be mixed."""
    h = hashlib.sha256()
    root = Path(envs.__file__).parent
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def _fingerprint(settings: Mapping[str, Any], envs_version: str, source_hash: str) -> str:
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


# ---------------------------------------------------------------------------------------------- simulation
def run_experiment(task: ExperimentTask, env: Any) -> ExperimentRecord:
    """Run one protocol experiment in ``env`` (an ImpactProtocol-v0 made for ``task.robot``).

    The streams start with the reading ``reset`` returns and end at truncation.
    """
    controller = envs.ProtocolController(env)
    options = {
        "material": task.material,
        "location": task.location,
        "direction_deg": task.direction_deg,
        "speed_mps": task.speed_mps,
    }
    obs, info = env.reset(seed=task.seed, options=options)
    rows = {k: [obs[k]] for k in _OBS_STREAMS}
    appends = [(rows[k].append, k) for k in _OBS_STREAMS]
    forces = [info["contact_force_n"]]
    steps = 0
    while True:
        obs, _, terminated, truncated, info = env.step(controller.act(obs, info))
        for append, key in appends:
            append(obs[key])
        forces.append(info["contact_force_n"])
        steps += 1
        if terminated or truncated:
            break
        if steps >= _MAX_STEPS:
            raise RuntimeError(f"{task.name}: no truncation after {steps} steps")
    streams = {k: (np.concatenate if k.startswith("imu") else np.stack)(v).astype(np.float32) for k, v in rows.items()}
    streams["contact_force_n"] = np.concatenate(forces).astype(np.float32)
    base = env.unwrapped
    onset = float(info["onset_time_s"])
    specimen = base.specimen
    specimen_dict = None
    if specimen is not None:
        specimen_dict = {
            "stiffness": float(specimen.contact.stiffness),
            "exponent": float(specimen.contact.exponent),
            "restitution": float(specimen.contact.restitution),
            "body_stiffness_n_per_m": specimen.body_stiffness_n_per_m,
            "body_mass_kg": specimen.body_mass_kg,
            "panel_stiffness_n_per_m": specimen.panel_stiffness_n_per_m,
            "panel_mass_kg": specimen.panel_mass_kg,
            "panel_damping_ratio": specimen.panel_damping_ratio,
        }
    attrs = {
        "index": task.index,
        "robot": task.robot,
        "material": task.material,
        "location": task.location,
        "direction_deg": task.direction_deg,
        "speed_mps": task.speed_mps,
        "repetition": task.repetition,
        "seed": task.seed,
        "scenario": json.dumps(base.episode_scenario.to_dict(), sort_keys=True),
        "specimen": json.dumps(specimen_dict, sort_keys=True),
        "onset_time_s": onset if math.isfinite(onset) else math.nan,  # the env reports inf or NaN before contact
        "peak_force_n": float(info["peak_force_n"]),
        "iso_limit_n": float(info.get("iso_limit_n", math.nan)),
        "n_steps": steps,
        "envs_version": envs.__version__,
    }
    return ExperimentRecord(name=task.name, streams=streams, attrs=attrs)


_WORKER_ENVS: dict[tuple[str, float | None], Any] = {}


def _worker_init() -> None:
    """Workers leave Ctrl-C to the parent, which stops them in order, and keep stdout for the parent.

    PyBullet's C code prints to file descriptor 1; in a worker that goes to stderr, so that the
    parent's ``--json`` output stays one JSON object.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with contextlib.suppress(OSError, ValueError):
        sys.stdout.flush()
        os.dup2(2, 1)
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()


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


class _WorkersLost(Exception):
    """The pool lost a worker; every result that had arrived was yielded before this."""


Outcome = tuple[ExperimentTask, ExperimentRecord | BaseException]


def _process_results(tasks: Sequence[ExperimentTask], workers: int) -> Iterator[Outcome]:
    """Run ``tasks`` in spawned worker processes; yield (task, record or exception) in task order.

    At most two tasks per worker are in flight, so finished records do not pile up in the parent
    (a full grid's records would take gigabytes).
    """
    context = multiprocessing.get_context("spawn")  # never fork a PyBullet client
    window = 2 * max(workers, 1)
    pending = iter(tasks)
    in_flight: deque[tuple[ExperimentTask, Any]] = deque()
    with _one_thread_per_worker():
        pool = ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=context, initializer=_worker_init)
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
                raise _WorkersLost(str(e) or "a worker process died") from e
            except Exception as e:
                result = e
            nxt = next(pending, None)
            if nxt is not None:
                in_flight.append((nxt, pool.submit(_run_in_worker, nxt)))
            yield task, result
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _ray_runtime_env() -> dict[str, Any]:
    import detection
    import scripts

    return {
        "env_vars": {k: os.environ.get(k, "1") for k in _THREAD_VARS},
        # Ship this checkout's packages to the workers (the cluster needs the dependencies installed).
        "py_modules": [envs, detection, scripts],
    }


def _ray_results(tasks: Sequence[ExperimentTask], workers: int, address: str | None) -> Iterator[Outcome]:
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


# ---------------------------------------------------------------------------------------------- the file
class _DatasetFile:
    """The dataset file as the parent process writes it: validated, resumable, written atomically."""

    def __init__(self, path: Path, grid: GridSpec, tasks: Sequence[ExperimentTask]) -> None:
        self.path = path
        self.tasks = {t.name: t for t in tasks}
        settings = grid.settings()
        source_hash = _envs_source_hash()
        fingerprint = _fingerprint(settings, envs.__version__, source_hash)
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


# ---------------------------------------------------------------------------------------------- driver
@dataclass(frozen=True, kw_only=True)
class Summary:
    """What a call did.

    Attributes:
        out: the file.
        experiments: size of the grid.
        written: experiments written by this call.
        skipped: experiments already in the file.
        discarded_incomplete: half-written experiments of an interrupted run, removed and redone.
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
    dataset = _DatasetFile(options.out, grid, tasks)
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
                    source = _ray_results(pending, options.workers, options.ray_address)
                else:
                    source = _process_results(pending, options.workers)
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
            except _WorkersLost as e:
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


# ---------------------------------------------------------------------------------------------- CLI
_GRID_KEYS = tuple(f.name for f in fields(GridSpec))
_RUN_KEYS = ("out", "workers", "backend", "ray_address")


def load_config(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Settings from a TOML file: keys of :class:`GridSpec` and ``out``, ``workers``, ``backend``, ``ray_address``.

    ``speed_limits_mps`` is a table (``{ wood = 0.2, metal = 0.2 }``).

    Raises:
        ValueError: the file is not TOML or has an unknown key (the message lists the allowed ones).
    """
    try:
        import tomllib
    except ImportError:  # Python 3.10
        raise ValueError("--config needs Python 3.11 or later (tomllib)") from None
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path} is not valid TOML: {e}") from None
    except OSError as e:
        raise ValueError(f"cannot read config {path}: {e}") from None
    unknown = sorted(set(data) - set(_GRID_KEYS) - set(_RUN_KEYS))
    if unknown:
        raise ValueError(f"{path}: unknown settings {unknown}; allowed: {', '.join(_GRID_KEYS + _RUN_KEYS)}")
    return data


def _split(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


def _floats(text: str) -> list[float]:
    try:
        return [float(s) for s in _split(text)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _limits(text: str) -> dict[str, float]:
    if text.strip().lower() in ("", "none"):
        return {}
    out = {}
    for item in _split(text):
        material, sep, value = item.partition("=")
        try:
            out[material.strip()] = float(value)
        except ValueError:
            sep = ""
        if not sep:
            raise argparse.ArgumentTypeError(f"expected MATERIAL=SPEED pairs like wood=0.2,metal=0.2, got {item!r}")
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="impactgym-dataset",
        description="Run ImpactProtocol-v0 over a grid of scenarios and store every experiment in one HDF5 file. "
        "Defaults: Table I of the IMU paper (6000 impacts) plus collision-free runs. "
        "Rerun the same command to resume an interrupted run.",
    )
    g = p.add_argument_group("grid (defaults: IMU paper Table I)")
    g.add_argument("--config", type=Path, help="TOML file with any of the settings below (flags override it)")
    g.add_argument("--robot", help="panda or iiwa (default panda)")
    g.add_argument("--materials", type=_split, help="comma-separated, e.g. foam,metal (default: the 8 of Table I)")
    g.add_argument("--locations", type=_split, help="comma-separated, C2 and/or C3 (default both)")
    g.add_argument("--directions", type=_floats, dest="directions_deg", help="deg, e.g. 90,45 (default 90,75,60,45,30)")
    g.add_argument("--speeds", type=_floats, dest="speeds_mps", help="m/s, e.g. 0.1,0.2 (default 0.1,0.15,0.2,0.25)")
    g.add_argument(
        "--speed-limits",
        type=_limits,
        dest="speed_limits_mps",
        help="fastest speed per material, e.g. wood=0.2,metal=0.2 (the default); 'none' for no limits",
    )
    g.add_argument("--repetitions", type=int, help="runs per scenario, differing by seed (default 20)")
    g.add_argument(
        "--no-collision-repetitions",
        type=int,
        help="collision-free runs per location, direction and speed (default 2)",
    )
    g.add_argument("--episode-s", type=float, help="episode length in s (default: the env's, at least 3 s)")
    g.add_argument("--seed", type=int, help="dataset seed every run's seed is hashed from (default 0)")
    r = p.add_argument_group("run")
    r.add_argument("--out", type=Path, help="HDF5 file (default impact_dataset.h5)")
    r.add_argument("--workers", type=int, help="parallel simulations (default: all cores)")
    r.add_argument("--backend", choices=BACKENDS, help="worker processes (default) or Ray tasks")
    r.add_argument("--ray-address", help="ray.init address (default: start a local instance; 'auto': a running one)")
    r.add_argument("--json", action="store_true", help="print one JSON object summarising the call")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--verbose", action="store_true", help="one line per written experiment on stderr")
    return p


def settings_from_args(argv: Sequence[str]) -> tuple[GridSpec, RunOptions]:
    """The grid and run options that ``impactgym-dataset ARGV`` would use (``--config`` read, flags over it).

    Raises:
        ValueError: a bad setting (the message names the allowed values).
    """
    return _settings_from(_parser().parse_args(list(argv)))


def _settings_from(args: argparse.Namespace) -> tuple[GridSpec, RunOptions]:
    values = load_config(args.config) if args.config is not None else {}
    for key in _GRID_KEYS + _RUN_KEYS:
        if getattr(args, key, None) is not None:
            values[key] = getattr(args, key)
    grid = GridSpec(**{k: values[k] for k in _GRID_KEYS if k in values})
    run = RunOptions(
        **{k: values[k] for k in _RUN_KEYS if k in values},
        progress=not args.no_progress,
        verbose=args.verbose,
    )
    return grid, run


def _interrupt(signum: int, frame: Any) -> None:
    """SIGTERM stops a run like Ctrl-C: the file is closed cleanly and the run can resume."""
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """The ``impactgym-dataset`` command; returns the exit status.

    0: the dataset is complete; 1: it is not (a failed experiment, lost workers, a file that is not
    this grid's dataset); 2: bad settings; 130: interrupted (rerun to resume).
    """
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        grid, run = _settings_from(args)
    except (TypeError, ValueError) as e:
        parser.print_usage(sys.stderr)
        print(f"impactgym-dataset: error: {e}", file=sys.stderr)
        return 2
    previous = signal.getsignal(signal.SIGTERM)
    with contextlib.suppress(ValueError):  # not the main thread: leave SIGTERM alone
        signal.signal(signal.SIGTERM, _interrupt)
    try:
        summary = generate(grid, run)
    except (DatasetError, OSError) as e:  # OSError: the disk is full, the folder is read-only...
        print(f"impactgym-dataset: error: {e}", file=sys.stderr)
        if args.json:
            print(json.dumps({"out": str(run.out), "error": str(e)}))
        return 1
    finally:
        with contextlib.suppress(ValueError, TypeError):
            signal.signal(signal.SIGTERM, previous)
    if args.json:
        print(json.dumps(summary.to_dict()))
    else:
        print(
            f"{summary.out}: wrote {summary.written}, skipped {summary.skipped} of {summary.experiments} experiments "
            f"in {summary.seconds:.1f} s ({summary.bytes / 1e6:.1f} MB, "
            f"{summary.dataset_bytes_per_impact / 1e6:.2f} MB per experiment)"
        )
    if summary.interrupted:
        print(f"impactgym-dataset: interrupted; run the same command again to resume {summary.out}", file=sys.stderr)
        return 130
    if summary.error:
        print(f"impactgym-dataset: error: {summary.error}; run the same command again to resume", file=sys.stderr)
    if summary.failed:
        print(f"impactgym-dataset: {len(summary.failed)} experiments failed; rerun to retry them", file=sys.stderr)
    return 0 if summary.complete else 1


if __name__ == "__main__":
    sys.exit(main())

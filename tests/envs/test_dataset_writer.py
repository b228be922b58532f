"""``envs.datasets.writer``'s crash safety without simulations: part files, a damaged file rebuilt from
them, leftovers removed, foreign parts refused, and a writer SIGKILLed in the middle of its HDF5 writes."""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from envs.datasets import STREAMS, DatasetError, DatasetWriter, ExperimentRecord, GridSpec, ImpactDataset, build_tasks
from envs.datasets.format import parts_dir

ROOT = Path(__file__).absolute().parents[2]
GRID = GridSpec(
    materials=("metal",),
    locations=("C2",),
    directions_deg=(90.0,),
    speeds_mps=(0.2,),
    repetitions=5,
    no_collision_repetitions=1,
    episode_s=0.3,
)
TASKS = build_tasks(GRID)  # 6 runs
NAMES = [t.name for t in TASKS]

# The same synthetic experiments in this process and in the killed writer below.
RECORD_SOURCE = """
import math
import numpy as np
from envs.datasets import ExperimentRecord


def synthetic(task, steps=1001):
    rng = np.random.default_rng(task.index)
    streams = {k: rng.normal(size=(10 * steps, 3)).astype(np.float32) for k in ("imu_acc", "imu_gyro")}
    streams["contact_force_n"] = np.abs(rng.normal(size=10 * steps)).astype(np.float32)
    for k in ("joint_pos", "joint_vel", "joint_torque"):
        streams[k] = rng.normal(size=(steps, 7)).astype(np.float32)
    streams.update({k: rng.normal(size=(steps, 3)).astype(np.float32) for k in ("ee_pos", "ee_vel")})
    attrs = {**task.key_attrs(), "scenario": "{}", "specimen": "null", "onset_time_s": math.nan,
             "peak_force_n": float(task.index), "n_steps": steps - 1}
    return ExperimentRecord(name=task.name, streams=streams, attrs=attrs)
"""
_namespace: dict[str, Any] = {}
exec(RECORD_SOURCE, _namespace)


def synthetic(task: Any, steps: int = 101) -> ExperimentRecord:
    return _namespace["synthetic"](task, steps)


def contents(path: Path) -> dict[str, tuple[dict[str, bytes], dict[str, Any]]]:
    """Every experiment's streams (bytes) and attributes (NaN as a string, so that it compares equal)."""
    out = {}
    with h5py.File(path, "r") as f:
        for name, g in f["experiments"].items():
            attrs = {}
            for k, v in g.attrs.items():
                v = v.item() if isinstance(v, np.generic) else v
                attrs[k] = "nan" if isinstance(v, float) and math.isnan(v) else v
            out[name] = ({k: g[k][()].tobytes() for k in STREAMS}, attrs)
    return out


def write(path: Path, tasks: list[Any], *, grid: GridSpec = GRID) -> DatasetWriter:
    writer = DatasetWriter(path, grid, build_tasks(grid))
    for task in tasks:
        writer.write(synthetic(task))
    writer.close()
    return writer


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("ref") / "ref.h5"
    write(path, TASKS)
    return path


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_complete_run_is_rebuilt_from_its_parts_and_removes_them(reference: Path) -> None:
    assert not parts_dir(reference).exists()
    with ImpactDataset(reference) as ds:
        assert ds.complete and ds.names == tuple(NAMES)
        for info in ds.infos:
            np.testing.assert_array_equal(ds.load(info)["imu_acc"], synthetic(TASKS[info.index]).streams["imu_acc"])


@pytest.mark.parametrize("damage", ["truncated", "garbage", "garbage_inside", "deleted"])
def test_a_damaged_file_next_to_its_parts_is_rebuilt_and_loses_nothing(
    reference: Path, tmp_path: Path, damage: str
) -> None:
    out = tmp_path / "run.h5"
    write(out, TASKS[:4])  # an interrupted run: 4 of 6 written, the parts kept
    parts = parts_dir(out)
    assert sorted(p.name for p in parts.glob("*.h5")) == sorted(f"{n}.h5" for n in NAMES[:4])
    size = out.stat().st_size
    if damage == "truncated":
        with out.open("r+b") as fh:
            fh.truncate(size // 2)
    elif damage == "garbage":
        out.write_bytes(np.random.default_rng(0).bytes(size))
    elif damage == "garbage_inside":  # the HDF5 signature kept, metadata and data past it overwritten
        with out.open("r+b") as fh:
            fh.seek(512)
            fh.write(np.random.default_rng(1).bytes(size - 1024))
    else:
        out.unlink()
    damaged_bytes = None if damage == "deleted" else out.read_bytes()
    writer = DatasetWriter(out, GRID, TASKS)
    try:
        assert writer.done == set(NAMES[:4]) and writer.rebuilt is not None
        if damage == "deleted":
            assert writer.damaged_copy is None and "missing" in writer.rebuilt
        else:
            assert writer.damaged_copy.read_bytes() == damaged_bytes  # kept as it was, beside
        for task in TASKS[4:]:
            writer.write(synthetic(task))
    finally:
        writer.close()
    assert contents(out) == contents(reference)
    with ImpactDataset(out) as ds:
        assert ds.complete and ds.names == tuple(NAMES)
    assert not parts.exists()


def test_leftovers_are_removed_and_a_commit_the_file_missed_is_copied_in(reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "run.h5"
    write(out, TASKS[:3])
    parts = parts_dir(out)
    # Killed after committing TASKS[2]'s part but before copying it in; killed while writing TASKS[3]'s
    # part and while TASKS[4] was half copied into the file; killed during a final rebuild.
    with h5py.File(out, "r+") as f:
        del f[f"experiments/{NAMES[2]}"]
        f.create_group(f"_incomplete/{NAMES[4]}").create_dataset("imu_acc", data=np.zeros((4, 3)))
    (parts / f"{NAMES[3]}.h5.tmp").write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(100))
    (out.parent / f".{out.name}.rebuilding").write_bytes(bytes(10))
    writer = DatasetWriter(out, GRID, TASKS)
    try:
        assert writer.rebuilt is None and writer.restored == 1 and writer.discarded == 2
        assert writer.done == set(NAMES[:3])
        assert not list(parts.glob("*.tmp")) and not (out.parent / f".{out.name}.rebuilding").exists()
        for task in TASKS[3:]:
            writer.write(synthetic(task))
    finally:
        writer.close()
    assert contents(out) == contents(reference) and not parts.exists()


def test_damage_without_parts_or_foreign_parts_is_refused_untouched(reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "complete.h5"
    out.write_bytes(reference.read_bytes()[: reference.stat().st_size // 2])  # a finished file: no parts left
    before = _sha(out)
    with pytest.raises(DatasetError, match="left untouched"):
        DatasetWriter(out, GRID, TASKS)
    assert _sha(out) == before and not parts_dir(out).exists()
    # Parts of another grid (another seed: the same names, other data) next to a damaged file.
    other = dataclasses.replace(GRID, seed=1)
    run = tmp_path / "run.h5"
    write(run, build_tasks(other)[:2], grid=other)
    run.write_bytes(b"garbage")
    listing = sorted(p.name for p in parts_dir(run).iterdir())
    with pytest.raises(DatasetError, match="a part of another dataset"):
        DatasetWriter(run, GRID, TASKS)
    assert run.read_bytes() == b"garbage" and sorted(p.name for p in parts_dir(run).iterdir()) == listing


def test_a_second_writer_of_the_same_file_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "run.h5"
    first = DatasetWriter(out, GRID, TASKS)
    try:
        first.write(synthetic(TASKS[0]))
        with pytest.raises(DatasetError, match="another run"):
            DatasetWriter(out, GRID, TASKS)
        first.write(synthetic(TASKS[1]))
    finally:
        first.close()
    second = DatasetWriter(out, GRID, TASKS)  # the lock is released on close
    assert second.done == set(NAMES[:2])
    second.close()


# ------------------------------------------------------------------------- SIGKILL during HDF5 writes
_CHILD = (
    RECORD_SOURCE
    + """
import sys
from envs.datasets import DatasetWriter, GridSpec, build_tasks
grid = GridSpec(materials=("metal",), locations=("C2",), directions_deg=(90.0,), speeds_mps=(0.2,),
                repetitions=5, no_collision_repetitions=1, episode_s=0.3)
tasks = build_tasks(grid)
writer = DatasetWriter(sys.argv[1], grid, tasks)
print("ready", flush=True)
for task in tasks:
    if task.name not in writer.done:
        writer.write(synthetic(task))
writer.close()
print("done", flush=True)
"""
)


def _run_child(out: Path, kill_after_s: float | None) -> bool:
    """Run the writer; SIGKILL it ``kill_after_s`` after it opened the file. True if it finished by itself."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(out)], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    try:
        line = proc.stdout.readline()
        assert line == b"ready\n", (line, proc.stderr.read().decode(errors="replace"))
        if kill_after_s is not None:
            time.sleep(kill_after_s)
            proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=120)
        return proc.returncode == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_a_writer_killed_at_random_moments_resumes_to_the_uninterrupted_file(tmp_path: Path) -> None:
    reference = tmp_path / "ref.h5"
    t0 = time.monotonic()
    assert _run_child(reference, None)
    horizon_s = max(0.2, time.monotonic() - t0 - 1.0)  # roughly its time after the imports
    out = tmp_path / "killed.h5"
    rng = np.random.default_rng(0)
    for _ in range(6):  # kills land in part writes, copies into the file, flushes and the final rebuild
        if _run_child(out, float(rng.uniform(0.0, horizon_s))):
            break
    assert _run_child(out, None)
    assert contents(out) == contents(reference)
    with ImpactDataset(out) as ds:
        assert ds.complete and ds.names == tuple(NAMES)
    assert not parts_dir(out).exists()

"""``impactgym-dataset`` end to end on a tiny grid: data, resume, worker counts, damaged files, Ray."""

from __future__ import annotations

import contextlib
import doctest
import hashlib
import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import gymnasium as gym
import h5py
import numpy as np
import pytest

import envs
from envs import datasets
from envs.contract import MATERIAL_NAMES
from envs.datasets import STREAMS, ExperimentRecord, ImpactDataset
from envs.datasets import backends as backends_module
from scripts import generate_dataset as gd

ROOT = Path(__file__).absolute().parents[2]
# 2 materials x 1 location x 1 direction x 1 speed x 2 repetitions + 1 collision-free run, 1 s episodes.
TINY = [
    "--materials",
    "foam,metal",
    "--locations",
    "C2",
    "--directions",
    "90",
    "--speeds",
    "0.2",
    "--repetitions",
    "2",
    "--no-collision-repetitions",
    "1",
    "--episode-s",
    "1.0",
    "--no-progress",
]
N_TINY = 5


def _main(argv: list[str]) -> tuple[int, dict[str, Any]]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = gd.main(argv)
    return code, json.loads(out.getvalue())


def _data(path: Path) -> dict[str, tuple[dict[str, bytes], dict[str, Any]]]:
    """Every experiment's streams (as bytes: bit-identity) and attributes, by name."""
    with h5py.File(path, "r") as f:
        out = {}
        for name, g in f["experiments"].items():
            streams = {k: g[k][()].tobytes() for k in STREAMS}
            attrs = {k: ("nan" if isinstance(v, float) and math.isnan(v) else v) for k, v in g.attrs.items()}
            out[name] = (streams, {k: (v.item() if isinstance(v, np.generic) else v) for k, v in attrs.items()})
        return out


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    path = tmp_path_factory.mktemp("ref") / "tiny.h5"
    code, summary = _main([*TINY, "--workers", "1", "--out", str(path), "--json"])
    assert code == 0, summary
    return path, summary


def test_default_grid_is_table_one() -> None:
    tasks = datasets.build_tasks(datasets.GridSpec())
    impacts = [t for t in tasks if t.material != "none"]
    assert len(impacts) == 6000
    per_material = Counter(t.material for t in impacts)
    assert per_material == {m: (600 if m in ("wood", "metal") else 800) for m in MATERIAL_NAMES}
    assert not any(t.speed_mps > 0.2 for t in impacts if t.material in ("wood", "metal"))
    assert len([t for t in tasks if t.material == "none"]) == 2 * 5 * 4 * 2
    assert len({t.name for t in tasks}) == len(tasks) and len({t.seed for t in tasks}) == len(tasks)
    assert [t.index for t in tasks] == list(range(len(tasks)))


def test_seeds_depend_on_the_scenario_only() -> None:
    grid, _ = gd.settings_from_args("--materials metal --locations C3 --speeds 0.1 --repetitions 3".split())
    full = {t.name: t for t in datasets.build_tasks(datasets.GridSpec())}
    for task in datasets.build_tasks(grid):
        assert full[task.name].seed == task.seed
    other, _ = gd.settings_from_args(["--seed", "1"])
    assert datasets.build_tasks(other)[0].seed != datasets.build_tasks(datasets.GridSpec())[0].seed


def test_toml_config_gives_the_same_settings_as_flags(tmp_path: Path) -> None:
    config = tmp_path / "grid.toml"
    config.write_text(
        'materials = ["foam", "metal"]\nlocations = ["C2"]\ndirections_deg = [90, 45]\nspeeds_mps = [0.1, 0.2]\n'
        'repetitions = 3\nspeed_limits_mps = { metal = 0.1 }\nworkers = 2\nout = "x.h5"\n'
    )
    from_toml = gd.settings_from_args(["--config", str(config)])
    from_flags = gd.settings_from_args(
        "--materials foam,metal --locations C2 --directions 90,45 --speeds 0.1,0.2 --repetitions 3 "
        "--speed-limits metal=0.1 --workers 2 --out x.h5".split()
    )
    assert from_toml == from_flags
    assert len(datasets.build_tasks(from_toml[0])) == 2 * 2 * 3 + 1 * 2 * 3 + 2 * 2 * 2
    overridden, _ = gd.settings_from_args(["--config", str(config), "--repetitions", "1"])
    assert overridden.repetitions == 1 and overridden.materials == ("foam", "metal")
    table1 = gd.settings_from_args(["--config", str(ROOT / "scripts" / "configs" / "table1.toml")])[0]
    assert table1 == datasets.GridSpec()


def test_bad_settings_name_the_allowed_values(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert gd.main(["--materials", "foam,glass"]) == 2
    assert "unknown material 'glass'; allowed: foam, cardboard" in capsys.readouterr().err
    assert gd.main(["--speeds", "0.9"]) == 2
    assert "speeds_mps must be a number in [0.05, 0.45] m/s, got 0.9" in capsys.readouterr().err
    assert gd.main(["--materials", "none"]) == 2
    assert "--no-collision-repetitions" in capsys.readouterr().err
    config = tmp_path / "bad.toml"
    config.write_text("repetitons = 3\n")
    assert gd.main(["--config", str(config)]) == 2
    assert "unknown settings ['repetitons']; allowed: robot, materials" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown backend 'dask'; allowed: process, ray"):
        datasets.RunOptions(backend="dask")


def test_tiny_grid_end_to_end(reference: tuple[Path, dict[str, Any]]) -> None:
    path, summary = reference
    assert summary["written"] == N_TINY and summary["skipped"] == 0 and summary["complete"]
    assert summary["bytes"] == path.stat().st_size and summary["dataset_bytes_per_impact"] > 0
    with ImpactDataset(path) as ds:
        assert ds.complete and len(ds) == N_TINY
        assert ds.header["envs_version"] == envs.__version__ and ds.settings["repetitions"] == 2
        for info in ds.infos:
            exp = ds.load(info)
            assert exp["imu_acc"].shape == (10 * 1001, 3) and exp["joint_torque"].shape == (1001, 7)
            assert info.n_steps == 1000 and info.scenario["material"] == info.material
            if info.collision:
                assert 0.3 < info.onset_time_s < 1.0 and info.peak_force_n > 0.0
                # The peak is taken on the 25 us grid; the stored force is its 100 us means.
                assert info.peak_force_n >= float(exp["contact_force_n"].max()) * (1 - 1e-6)
                assert info.specimen["stiffness"] > 0
            else:
                assert info.onset_time_s == math.inf and info.peak_force_n == 0.0 and info.specimen is None
        assert len(ds.select(collision=False)) == 1


def test_stored_streams_are_the_env_rollout_and_windows_match_it(reference: tuple[Path, dict[str, Any]]) -> None:
    path, _ = reference
    grid, _ = gd.settings_from_args(TINY)
    task = next(t for t in datasets.build_tasks(grid) if t.material == "metal")
    obs_rows: dict[str, list[np.ndarray]] = {k: [] for k in ("imu_acc", "joint_torque")}
    with gym.make(
        datasets.ENV_ID, material="metal", location="C2", direction_deg=90.0, speed_mps=0.2, episode_s=1.0
    ) as env:
        ctrl = envs.ProtocolController(env)
        obs, info = env.reset(seed=task.seed)
        forces = [info["contact_force_n"].copy()]
        obs_rows["imu_acc"].append(obs["imu_acc"].copy())
        obs_rows["joint_torque"].append(obs["joint_torque"].copy())
        truncated = False
        while not truncated:
            obs, _, _, truncated, info = env.step(ctrl.act(obs, info))
            obs_rows["imu_acc"].append(obs["imu_acc"].copy())
            obs_rows["joint_torque"].append(obs["joint_torque"].copy())
            forces.append(info["contact_force_n"].copy())
        seen_online = np.concatenate(obs_rows["imu_acc"])
    with ImpactDataset(path) as ds:
        exp = ds.load(task.name)
        assert exp.info.seed == task.seed
        np.testing.assert_array_equal(exp["imu_acc"], seen_online)
        np.testing.assert_array_equal(exp["joint_torque"], np.stack(obs_rows["joint_torque"]))
        np.testing.assert_array_equal(exp["contact_force_n"], np.concatenate(forces))
        windows = exp.windows("imu_acc", size=4096, step=10)
        # Window i is exactly what an online detector holds after control step stop[i] / 10 - 1.
        for i in (0, len(windows) // 3, len(windows) - 1):
            step = windows.stop[i] // 10 - 1
            np.testing.assert_array_equal(windows.data[i], np.concatenate(obs_rows["imu_acc"][: step + 1])[-4096:])
            assert windows.time_s[i] == pytest.approx(step * 1e-3)


def test_rerun_skips_everything_and_changes_no_data(reference: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    path, _ = reference
    copy = tmp_path / "again.h5"
    copy.write_bytes(path.read_bytes())
    code, summary = _main([*TINY, "--workers", "2", "--out", str(copy), "--json"])
    assert code == 0 and summary["written"] == 0 and summary["skipped"] == N_TINY
    assert _data(copy) == _data(path)


def test_one_and_two_workers_give_identical_data(reference: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    path, _ = reference
    out = tmp_path / "two.h5"
    code, summary = _main([*TINY, "--workers", "2", "--out", str(out), "--json"])
    assert code == 0 and summary["written"] == N_TINY
    assert _data(out) == _data(path)


def _synthetic(task: datasets.ExperimentTask) -> ExperimentRecord:
    t = 11
    z = np.full
    streams = {k: z((10 * t, 3), task.index, np.float32) for k in ("imu_acc", "imu_gyro")}
    streams["contact_force_n"] = z(10 * t, 0.0, np.float32)
    streams.update({k: z((t, 7), task.index, np.float32) for k in ("joint_pos", "joint_vel", "joint_torque")})
    streams.update({k: z((t, 3), task.index, np.float32) for k in ("ee_pos", "ee_vel")})
    attrs = {
        **task.key_attrs(),
        "scenario": "{}",
        "specimen": "null",
        "onset_time_s": math.nan,
        "peak_force_n": 0.0,
        "n_steps": t - 1,
    }
    return ExperimentRecord(name=task.name, streams=streams, attrs=attrs)


def test_failures_and_lost_workers_are_reported_and_retried_on_rerun(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The driver without simulations: a backend that fails one task, then loses its workers once."""
    calls: list[list[str]] = []

    def flaky(tasks, workers):
        calls.append([t.name for t in tasks])
        for i, task in enumerate(tasks):
            if len(calls) == 1 and i == 1:
                yield task, RuntimeError("simulated failure")
            elif len(calls) == 1 and i == 3:
                raise backends_module.WorkersLost("simulated lost worker")
            else:
                yield task, _synthetic(task)

    monkeypatch.setattr(backends_module, "process_results", flaky)
    out = tmp_path / "flaky.h5"
    assert gd.main([*TINY, "--out", str(out), "--json"]) == 1
    summary = json.loads(capsys.readouterr().out)
    names = [t.name for t in datasets.build_tasks(gd.settings_from_args(TINY)[0])]
    assert calls == [names, names[3:]]  # the pool is restarted for what was not handled
    assert summary["failed"] == [[names[1], "RuntimeError: simulated failure"]]
    assert summary["worker_restarts"] == 1 and summary["written"] == N_TINY - 1 and not summary["complete"]
    with ImpactDataset(out) as ds:
        assert not ds.complete and names[1] not in ds.names
    calls.clear()
    calls.append([])  # the next call is not the first: nothing fails any more
    assert gd.main([*TINY, "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert calls[1] == [names[1]] and summary["written"] == 1 and summary["skipped"] == N_TINY - 1
    with ImpactDataset(out) as ds:
        assert ds.complete and ds.names == tuple(names)


def test_doctests() -> None:
    result = doctest.testmod(datasets.grid)
    assert result.attempted > 0 and result.failed == 0


# -------------------------------------------------------------------------------------- interruptions
def _children(pid: int) -> list[int]:
    """Worker processes (spawned by multiprocessing) whose parent is ``pid``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid and b"spawn_main" in cmdline:
            found.append(int(entry.name))
    return found


def _start(out: Path, workers: int) -> tuple[subprocess.Popen[bytes], Path, Path]:
    """The command in a subprocess; its stdout and stderr go to files (no pipe a worker could hold open)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "scripts.generate_dataset", *TINY, "--workers", str(workers), "--out", str(out)]
    stdout, stderr = out.with_suffix(".out"), out.with_suffix(".err")
    with stdout.open("wb") as o, stderr.open("wb") as e:
        proc = subprocess.Popen(
            [*cmd, "--verbose", "--json"], cwd=ROOT, env=env, stdout=o, stderr=e, preexec_fn=_default_sigint
        )
    return proc, stdout, stderr


def _default_sigint() -> None:
    """Ctrl-C as at a terminal: a shell's background job inherits SIGINT ignored, and Python then
    installs no KeyboardInterrupt handler (CI run in the background would fail the Ctrl-C case)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _wait_for_writes(proc: subprocess.Popen[bytes], stderr: Path, count: int) -> None:
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        text = stderr.read_text(errors="replace")
        if sum(line.startswith("wrote ") for line in text.splitlines()) >= count:
            return
        if proc.poll() is not None:
            pytest.fail(f"the run ended (exit {proc.returncode}) before {count} writes:\n{text}")
        time.sleep(0.05)
    pytest.fail(f"no {count} writes within 120 s")


def _reap(pids: list[int]) -> None:
    """Wait for the given worker processes to end by themselves (they watch their parent)."""
    deadline = time.monotonic() + 30
    alive = list(pids)
    while alive and time.monotonic() < deadline:
        alive = [pid for pid in alive if Path(f"/proc/{pid}").exists() and b"spawn_main" in _cmdline(pid)]
        time.sleep(0.1)
    for pid in alive:  # not expected: they are the test's own workers, left behind by the kill
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    assert not alive, f"workers {alive} outlived their killed parent"


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc to find the worker processes")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT], ids=["killed", "ctrl-c"])
def test_an_interrupted_run_resumes_without_duplicates(
    reference: tuple[Path, dict[str, Any]], tmp_path: Path, sig: signal.Signals
) -> None:
    path, _ = reference
    out = tmp_path / "interrupted.h5"
    proc, _, stderr = _start(out, workers=1)
    try:
        _wait_for_writes(proc, stderr, 2)
        workers = _children(proc.pid)
        proc.send_signal(sig)
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    _reap(workers)
    assert code == (-signal.SIGKILL if sig == signal.SIGKILL else 130), stderr.read_text()
    with ImpactDataset(out) as ds:  # a valid file holding whole experiments only
        done = len(ds)
        assert 2 <= done < N_TINY and not ds.complete
    code, summary = _main([*TINY, "--workers", "2", "--out", str(out), "--json"])
    done += summary["restored_from_parts"]  # killed after an experiment's commit, before its copy into the file
    assert code == 0 and summary["skipped"] == done and summary["written"] == N_TINY - done
    assert _data(out) == _data(path)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc to find the worker processes")
def test_a_killed_worker_is_replaced_and_the_run_completes(
    reference: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    path, _ = reference
    out = tmp_path / "worker_killed.h5"
    proc, stdout, stderr = _start(out, workers=2)
    try:
        _wait_for_writes(proc, stderr, 1)
        workers = _children(proc.pid)
        assert workers, "no worker process found"
        os.kill(workers[0], signal.SIGKILL)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = stderr.read_text()
    assert proc.returncode == 0, err
    summary = json.loads(stdout.read_text())
    assert summary["complete"] and summary["worker_restarts"] == 1 and "a worker died" in err
    assert _data(out) == _data(path)


# -------------------------------------------------------------------------------------- damaged files
def _refused(out: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> str:
    before = _sha(out)
    assert gd.main([*TINY, *extra, "--out", str(out)]) == 1
    assert _sha(out) == before  # never overwritten
    return capsys.readouterr().err


def test_corrupt_or_foreign_files_are_refused_untouched(
    reference: tuple[Path, dict[str, Any]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ = reference
    junk = tmp_path / "junk.h5"
    junk.write_bytes(os.urandom(4096))
    assert "is not an HDF5 file" in _refused(junk, capsys)
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["data"] = np.arange(10)
    assert "not an impactgym dataset" in _refused(foreign, capsys)
    other_grid = tmp_path / "other.h5"
    other_grid.write_bytes(path.read_bytes())
    err = _refused(other_grid, capsys, "--repetitions", "3")
    assert "other settings (repetitions: file 2, now 3)" in err and "left untouched" in err
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    err = _refused(truncated, capsys)
    assert "truncated.h5" in err and ("damaged" in err or "cannot be opened" in err)
    with h5py.File(other_grid, "r+") as f:  # a finished experiment that lost a stream
        del f["experiments/foam_C2_dir90_v0.2_rep00/imu_gyro"]
    assert "experiment 'foam_C2_dir90_v0.2_rep00' is damaged (missing streams ['imu_gyro'])" in _refused(
        other_grid, capsys
    )


# -------------------------------------------------------------------------------------- Ray
def test_ray_backend_gives_the_same_data(reference: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    pytest.importorskip("ray")
    path, _ = reference
    out = tmp_path / "ray.h5"
    code, summary = _main([*TINY, "--backend", "ray", "--workers", "2", "--out", str(out), "--json"])
    assert code == 0 and summary["backend"] == "ray" and summary["written"] == N_TINY
    assert _data(out) == _data(path)


def test_a_file_damaged_by_a_kill_is_rebuilt_from_its_parts_on_rerun(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The driver without simulations: a run stopped after 3 experiments, its file then overwritten."""

    def synthetic(tasks, workers):
        for i, task in enumerate(tasks):
            if stop_after is not None and i == stop_after:
                raise KeyboardInterrupt
            yield task, _synthetic(task)

    monkeypatch.setattr(backends_module, "process_results", synthetic)
    out, reference = tmp_path / "run.h5", tmp_path / "reference.h5"
    stop_after = None
    assert gd.main([*TINY, "--out", str(reference), "--json"]) == 0
    capsys.readouterr()
    stop_after = 3
    assert gd.main([*TINY, "--out", str(out), "--json"]) == 130
    capsys.readouterr()
    parts = out.with_name(out.name + ".parts")
    assert len(list(parts.glob("*.h5"))) == 3
    out.write_bytes(os.urandom(out.stat().st_size))  # the damage a kill in an HDF5 flush can do, and worse
    stop_after = None
    assert gd.main([*TINY, "--out", str(out), "--json"]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert summary["skipped"] == 3 and summary["written"] == N_TINY - 3 and summary["complete"], summary
    assert "not an HDF5 file" in summary["rebuilt"] and summary["damaged_copy"] == f"{out}.damaged"
    assert "rebuilt it from its 3 part files" in captured.err
    assert _data(out) == _data(reference) and not parts.exists()

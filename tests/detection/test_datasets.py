"""The dataset reader (``envs.datasets.reader``, re-exported by ``detection.datasets``) against synthetic files
whose streams are known sample by sample."""

from __future__ import annotations

import dataclasses
import doctest
import json
import math
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

import detection.datasets as datasets
import envs.datasets
import envs.datasets.reader
from detection.datasets import DatasetError, ImpactDataset, sliding_windows
from envs.datasets.format import ExperimentRecord, create_dataset_file, write_experiment

DOF = 7
K = 10  # IMU rows per joint row


def _record(index: int, material: str, *, direction_deg: float = 90.0, steps: int = 600) -> ExperimentRecord:
    """Streams that encode their own position: imu row n holds n + 1e5 * index, joint row k holds k."""
    t = steps + 1
    n = np.arange(K * t, dtype=np.float32) + 1e5 * index
    k = np.arange(t, dtype=np.float32)
    streams = {
        "imu_acc": np.stack([n, -n, 2 * n], axis=1),
        "imu_gyro": np.stack([n, n, n], axis=1) * 1e-3,
        "contact_force_n": np.where(np.arange(K * t) >= 4000, 10.0, 0.0).astype(np.float32) * (material != "none"),
        "joint_pos": np.repeat(k[:, None], DOF, axis=1),
        "joint_vel": np.repeat(k[:, None], DOF, axis=1) * 2,
        "joint_torque": np.repeat(k[:, None], DOF, axis=1) * 3,
        "ee_pos": np.repeat(k[:, None], 3, axis=1) * 1e-3,
        "ee_vel": np.repeat(k[:, None], 3, axis=1) * 1e-4,
    }
    attrs = {
        "index": index,
        "robot": "panda",
        "material": material,
        "location": "C2",
        "direction_deg": direction_deg,
        "speed_mps": 0.1,
        "repetition": index % 2,
        "seed": 1000 + index,
        "scenario": json.dumps({"material": material, "seed": 7}),
        "specimen": json.dumps(None if material == "none" else {"stiffness": 1e5}),
        "onset_time_s": math.nan if material == "none" else 0.4,
        "peak_force_n": 0.0 if material == "none" else 10.0,
        "iso_limit_n": math.nan,
        "n_steps": steps,
        "envs_version": "0.0.test",
    }
    return ExperimentRecord(name=f"{material}_{index}", streams=streams, attrs=attrs)


@pytest.fixture
def dataset_path(tmp_path: Path) -> Path:
    path = tmp_path / "synthetic.h5"
    create_dataset_file(path, settings={"grid": "synthetic"}, fingerprint="f", envs_version="0.0.test", n_experiments=4)
    records = [
        _record(2, "metal", direction_deg=45.0),
        _record(0, "foam"),
        _record(1, "foam", direction_deg=45.0),
        _record(3, "none"),
    ]
    with h5py.File(path, "r+") as f:
        for r in records:
            write_experiment(f, r)
        # An experiment cut short: it stays under /_incomplete and the reader never shows it.
        f.require_group("_incomplete").create_group("none_4").create_dataset("imu_acc", data=np.zeros((5, 3)))
    return path


def test_reader_lists_whole_experiments_in_grid_order(dataset_path: Path) -> None:
    with ImpactDataset(dataset_path) as ds:
        assert ds.names == ("foam_0", "foam_1", "metal_2", "none_3")
        assert not ds.complete and ds.settings == {"grid": "synthetic"}
        info = ds.info("metal_2")
        assert info.direction_deg == 45.0 and info.seed == 1002 and info.onset_time_s == 0.4
        assert info.collision and info.label == "metal" and info.specimen == {"stiffness": 1e5}
        assert info.scenario == {"material": "metal", "seed": 7}


def test_select_filters_by_scenario(dataset_path: Path) -> None:
    with ImpactDataset(dataset_path) as ds:
        assert [i.name for i in ds.select(material="foam")] == ["foam_0", "foam_1"]
        assert [i.name for i in ds.select(direction_deg=45)] == ["foam_1", "metal_2"]
        assert [i.name for i in ds.select(material=("foam", "metal"), direction_deg=[45.0], repetition=1)] == ["foam_1"]
        assert [i.name for i in ds.select(collision=True, speed_mps=0.1 + 1e-12)] == list(ds.names[:3])
        assert [i.name for i in ds.select(collision=False)] == ["none_3"]
        with pytest.raises(ValueError, match=r"material 'wood'.*present: 'foam', 'metal', 'none'"):
            ds.select(material="wood")
        with pytest.raises(KeyError, match="no experiment 'x'"):
            ds.load("x")


def test_streams_and_windows_match_the_raw_data(dataset_path: Path) -> None:
    with h5py.File(dataset_path, "r") as f:
        raw = {k: f["experiments/foam_1"][k][()] for k in datasets.STREAMS}
    with ImpactDataset(dataset_path) as ds:
        exp = ds.load("foam_1")
        for k in datasets.STREAMS:
            np.testing.assert_array_equal(exp[k], raw[k])
        w = exp.windows("imu_acc", size=4096, step=10)
        # Windows end on every control step's last IMU row, from the first full window on.
        assert w.stop[0] == 4100 and np.all(np.diff(w.stop) == 10) and w.stop[-1] == len(raw["imu_acc"])
        assert w.data.shape == (len(w.stop), 4096, 3) and not w.data.flags.writeable
        assert np.shares_memory(w.data, exp["imu_acc"])  # a view, not a copy
        for i in (0, 1, len(w) // 2, len(w) - 1):
            np.testing.assert_array_equal(w.data[i], raw["imu_acc"][w.stop[i] - 4096 : w.stop[i]])
        # A window's time is its last row's: the joint row it arrived with.
        np.testing.assert_allclose(w.time_s, (w.stop // K - 1) * 1e-3, atol=1e-12)
        np.testing.assert_allclose(exp.time_s("imu_acc")[w.stop - 1], exp.time_s("joint_pos")[w.stop // K - 1])
        jw = exp.windows("joint_torque", size=100, step=1)
        np.testing.assert_array_equal(jw.data[5], raw["joint_torque"][5:105])
        batches = list(ds.windows(ds.select(material="foam"), stream="contact_force_n", size=4096, step=10))
        assert [b.info.name for b in batches] == ["foam_0", "foam_1"]
        np.testing.assert_array_equal(batches[1].data[-1], raw["contact_force_n"][-4096:])


def test_aligned_holds_each_joint_row_over_its_imu_block(dataset_path: Path) -> None:
    with ImpactDataset(dataset_path) as ds:
        exp = ds.load("metal_2")
        a = exp.aligned(["imu_acc", "joint_torque"])
        assert set(a) == {"time_s", "imu_acc", "joint_torque"}
        n = len(exp["imu_acc"])
        assert all(len(v) == n for v in a.values())
        rows = np.arange(n)
        np.testing.assert_array_equal(a["joint_torque"][:, 0], exp["joint_torque"][rows // K, 0])
        # IMU row 10 k + 9 is at the joint row k's time; the block covers the millisecond before it.
        np.testing.assert_allclose(a["time_s"][9::10], exp.time_s("joint_pos"), atol=1e-12)
        assert a["time_s"][0] == pytest.approx(-0.9e-3)
        streamed = dict(ds.aligned(ds.select(direction_deg=45), streams=["joint_pos"]))
        assert [i.name for i in streamed] == ["foam_1", "metal_2"]
        np.testing.assert_array_equal(streamed[exp.info]["joint_pos"], np.repeat(exp["joint_pos"], K, axis=0))


def test_sliding_windows_edges() -> None:
    w, stop = sliding_windows(np.arange(5.0), size=8, step=2)
    assert w.shape == (0, 8) and stop.size == 0
    w, stop = sliding_windows(np.arange(10.0), size=4, step=4)
    assert stop.tolist() == [4, 8] and w[1].tolist() == [4.0, 5.0, 6.0, 7.0]
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="size must be an integer >= 1"):
            sliding_windows(np.arange(10.0), size=bad, step=1)


def test_reader_refuses_what_is_not_a_dataset(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no such dataset file"):
        ImpactDataset(tmp_path / "missing.h5")
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all" * 100)
    with pytest.raises(DatasetError, match="cannot be read as HDF5"):
        ImpactDataset(junk)
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = np.arange(3)
    with pytest.raises(DatasetError, match="not an impactgym dataset"):
        ImpactDataset(foreign)


def test_records_are_checked_and_never_written_twice(dataset_path: Path) -> None:
    good = _record(5, "foam")
    streams = dict(good.streams)
    streams["imu_acc"] = streams["imu_acc"][:-1]
    with pytest.raises(ValueError, match=r"imu_acc \(6009, 3\) \(want \(6010, 3\)\)"):
        ExperimentRecord(name="bad", streams=streams, attrs={})
    with pytest.raises(ValueError, match="missing"):
        ExperimentRecord(name="bad", streams={"imu_acc": streams["imu_acc"]}, attrs={})
    with pytest.raises(ValueError, match="name"):
        ExperimentRecord(name="a/b", streams=good.streams, attrs={})
    with h5py.File(dataset_path, "r+") as f, pytest.raises(DatasetError, match="already written"):
        write_experiment(f, _record(0, "foam"))
    with pytest.raises(FileExistsError):
        create_dataset_file(dataset_path, settings={}, fingerprint="g", envs_version="0", n_experiments=1)


def test_streams_are_stored_compressed_and_chunked(dataset_path: Path) -> None:
    with h5py.File(dataset_path, "r") as f:
        g = f["experiments/foam_0"]
        for k in datasets.STREAMS:
            assert g[k].dtype == np.float32 and g[k].compression == "gzip" and g[k].chunks is not None
        assert bool(g.attrs["complete"])
        assert f.attrs["imu_rate_hz"] == 10_000.0 and f.attrs["joint_rate_hz"] == 1_000.0


def test_doctests() -> None:
    result = doctest.testmod(envs.datasets.reader)
    assert result.attempted > 0 and result.failed == 0


def test_no_contact_onset_is_inf_as_in_the_env_though_the_file_stores_nan(dataset_path: Path) -> None:
    with h5py.File(dataset_path, "r") as f:
        assert math.isnan(f["experiments/none_3"].attrs["onset_time_s"])  # format version 1, unchanged
    with ImpactDataset(dataset_path) as ds:
        free = ds.info("none_3")
        assert free.onset_time_s == math.inf and not free.collision and free.label == "no_collision"
        assert ds.info("foam_0").onset_time_s == 0.4


def test_reprs_show_the_scenario_and_shapes_not_the_arrays(dataset_path: Path) -> None:
    with ImpactDataset(dataset_path) as ds:
        exp = ds.load("metal_2")
        text = repr(exp)
        assert text.startswith("Experiment('metal_2': panda, metal at C2, 45 deg, 0.1 m/s, repetition 0, seed 1002;")
        assert "imu_acc (6010, 3)" in text and "joint_torque (601, 7)" in text and len(text) < 400
        assert "scenario_json" not in repr(exp.info) and "seed=1002" in repr(exp.info)
        w = exp.windows("imu_acc", size=4096, step=10)
        assert repr(w) == f"Windows('metal_2', 'imu_acc', data {w.data.shape} float32)"


def test_grid_task_and_reader_info_share_one_definition_of_the_experiment_key() -> None:
    key = [f.name for f in dataclasses.fields(envs.datasets.ExperimentKey)]
    assert key == ["name", "index", "robot", "material", "location", "direction_deg", "speed_mps", "repetition", "seed"]
    for cls in (envs.datasets.ExperimentTask, envs.datasets.ExperimentInfo):
        assert issubclass(cls, envs.datasets.ExperimentKey)
        assert [f.name for f in dataclasses.fields(cls)][: len(key)] == key


def test_detection_reexports_the_reader_and_neither_loads_pybullet() -> None:
    assert datasets.ImpactDataset is envs.datasets.ImpactDataset
    assert datasets.ExperimentInfo is envs.datasets.ExperimentInfo
    code = "import sys, detection.datasets, envs.datasets; print('pybullet' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"

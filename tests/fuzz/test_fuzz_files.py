"""Fuzzed dataset and model files: truncated, foreign, with wrong attributes or another format version,
pickled payloads, another architecture.

Opening and reading one either works or raises the reader's own error (``DatasetError``,
``ModelError``, ``BPNetworkError``) naming the file; nothing else escapes, nothing crashes or hangs.
"""

from __future__ import annotations

import json
import math
import pickle
import shutil
import zipfile
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from test_fuzz_detectors import random_modal_models, random_network

from detection import BPNetwork, BPNetworkError, DatasetError, ImpactDataset, ModalModels, ModelError, load_model
from detection.modal_detector import DETECTION_CLASSES
from envs.datasets.format import FORMAT_VERSION, STREAMS, ExperimentRecord, create_dataset_file, write_experiment


def h5_text(*, max_size: int) -> st.SearchStrategy[str]:
    """Texts an HDF5 attribute can hold (its variable-length strings cannot hold NUL)."""
    return st.text(st.characters(exclude_characters="\x00"), max_size=max_size)


K, DOF, STEPS = 10, 7, 40
MODEL = Path(__file__).resolve().parents[2] / "detection" / "weights" / "spectrum_panda.pt"


# ------------------------------------------------------------------------------------------- datasets
def _record(index: int, material: str) -> ExperimentRecord:
    t = STEPS + 1
    rng = np.random.default_rng(index)
    imu = lambda: rng.normal(size=(K * t, 3)).astype(np.float32)
    joint = lambda n=DOF: rng.normal(size=(t, n)).astype(np.float32)
    streams = {
        "imu_acc": imu(),
        "imu_gyro": imu(),
        "contact_force_n": np.zeros(K * t, np.float32),
        "joint_pos": joint(),
        "joint_vel": joint(),
        "joint_torque": joint(),
        "ee_pos": joint(3),
        "ee_vel": joint(3),
    }
    attrs = {
        "index": index,
        "robot": "panda",
        "material": material,
        "location": "C2",
        "direction_deg": 90.0,
        "speed_mps": 0.1,
        "repetition": 0,
        "seed": index,
        "scenario": json.dumps({"material": material}),
        "specimen": "null",
        "onset_time_s": math.nan if material == "none" else 0.02,
        "peak_force_n": 0.0,
        "iso_limit_n": math.nan,
        "n_steps": STEPS,
        "envs_version": "0.0.test",
    }
    return ExperimentRecord(name=f"{material}_{index}", streams=streams, attrs=attrs)


@pytest.fixture(scope="module")
def good_dataset(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("ds") / "good.h5"
    create_dataset_file(path, settings={"grid": "fuzz"}, fingerprint="f", envs_version="0.0.test", n_experiments=2)
    with h5py.File(path, "r+") as f:
        write_experiment(f, _record(0, "metal"))
        write_experiment(f, _record(1, "none"))
    return path


def _read_all(path: Path) -> None:
    """Open ``path`` and read everything a user would; only DatasetError may come out."""
    with ImpactDataset(path) as ds:
        for info in ds.infos:
            exp = ds.load(info)
            for name in STREAMS:
                assert exp[name].dtype.kind == "f", name
            exp.aligned()
            w = exp.windows("imu_acc", size=64, step=10)
            assert w.data.shape[1:] == (64, 3)


def _expect_dataset_error_or_fine(path: Path) -> None:
    try:
        _read_all(path)
    except DatasetError as exc:
        assert str(path) in str(exc) or path.name in str(exc), str(exc)


def test_the_good_file_reads(good_dataset):
    _read_all(good_dataset)


@given(fraction=st.floats(0.0, 0.999))
def test_a_truncated_dataset_is_a_dataset_error(good_dataset, tmp_path, fraction):
    data = good_dataset.read_bytes()
    path = tmp_path / "cut.h5"
    path.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(DatasetError, match=r"cut\.h5"):
        _read_all(path)


@given(data=st.binary(max_size=2048))
def test_random_bytes_are_a_dataset_error(tmp_path, data):
    path = tmp_path / "junk.h5"
    path.write_bytes(data)
    with pytest.raises(DatasetError, match=r"junk\.h5"):
        _read_all(path)


@given(
    attrs=st.dictionaries(
        st.sampled_from(["format", "format_version", "title", "settings", "complete"]),
        st.one_of(st.integers(-5, 5), h5_text(max_size=12), st.floats(allow_nan=True)),
        max_size=4,
    ),
    groups=st.lists(st.sampled_from(["experiments", "data", "_incomplete", "x"]), max_size=3, unique=True),
)
def test_a_foreign_hdf5_file_is_a_dataset_error(tmp_path, attrs, groups):
    path = tmp_path / "foreign.h5"
    with h5py.File(path, "w") as f:
        for k, v in attrs.items():
            f.attrs[k] = v
        for g in groups:
            f.create_group(g).create_dataset("imu_acc", data=np.zeros((3, 3)))
    with pytest.raises(DatasetError, match=r"foreign\.h5"):
        _read_all(path)


@given(version=st.one_of(st.integers(-(2**31), 2**31 - 1), h5_text(max_size=6), st.floats(allow_nan=True)))
def test_another_format_version_is_a_dataset_error_naming_it(good_dataset, tmp_path, version):
    if isinstance(version, int) and version == FORMAT_VERSION:
        return
    path = tmp_path / "version.h5"
    shutil.copy(good_dataset, path)
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = version
    with pytest.raises(DatasetError, match="version"):
        _read_all(path)


ATTR_VALUES = st.one_of(
    st.none(),  # delete it
    st.integers(-(2**40), 2**40),
    st.floats(allow_nan=True, allow_infinity=True),
    h5_text(max_size=10),
    st.just(np.zeros(3)),
)
ROOT_ATTRS = ("settings", "imu_rate_hz", "joint_rate_hz", "imu_t0_s", "joint_t0_s", "fingerprint", "complete")
EXP_ATTRS = ("index", "robot", "material", "direction_deg", "speed_mps", "seed", "onset_time_s", "n_steps", "scenario")


@given(
    where=st.sampled_from(["root", "experiment"]),
    name=st.sampled_from(ROOT_ATTRS + EXP_ATTRS),
    value=ATTR_VALUES,
)
def test_a_wrong_attribute_is_read_or_a_dataset_error(good_dataset, tmp_path, where, name, value):
    path = tmp_path / "attr.h5"
    shutil.copy(good_dataset, path)
    with h5py.File(path, "r+") as f:
        obj = f if where == "root" else f["experiments"]["metal_0"]
        if value is None:
            if name in obj.attrs:
                del obj.attrs[name]
        else:
            obj.attrs[name] = value
    _expect_dataset_error_or_fine(path)


@given(
    stream=st.sampled_from(STREAMS),
    change=st.sampled_from(["delete", "short", "wide", "1d", "string", "int"]),
)
def test_a_damaged_stream_is_read_or_a_dataset_error(good_dataset, tmp_path, stream, change):
    path = tmp_path / "stream.h5"
    shutil.copy(good_dataset, path)
    with h5py.File(path, "r+") as f:
        g = f["experiments"]["metal_0"]
        old = g[stream][()]
        del g[stream]
        data = {
            "delete": None,
            "short": old[: len(old) // 2],
            "wide": np.zeros((len(old), 5), np.float32),
            "1d": np.zeros(len(old), np.float32) if old.ndim == 2 else np.zeros((len(old), 2), np.float32),
            "string": np.array([b"x"] * 4),
            "int": old.astype(np.int32),
        }[change]
        if data is not None:
            g.create_dataset(stream, data=data)
    _expect_dataset_error_or_fine(path)


# --------------------------------------------------------------------------------------------- models
def _expect_model_error(path: Path) -> None:
    with pytest.raises(ModelError, match=path.name):
        load_model(path)


@given(fraction=st.floats(0.0, 0.999))
def test_a_truncated_spectrum_model_is_a_model_error(tmp_path, fraction):
    data = MODEL.read_bytes()
    path = tmp_path / "cut.pt"
    path.write_bytes(data[: int(len(data) * fraction)])
    _expect_model_error(path)


class _Payload:
    """An object a weights-only load must refuse to build (it would run code with a full unpickler)."""

    def __reduce__(self):
        return (print, ("unpickled!",))


@pytest.mark.parametrize("how", ["torch_save", "pickle_dump"])
def test_a_pickled_payload_is_refused_without_running_it(tmp_path, capsys, how):
    path = tmp_path / "payload.pt"
    payload = {"format": "impactgym-spectrum-model", "x": _Payload()}
    if how == "torch_save":
        torch.save(payload, path)
    else:
        path.write_bytes(pickle.dumps(payload))
    _expect_model_error(path)
    assert "unpickled!" not in capsys.readouterr().out


@given(
    change=st.sampled_from(["format", "format_version", "hidden", "classes", "settings", "state", "drop_state_key"]),
    value=st.one_of(st.integers(-3, 1000), h5_text(max_size=8), st.lists(h5_text(max_size=3), max_size=3)),
)
def test_a_model_with_other_contents_is_a_model_error(tmp_path, change, value):
    payload = torch.load(MODEL, weights_only=True)
    if change == "drop_state_key":
        payload["state"].pop(sorted(payload["state"])[0])
    elif change == "state":
        payload["state"] = {k: torch.zeros(3) for k in payload["state"]}
    else:
        payload[change] = value
    path = tmp_path / "other.pt"
    torch.save(payload, path)
    try:
        load_model(path)
    except ModelError as exc:
        assert "other.pt" in str(exc)
    else:  # only a value equal to the original can load
        assert change in ("hidden", "classes", "format", "format_version", "settings")


def test_a_model_of_another_architecture_is_a_model_error(tmp_path):
    payload = torch.load(MODEL, weights_only=True)
    payload["hidden"] = int(payload["hidden"]) + 7  # the state's shapes no longer fit
    path = tmp_path / "wider.pt"
    torch.save(payload, path)
    with pytest.raises(ModelError, match="inconsistent"):
        load_model(path)


# ------------------------------------------------------------------------------ BP networks (npz)
@pytest.fixture(scope="module")
def bp_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bp")
    net = random_network("27-4-1", DETECTION_CLASSES, np.random.default_rng(0))
    models = random_modal_models()
    return net.save(d / "net.npz"), models.save(d / "models.npz")


def _load_bp(kind: str, path: Path, **kwargs):
    return BPNetwork.load(path, **kwargs) if kind == "net" else ModalModels.load(path, **kwargs)


@given(kind=st.sampled_from(["net", "models"]), fraction=st.floats(0.0, 0.999))
def test_a_truncated_network_file_is_a_bp_network_error(bp_files, tmp_path, kind, fraction):
    src = bp_files[0] if kind == "net" else bp_files[1]
    data = src.read_bytes()
    path = tmp_path / "cut.npz"
    path.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(BPNetworkError, match=r"cut\.npz"):
        _load_bp(kind, path)


@pytest.mark.parametrize("kind", ["net", "models"])
def test_a_pickled_npz_is_refused(tmp_path, capsys, kind):
    path = tmp_path / "pickled.npz"
    with path.open("wb") as fh:
        np.savez(fh, header=np.array(json.dumps({"format": "x"})), w0=np.array([_Payload()], dtype=object))
    with pytest.raises(BPNetworkError, match=r"pickled\.npz"):
        _load_bp(kind, path)
    assert "unpickled!" not in capsys.readouterr().out


@given(
    kind=st.sampled_from(["net", "models"]),
    key=st.sampled_from(["format", "version", "architecture", "classes", "networks", "settings"]),
    value=st.one_of(st.none(), st.integers(-3, 99), h5_text(max_size=10), st.lists(st.integers(0, 5), max_size=3)),
    drop_array=st.booleans(),
)
def test_a_network_file_with_other_contents_is_a_bp_network_error(bp_files, tmp_path, kind, key, value, drop_array):
    src = bp_files[0] if kind == "net" else bp_files[1]
    with np.load(src, allow_pickle=False) as data:
        header = json.loads(str(data["header"]))
        arrays = {k: data[k] for k in data.files if k != "header"}
    if value is None:
        header.pop(key, None)
    else:
        header[key] = value
    if drop_array:
        arrays.pop(sorted(arrays)[0])
    path = tmp_path / "other.npz"
    with path.open("wb") as fh:
        np.savez(fh, header=np.array(json.dumps(header)), **arrays)
    try:
        _load_bp(kind, path)
    except BPNetworkError as exc:
        assert "other.npz" in str(exc), str(exc)


@pytest.mark.parametrize("kind", ["net", "models"])
def test_a_network_of_another_architecture_is_refused_naming_both(bp_files, kind):
    path = bp_files[0] if kind == "net" else bp_files[1]
    want = "27-6-1"
    with pytest.raises(BPNetworkError, match=r"27-4-1.*27-6-1|27-6-1.*27-4-1"):
        if kind == "net":
            BPNetwork.load(path, architecture=want)
        else:
            ModalModels.load(path, architectures={"detection": want})


def test_an_npz_that_is_a_zip_of_other_things_is_refused(tmp_path):
    path = tmp_path / "other.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("readme.txt", "not an array")
    with pytest.raises(BPNetworkError, match=r"other\.npz"):
        BPNetwork.load(path)

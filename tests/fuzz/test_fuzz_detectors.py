"""Fuzzed observations for every detector in ``detection``: empty blocks, wrong shapes, NaN and inf
samples, strings, missing keys, a missing or non-finite ``info["time_s"]``.

Each ``update`` answers None or a :class:`Detection`, or raises a ``ValueError`` that names the
observation key (or ``time_s``) it refused; after a refusal, ``reset()`` makes the detector work on
good observations again.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from detection import (
    FUZZY_OBS_KEYS,
    ARDetector,
    Detection,
    FuzzyDetector,
    ModalDetector,
    ModalModels,
    ModalSettings,
    MomentumObserver,
    SpectrumDetector,
    TakagiSugeno,
    default_detector,
)
from detection.bpnet import Architecture, BPNetwork
from detection.modal_detector import DETECTION_CLASSES, DIRECTIONS, ISOLATION_CLASSES

K = 10  # IMU samples per step of the Panda envs


def random_network(arch: str, classes, rng: np.random.Generator) -> BPNetwork:
    """A BP network of ``arch`` with random weights (its outputs do not matter here)."""
    sizes = Architecture.parse(arch).sizes
    return BPNetwork(
        architecture=arch,
        weights=tuple(rng.normal(size=(b, a)) for a, b in itertools.pairwise(sizes)),
        biases=tuple(rng.normal(size=(n,)) for n in sizes[1:]),
        x_min=np.zeros(sizes[0]),
        x_max=np.ones(sizes[0]),
        y_min=-np.ones(sizes[-1]),
        y_max=np.ones(sizes[-1]),
        classes=tuple(classes),
    )


def random_modal_models(seed: int = 0) -> ModalModels:
    rng = np.random.default_rng(seed)
    return ModalModels(
        settings=ModalSettings(),
        detection=random_network("27-4-1", DETECTION_CLASSES, rng),
        isolation=random_network("27-4-1", ISOLATION_CLASSES, rng),
        direction=random_network("33-5-2", DIRECTIONS, rng),
    )


def _panda_obs(rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {
        "imu_acc": (rng.normal(0.0, 0.05, (K, 3)) + [0.0, 0.0, 9.81]).astype(np.float32),
        "imu_gyro": rng.normal(0.0, 0.01, (K, 3)).astype(np.float32),
        "joint_pos": np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8], np.float32),
        "joint_vel": np.zeros(7, np.float32),
        "joint_torque": rng.normal(0.0, 0.1, 7).astype(np.float32),
        "joint_pos_cmd": np.zeros(7, np.float32),
        "joint_vel_cmd": np.zeros(7, np.float32),
    }


def _modal_obs(rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {"acc_j2": rng.normal(size=32), "acc_ee": rng.normal(size=(32, 3)), "joint_pos": np.zeros(6)}


def _ar() -> ARDetector:
    rng = np.random.default_rng(1)
    q = np.sin(np.arange(4000) * 0.01)
    return ARDetector.train(q, 2.0 * q + 0.01 * rng.normal(size=4000), joint=2, na=2, pa=1)


def _fuzzy() -> FuzzyDetector:
    x = np.random.default_rng(2).normal(size=(200, 3))
    return FuzzyDetector(TakagiSugeno(epochs=0).fit(x, x.sum(axis=1)), threshold_nm=1.0)


# name -> (factory, the keys it reads, a good observation)
DETECTORS = {
    "spectrum": (lambda: SpectrumDetector.pretrained(), ("imu_acc", "joint_pos"), _panda_obs),
    "observer": (lambda: MomentumObserver("panda"), ("joint_pos", "joint_vel", "joint_torque"), _panda_obs),
    "contact": (
        lambda: default_detector("panda"),
        ("imu_acc", "joint_pos", "joint_vel", "joint_torque"),
        _panda_obs,
    ),
    "modal": (lambda: ModalDetector(random_modal_models()), ("acc_j2", "acc_ee", "joint_pos"), _modal_obs),
    "arx": (_ar, ("joint_pos", "joint_torque"), _panda_obs),
    "fuzzy": (_fuzzy, FUZZY_OBS_KEYS, _panda_obs),
}

MUTATIONS = ("missing", "empty", "wrong_shape", "nan", "inf", "string", "scalar", "huge", "int")


def _mutate(value: np.ndarray, how: str) -> object:
    a = np.asarray(value)
    if how == "empty":
        return np.zeros((0, *a.shape[1:]), a.dtype)
    if how == "wrong_shape":
        return np.zeros((*a.shape[:-1], a.shape[-1] + 1), a.dtype) if a.ndim else np.zeros(2)
    if how == "nan":
        b = a.astype(np.float64).copy()
        b.flat[0] = np.nan
        return b
    if how == "inf":
        return np.full(a.shape, np.inf)
    if how == "string":
        return "not an array"
    if how == "scalar":
        return 1.0
    if how == "huge":
        return np.full(a.shape, 1e30, np.float64)
    return a.astype(np.int64)  # "int": integer samples are samples too


@pytest.fixture(scope="module", params=sorted(DETECTORS))
def detector(request):
    factory, keys, good = DETECTORS[request.param]
    return request.param, factory(), keys, good


def _check_refusal(exc: ValueError, names: list[str]) -> None:
    text = str(exc)
    assert text and any(n in text for n in names), f"{type(exc).__name__}: {text[:300]} (mutated: {names})"


@given(
    mutations=st.dictionaries(st.integers(0, 3), st.sampled_from(MUTATIONS), min_size=1, max_size=2),
    step=st.integers(0, 8),
    time_kind=st.sampled_from(["ok", "ok", "ok", "missing", "nan", "string"]),
    seed=st.integers(0, 1000),
)
def test_a_bad_observation_is_refused_by_name_or_handled(detector, mutations, step, time_kind, seed):
    _, det, keys, good = detector
    rng = np.random.default_rng(seed)
    det.reset()
    t = 0.0
    for _ in range(step):  # some history first: the bad block may come mid-stream
        t += 1e-3
        det.update(good(rng), {"time_s": t})
    obs = good(rng)
    mutated = []
    for i, how in mutations.items():
        key = keys[i % len(keys)]
        if key in mutated:  # one change per key
            continue
        mutated.append(key)
        if how == "missing":
            obs.pop(key, None)
        elif key in obs:
            obs[key] = _mutate(obs[key], how)
    info = {"ok": {"time_s": t + 1e-3}, "missing": {}, "nan": {"time_s": float("nan")}, "string": {"time_s": "0.1"}}
    info = info[time_kind]
    try:
        result = det.update(obs, info)
    except ValueError as exc:
        _check_refusal(exc, [*mutated, "time_s"])
    else:
        assert result is None or isinstance(result, Detection)
    det.reset()  # a refusal leaves nothing behind that a reset does not clear
    for k in range(3):
        result = det.update(good(rng), {"time_s": (k + 1) * 1e-3})
        assert result is None or isinstance(result, Detection)


@given(seed=st.integers(0, 1000))
def test_time_going_back_is_refused_or_handled(detector, seed):
    _, det, _, good = detector
    rng = np.random.default_rng(seed)
    det.reset()
    det.update(good(rng), {"time_s": 0.010})
    try:
        result = det.update(good(rng), {"time_s": 0.005})
    except ValueError as exc:
        _check_refusal(exc, ["time_s"])
    else:
        assert result is None or isinstance(result, Detection)


def _one_bad_step(name: str, obs_change: dict, info: dict):
    factory, _, good = DETECTORS[name]
    det = factory()
    obs = good(np.random.default_rng(0))
    for key, value in obs_change.items():
        if value is None:
            del obs[key]
        else:
            obs[key] = value
    det.update(obs, info)


@pytest.mark.parametrize(
    "name",
    [
        "observer",
        "modal",
        "contact",
        "arx",
        "fuzzy",
    ],
)
def test_a_missing_key_or_time_is_a_value_error_naming_it(name):
    key = DETECTORS[name][1][0]
    with pytest.raises(ValueError, match=key):
        _one_bad_step(name, {key: None}, {"time_s": 0.001})
    if name != "modal":  # the modal detector falls back to its own sample count for the time
        with pytest.raises(ValueError, match="time_s"):
            _one_bad_step(name, {}, {})


@pytest.mark.parametrize(
    "name",
    [
        "observer",
        "modal",
        "spectrum",
        "contact",
        "arx",
        "fuzzy",
    ],
)
def test_a_string_block_is_a_value_error_naming_the_key(name):
    keys = DETECTORS[name][1]
    key = "imu_acc" if "imu_acc" in keys else keys[0]
    try:
        _one_bad_step(name, {key: "not an array"}, {"time_s": 0.001})
    except ValueError as exc:
        assert key in str(exc), str(exc)
    else:
        pytest.fail("a string block was accepted")

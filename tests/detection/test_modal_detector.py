"""ModalDetector: Fig. 7 on a stream of accelerometer blocks, in DetectionWrapper on a stub env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from detection.base import COLLISION, Detection
from detection.bpnet import BPNetworkError, LMSettings
from detection.modal import DIRECTIONS, ISOLATION_CLASSES, ModalSettings, estimate_modes, window_spectra
from detection.modal_detector import ModalDetector, ModalModels, train_modal_models
from detection.wrapper import DetectionWrapper

S = ModalSettings()
RATE = S.sample_rate_hz
MODES_HZ = np.array([140.0, 330.0, 560.0, 840.0, 1210.0])
K = 16  # samples per env step: 5 ms steps at 3.2 kHz
DOF = 6


def impact(part: int, direction: int, n: int, rng: np.random.Generator, gain: float = 1.0) -> np.ndarray:
    """``(n, 4)`` channels of one synthetic impact from sample 0: damped modes whose share per sensor
    carries the part (the nearer sensor sees more of the high modes) and whose share per end-effector
    axis carries the direction."""
    t = np.arange(n) / RATE
    shape = np.linspace(1.0, 0.2, 5) if part == 0 else np.linspace(0.2, 1.0, 5)  # over the modes
    near_j2 = 1.0 if part == 0 else 0.15
    axes = np.full(3, 0.25)
    axes[direction] = 1.0
    amps = np.vstack((near_j2 * shape, np.outer(axes, shape[::-1] if part == 0 else shape)))  # (4, 5)
    amps *= gain * rng.uniform(0.8, 1.2, amps.shape)
    modes = np.exp(-t / 0.05)[:, None] * np.sin(2 * np.pi * MODES_HZ * t[:, None] + rng.uniform(0, 6, 5))
    return modes @ amps.T


def quiet(n: int, rng: np.random.Generator) -> np.ndarray:
    """Sensor noise plus the arm's own low-frequency motion (below f0, Fig. 4)."""
    t = np.arange(n) / RATE
    return 0.002 * rng.normal(size=(n, 4)) + 0.05 * np.sin(2 * np.pi * 3.0 * t + rng.uniform(0, 6))[:, None]


def training_windows(n_each: int, seed: int):
    """One 320-sample window per sample: collisions (part, direction) and collision-free windows."""
    rng = np.random.default_rng(seed)
    records, labels = [], []
    for i in range(n_each * 3):
        x = quiet(S.window_samples, rng)
        if i % 3:  # two thirds collisions
            part, direction = int(rng.integers(0, 2)), int(rng.integers(0, 3))
            start = int(rng.integers(0, 120))
            x[start:] += impact(part, direction, S.window_samples - start, rng, gain=rng.uniform(0.5, 2.0))
            labels.append((1, part, direction))
        else:
            labels.append((0, -1, -1))
        records.append(x)
    signal = np.concatenate(records)
    stops = np.arange(1, len(records) + 1) * S.window_samples
    f, a, _ = window_spectra(signal, S, stops=stops)
    return estimate_modes(a, f, S), np.array(labels)


ARCHS = {"detection": "27-4-1", "isolation": "27-4-1", "direction": "33-5-2"}


def train(est, lab, **kwargs):
    return train_modal_models(
        np.zeros(DOF),
        est,
        collision=lab[:, 0] == 1,
        part=lab[:, 1],
        direction=lab[:, 2],
        settings=S,
        lm=LMSettings(seed=0, restarts=2),
        **kwargs,
    )


@pytest.fixture(scope="module")
def models() -> ModalModels:
    est, lab = training_windows(50, seed=0)
    models, reports = train(est, lab, architectures=ARCHS)
    assert set(reports) == {"detection", "isolation", "direction"}
    return models


def test_training_follows_the_architectures_and_can_leave_out_bp3(models):
    assert [models.detection.architecture, models.isolation.architecture, models.direction.architecture] == [
        "27-4-1",
        "27-4-1",
        "33-5-2",
    ]
    est, lab = training_windows(8, seed=6)
    no_bp3, reports = train(est, lab, architectures={"detection": "27-3-1", "isolation": "27-3-1", "direction": None})
    assert no_bp3.direction is None and "direction" not in reports
    assert (no_bp3.classify(np.zeros(DOF), est)["direction"] == -1).all()
    with pytest.raises(ValueError, match="unknown tasks \\['speed'\\]"):
        train(est, lab, architectures={"speed": "1-1"})
    with pytest.raises(ValueError, match=r"a 26-3-1 network takes 26 features; x has shape \(\d+, 27\)"):
        train(est, lab, architectures={"detection": "27-3-1", "isolation": "26-3-1"})


def test_the_batch_procedure_classifies_unseen_windows(models):
    est, lab = training_windows(20, seed=1)
    out = models.classify(np.zeros(DOF), est)
    assert (out["collision"] == (lab[:, 0] == 1)).mean() >= 0.95
    hit = out["collision"] & (lab[:, 0] == 1)
    assert (out["part"][hit] == lab[hit, 1]).mean() >= 0.9
    run = hit & (out["part"] == 1) & (lab[:, 1] == 1)
    assert run.sum() >= 10 and (out["direction"][run] == lab[run, 2]).mean() >= 0.8
    assert (out["direction"][out["part"] == 0] == -1).all()  # link 3 has no triaxial sensor beside it
    assert (out["part"][~out["collision"]] == -1).all()


class StubArm(gym.Env):
    """No physics: accelerometer blocks of a scripted stream, one impact at ``onset_s``."""

    def __init__(self, *, part: int, direction: int, onset_s: float = 0.4, steps: int = 200) -> None:
        self.observation_space = gym.spaces.Dict(
            {
                "acc_j2": gym.spaces.Box(-np.inf, np.inf, (K,), np.float64),
                "acc_ee": gym.spaces.Box(-np.inf, np.inf, (K, 3), np.float64),
                "joint_pos": gym.spaces.Box(-np.pi, np.pi, (DOF,), np.float64),
            }
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.accelerometer_rate_hz = RATE
        self.part, self.direction, self.onset_s, self.steps = part, direction, onset_s, steps

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        n = (self.steps + 1) * K
        stream = quiet(n, self.np_random)
        at = int(self.onset_s * RATE)
        stream[at:] += impact(self.part, self.direction, n - at, self.np_random, gain=1.5)
        self._stream, self._i = stream, 0
        return self._obs(), {"time_s": 0.0}

    def _obs(self):
        block = self._stream[self._i * K : (self._i + 1) * K]
        return {"acc_j2": block[:, 0].copy(), "acc_ee": block[:, 1:].copy(), "joint_pos": np.zeros(DOF)}

    def step(self, action):
        self._i += 1
        return self._obs(), 0.0, False, self._i >= self.steps, {"time_s": self._i * K / RATE}


@pytest.mark.parametrize(("part", "direction"), [(1, 0), (1, 2), (0, 1)])
def test_the_detector_in_the_wrapper_finds_the_impact_its_part_and_direction(models, part, direction):
    env = DetectionWrapper(StubArm(part=part, direction=direction), ModalDetector(models))
    with env:
        _, info = env.reset(seed=3)
        found: list[Detection] = []
        done = False
        while not done:
            _, _, term, trunc, info = env.step(np.zeros(1, dtype=np.float32))
            done = term or trunc
            if info["detection"] is not None:
                found.append(info["detection"])
    assert found, "no detection"
    first = found[0]
    onset = 0.4
    assert onset < first.time_s <= onset + 0.1 + 1e-9  # within the first two 0.05 s cycles of the impact
    assert first.label == COLLISION and 0.5 <= first.confidence <= 1.0
    assert first.link == ISOLATION_CLASSES[part]
    assert first.direction == (DIRECTIONS[direction] if part == 1 else None)
    assert all(d.time_s > onset for d in found)
    assert found[-1].time_s < onset + 0.5  # the modes decay (tau 50 ms): the detections end


def test_streaming_computes_the_batch_windows_whatever_the_block_sizes(models):
    rng = np.random.default_rng(5)
    x = quiet(2400, rng)
    x[900:] += impact(1, 1, 1500, rng)
    f, a, _ = window_spectra(x, S)
    batch = estimate_modes(a, f, S)
    det = ModalDetector(models)
    got, at = [], 0
    while at < len(x):
        k = int(rng.integers(1, 400))
        block = x[at : at + k]
        det.update({"acc_j2": block[:, 0], "acc_ee": block[:, 1:].reshape(-1), "joint_pos": np.zeros(DOF)}, {})
        at += len(block)
        if det.last_estimate is not None:
            got.append(det.last_estimate.modal)
            det.last_estimate = None
    assert det.samples_seen == len(x)
    assert np.allclose(np.concatenate(got), batch.modal, rtol=1e-10, atol=1e-12)


def test_no_output_before_the_first_window_and_reset_forgets(models):
    det = ModalDetector(models)
    block = {"acc_j2": np.ones(100), "acc_ee": np.ones((100, 3)), "joint_pos": np.zeros(DOF)}
    assert det.update(block, {}) is None and det.last_estimate is None
    det.update(block, {})
    det.update(block, {})
    assert det.last_estimate is None  # 300 samples: no whole window yet
    det.update(block, {})
    assert det.last_estimate.modal.shape == (1, 4, 5)  # 400 samples: one window, ending at 320
    det.reset()
    assert det.samples_seen == 0 and det.last_estimate is None


def test_the_detector_checks_observations_and_env(models):
    det = ModalDetector(models)
    with pytest.raises(ValueError, match="observation lacks 'acc_ee'"):
        det.update({"acc_j2": np.zeros(K), "joint_pos": np.zeros(DOF)}, {})
    with pytest.raises(ValueError, match="'acc_ee' must be \\(K, 3\\)"):
        det.update({"acc_j2": np.zeros(K), "acc_ee": np.zeros((K, 2)), "joint_pos": np.zeros(DOF)}, {})
    with pytest.raises(ValueError, match="observation lacks 'joint_pos'"):
        det.update({"acc_j2": np.zeros(K), "acc_ee": np.zeros((K, 3))}, {})
    env = StubArm(part=1, direction=0)
    env.accelerometer_rate_hz = 10_000.0
    with pytest.raises(ValueError, match="trained at 3200 Hz; this env's accelerometers run at 10000 Hz"):
        DetectionWrapper(env, det)
    env = StubArm(part=1, direction=0)
    del env.observation_space.spaces["acc_j2"]
    with pytest.raises(ValueError, match="the env's observations lack 'acc_j2'"):
        DetectionWrapper(env, det)
    with pytest.raises(ValueError, match="joint_pos_key must be a non-empty string"):
        ModalDetector(models, joint_pos_key="")


def test_models_save_load_and_refuse_other_architectures(models, tmp_path):
    path = models.save(tmp_path / "modal.npz")
    again = ModalModels.load(path, architectures={"detection": "27-4-1", "direction": "33-5-2"})
    assert again.settings == models.settings and again.direction is not None
    est, _ = training_windows(3, seed=2)
    a, b = models.classify(np.zeros(DOF), est), again.classify(np.zeros(DOF), est)
    assert all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)
    with pytest.raises(BPNetworkError, match="holds a 27-4-1 network; expected 27-6-4-1"):
        ModalModels.load(path, architectures={"detection": "27-6-4-1"})
    with pytest.raises(BPNetworkError, match="the detection network 27-4-1 takes 27 inputs; the detection features"):
        ModalModels(settings=ModalSettings(n_modes=4), detection=models.detection, isolation=models.isolation)
    with pytest.raises(BPNetworkError, match="the isolation network's classes"):
        ModalModels(settings=S, detection=models.detection, isolation=models.detection)

"""The streaming spectrum detector: synthetic streams with known onsets, batch equality on env data,
the class hold, input checks, env checks, and the wrapper on a stub env."""

from __future__ import annotations

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

import envs  # noqa: F401 - registers the ids
from detection import DetectionWrapper, SpectrumDetector
from detection.base import Detection
from detection.features import SpectrumSettings, amplitude_spectra
from detection.gravity import GravityCompensation, magnitude
from detection.model import CLASSES, ModelError, SpectrumModel, SpectrumNet
from envs.agents.protocol import ProtocolController

S = SpectrumSettings()
GC = GravityCompensation("panda")
Q = np.array(GC.seed_q)
LINE_BIN = 41  # 100.1 Hz
FS = S.sample_rate_hz


def _line_model(threshold: float = 0.5) -> SpectrumModel:
    """A hand-set network: "foam" (class 1) when the 100 Hz bin exceeds ``threshold`` m/s^2."""
    net = SpectrumNet(S.n_bins)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.hidden.weight[0, LINE_BIN] = 200.0  # a sharp step: "foam" once the bin exceeds about threshold
        net.hidden.bias[0] = -200.0 * threshold
        net.out.weight[1, 0] = 10.0
        net.out.bias[0] = 1.0
    return SpectrumModel(settings=S, classes=CLASSES, net=net)


def _blocks(seconds: float, onset_s: float, stop_s: float, amplitude: float = 3.0):
    """IMU blocks of a resting sensor plus, from onset to stop, a 100 Hz vibration along its x."""
    rng = np.random.default_rng(0)
    g = GC.gravity_reading(Q)
    t = np.arange(int(seconds * FS)) / FS
    acc = g + rng.normal(scale=0.03, size=(t.size, 3))
    on = (t >= onset_s) & (t < stop_s)
    # |a| of a pure x vibration is |A sin| (a line at 200 Hz): a constant offset along x keeps the
    # magnitude's line at 100 Hz.
    acc[:, 0] += amplitude
    acc[on, 0] += 0.5 * amplitude * np.sin(2 * np.pi * LINE_BIN * S.bin_hz * t[on])
    return acc.reshape(-1, 10, 3).astype(np.float32), t[9::10] + 1 / FS


def test_known_onset_is_detected_after_it_and_held_for_50_ms():
    det = SpectrumDetector(_line_model())
    blocks, times = _blocks(2.0, onset_s=0.8, stop_s=1.2)
    out = [
        det.update({"imu_acc": b, "joint_pos": Q.astype(np.float32)}, {"time_s": float(t)})
        for b, t in zip(blocks, times, strict=True)
    ]
    first = next(i for i, d in enumerate(out) if d is not None)
    assert times[first] > 0.8  # never before the onset
    # The 100 Hz line (1.5 m/s^2 in the magnitude) reads 1.5 p when a fraction p of the window holds
    # it; the network switches at 0.5 - 0.011 (10 softplus(200 (f - 0.5)) > 1).
    p = (0.5 - 0.0113) / 1.5
    assert times[first] - 0.8 == pytest.approx(p * 4096 / FS, abs=0.005)
    assert out[first].label == "foam" and 1 / 9 < out[first].confidence <= 1.0  # the argmax of 9 classes
    assert all(d is out[first] for d in out[first : first + 100])  # one object per detection phase
    last = max(i for i, d in enumerate(out) if d is not None)
    # The line leaves the window 0.41 s after the stop: "foam" ends about (1 - p) windows later,
    # plus the 50 ms hold.
    assert times[last] - 1.2 == pytest.approx((1 - p) * 4096 / FS + S.hold_s, abs=0.006)


def test_the_confidence_is_the_networks_probability_when_the_class_is_decided():
    det = SpectrumDetector(_line_model())
    blocks, times = _blocks(2.0, onset_s=0.8, stop_s=1.2)
    for b, t in zip(blocks, times, strict=True):
        d = det.update({"imu_acc": b, "joint_pos": Q}, {"time_s": float(t)})
        if d is not None:
            break
    probs = det.probabilities
    assert d.label == "foam" and int(np.argmax(probs)) == 1
    assert d.confidence == pytest.approx(probs[1], rel=1e-12) and 1 / 9 < d.confidence < 1.0


def test_hold_keeps_the_class_for_50_ms_after_the_network_drops_it():
    det = SpectrumDetector(_line_model())
    blocks, times = _blocks(2.0, onset_s=0.8, stop_s=1.2)
    outs, classes = [], []
    for b, t in zip(blocks, times, strict=True):
        outs.append(det.update({"imu_acc": b, "joint_pos": Q}, {"time_s": float(t)}))
        classes.append(det.last_class)
    net_foam = [i for i, c in enumerate(classes) if c == 1]
    held = [i for i, d in enumerate(outs) if d is not None]
    assert held[0] == net_foam[0]
    assert times[held[-1]] - times[net_foam[-1]] == pytest.approx(S.hold_s, abs=1.5e-3)


def test_no_output_while_the_window_fills():
    det = SpectrumDetector(_line_model(threshold=-1.0))  # would say "foam" on anything
    blocks, times = _blocks(0.5, onset_s=0.0, stop_s=0.5)
    outs = [
        det.update({"imu_acc": b, "joint_pos": Q}, {"time_s": float(t)}) for b, t in zip(blocks, times, strict=True)
    ]
    first = next(i for i, d in enumerate(outs) if d is not None)
    assert first == 409  # the 410th block completes the first 4096-sample window
    det.reset()
    assert det.update({"imu_acc": blocks[0], "joint_pos": Q}, {}) is None


def test_streaming_features_equal_batch_features_on_env_data():
    det = SpectrumDetector(_line_model())
    with gym.make("ImpactGym/ImpactProtocol-v0", material="wood", speed_mps=0.2) as env:
        obs, info = env.reset(seed=1)
        ctl = ProtocolController(env.unwrapped)
        det.update(obs, info)
        accs, qs, stream = [obs["imu_acc"]], [obs["joint_pos"]], []
        for _ in range(1500):
            obs, _, _term, _trunc, info = env.step(ctl.act(obs, info))
            det.update(obs, info)
            accs.append(obs["imu_acc"])
            qs.append(obs["joint_pos"])
            if det._state[0] >= S.window_samples:
                stream.append(det._features.copy())
    mag = magnitude(GC.compensate_record(np.concatenate(accs), np.array(qs), 10))
    batch, _ = amplitude_spectra(mag, S)
    stream = np.array(stream)
    assert stream.shape == batch.shape
    np.testing.assert_allclose(stream, batch, rtol=1e-4, atol=1e-5)


def test_bad_observations_are_refused():
    det = SpectrumDetector(_line_model())
    with pytest.raises(ValueError, match="lacks 'joint_pos'"):
        det.update({"imu_acc": np.zeros((10, 3))}, {})
    with pytest.raises(ValueError, match=r"joint_pos \(7,\)"):
        det.update({"imu_acc": np.zeros((10, 3)), "joint_pos": np.zeros(6)}, {})
    bad = np.zeros((10, 3))
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        det.update({"imu_acc": bad, "joint_pos": Q}, {})
    assert det._state[0] == 0  # nothing entered the window


def test_a_model_for_another_sensor_or_robot_is_refused():
    det = SpectrumDetector(_line_model())
    fast_imu = SimpleNamespace(unwrapped=SimpleNamespace(imu_spec=SimpleNamespace(sample_rate_hz=32_000.0)))
    with pytest.raises(ModelError, match="10000 Hz IMU; this env's IMU runs at 32000 Hz"):
        det.check_env(fast_imu)
    with gym.make("ImpactGym/ImpactProtocol-v0", robot="iiwa") as env, pytest.raises(ModelError, match="iiwa"):
        DetectionWrapper(env, det)


def test_the_pretrained_model_is_shipped_and_fits_the_default_env():
    det = SpectrumDetector.pretrained()
    assert det.model.classes == CLASSES and det.settings == SpectrumSettings()
    assert det.model.metadata["labelling"] == "kmeans_spectrum"  # the paper's recipe
    with gym.make("ImpactGym/ImpactProtocol-v0") as env:
        det.check_env(env)
    with pytest.raises(ValueError, match=r"unknown shipped model 'big\.pt'; allowed: spectrum_panda\.pt"):
        SpectrumDetector.pretrained(model="big.pt")


class _StubEnv(gym.Env):
    """No physics: constant observations, a clock in info."""

    def __init__(self):
        self.observation_space = spaces.Dict(
            {
                "imu_acc": spaces.Box(-1e3, 1e3, (10, 3), np.float32),
                "joint_pos": spaces.Box(-7, 7, (7,), np.float32),
            }
        )
        self.action_space = spaces.Box(-1, 1, (6,), np.float32)
        self.t = 0.0

    def _obs(self):
        return {"imu_acc": np.zeros((10, 3), np.float32), "joint_pos": np.zeros(7, np.float32)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0.0
        return self._obs(), {"time_s": self.t}

    def step(self, action):
        self.t += 0.001
        return self._obs(), 0.0, False, False, {"time_s": self.t}


class _Scripted:
    def __init__(self):
        self.resets, self.calls = 0, 0

    def reset(self):
        self.resets += 1
        self.calls = 0

    def update(self, obs, info):
        self.calls += 1
        return Detection(time_s=info["time_s"], label="metal", confidence=0.9) if self.calls > 3 else None


def test_wrapper_puts_the_detection_in_info_and_resets_the_detector():
    det = _Scripted()
    env = DetectionWrapper(_StubEnv(), det)
    _obs, info = env.reset(seed=0)
    assert info["detection"] is None and det.resets == 1 and det.calls == 1
    labels = [env.step(env.action_space.sample())[4]["detection"] for _ in range(4)]
    assert labels[:2] == [None, None] and labels[2].label == "metal" and labels[3].time_s == pytest.approx(0.004)
    env.reset()
    assert det.resets == 2 and env.step(np.zeros(6))[4]["detection"] is None
    with pytest.raises(TypeError, match="reset\\(\\) and update"):
        DetectionWrapper(_StubEnv(), object())
    custom = DetectionWrapper(_StubEnv(), _Scripted(), info_key="imu_detection")
    assert "imu_detection" in custom.reset()[1]


def test_confirmation_suppresses_single_cycle_outputs():
    det1 = SpectrumDetector(_line_model())
    det5 = SpectrumDetector(_line_model(), confirm_cycles=5)
    blocks, times = _blocks(2.0, onset_s=0.8, stop_s=1.2)
    # A steady line: the confirmed detector reports it four cycles after the plain one.
    first1 = first5 = None
    for b, t in zip(blocks, times, strict=True):
        o1 = det1.update({"imu_acc": b, "joint_pos": Q}, {"time_s": float(t)})
        o5 = det5.update({"imu_acc": b, "joint_pos": Q}, {"time_s": float(t)})
        first1 = first1 if first1 is not None or o1 is None else t
        first5 = first5 if first5 is not None or o5 is None else t
    assert first5 - first1 == pytest.approx(0.004, abs=1e-6)  # four more cycles of the same class
    with pytest.raises(ValueError, match="confirm_cycles"):
        SpectrumDetector(_line_model(), confirm_cycles=0)

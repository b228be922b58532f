"""Stubs for the reaction tests: a point tool with no physics, scripted detectors, a hinged lid.

``PointEnv`` integrates the commanded velocity of its tool (``ee_pos += 0.5 a[:3] dt``, ``ee_vel =
0.5 a[:3]``, dt = 1 ms) and reports the observation keys of docs/design.md section 5 (zeros where irrelevant).
``ScriptedDetection`` is a DetectionWrapper-like wrapper that puts a scripted detector's answer in
``info["detection"]``. ``StubLid`` is a lid whose angle follows the tool about the hinge when the
tool pushes it on the handle's arc.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from detection.base import Detection

DT_S = 1e-3
SCALE_MPS = 0.5  # the envs' action contract: 0.5 m/s per unit


class StubLid:
    """A lid on a hinge: the tool on the handle's circle, at or just ahead of the lid, lifts it."""

    def __init__(self, *, hinge_m, axis, handle_m, open_angle_rad: float = 1.75, band_m: float = 0.004) -> None:
        self.hinge_m = np.asarray(hinge_m, dtype=float)
        self.axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
        self.handle0_m = np.asarray(handle_m, dtype=float)
        self.open_angle_rad = open_angle_rad
        self.band_m = band_m
        r = self.handle0_m - self.hinge_m
        self.centre_m = self.hinge_m + (r @ self.axis) * self.axis
        self.r0 = self.handle0_m - self.centre_m
        self.radius_m = float(np.linalg.norm(self.r0))
        self.u, self.w = self.r0 / self.radius_m, np.cross(self.axis, self.r0) / self.radius_m
        self.angle_rad = 0.0

    def reset(self) -> None:
        self.angle_rad = 0.0

    def handle_m(self) -> np.ndarray:
        a = self.angle_rad
        return self.centre_m + self.radius_m * (math.cos(a) * self.u + math.sin(a) * self.w)

    def tool_angle(self, tool_m: np.ndarray) -> tuple[float, float]:
        """The tool's angle about the hinge from the closed handle, and its distance from the hinge circle."""
        r = tool_m - self.centre_m
        x, y = float(r @ self.u), float(r @ self.w)
        return math.atan2(y, x), abs(math.hypot(x, y) - self.radius_m)

    def update(self, tool_m: np.ndarray) -> None:
        phi, off = self.tool_angle(tool_m)
        if off < self.band_m and self.angle_rad - 0.02 <= phi <= self.angle_rad + 0.05:
            self.angle_rad = max(self.angle_rad, phi)

    def info(self) -> dict[str, Any]:
        return {
            "hinge_m": self.hinge_m.copy(),
            "axis": self.axis.copy(),
            "handle_m": self.handle_m(),
            "angle_rad": self.angle_rad,
            "open_angle_rad": self.open_angle_rad,
        }


class PointEnv(gym.Env):
    """A point tool that integrates the commanded velocity; no physics, no contact."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - gymnasium's own convention

    def __init__(self, *, start_m: Sequence[float] = (0.0, 0.0, 0.15), lid: StubLid | None = None) -> None:
        box = lambda shape, hi: spaces.Box(-hi, hi, shape=shape, dtype=np.float32)
        self.observation_space = spaces.Dict(
            {
                "imu_acc": box((10, 3), 160.0),
                "imu_gyro": box((10, 3), 35.0),
                "joint_pos": box((7,), 7.0),
                "joint_vel": box((7,), 3.0),
                "joint_torque": box((7,), 90.0),
                "ee_pos": box((3,), 2.0),
                "ee_vel": box((3,), 1.0),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(6,), dtype=np.float32)
        self.start_m = np.asarray(start_m, dtype=float)
        self.lid = lid
        self.applied: list[np.ndarray] = []

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.k = 0
        self.pos = self.start_m.copy()
        self.vel = np.zeros(3)
        self.applied = []
        if self.lid is not None:
            self.lid.reset()
        return self._obs(), self._info()

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        self.applied.append(a.copy())
        self.vel = a[:3] * SCALE_MPS
        self.pos = self.pos + self.vel * DT_S
        self.k += 1
        if self.lid is not None:
            self.lid.update(self.pos)
        return self._obs(), 0.0, False, False, self._info()

    def _obs(self) -> dict[str, np.ndarray]:
        obs = {k: np.zeros(s.shape, dtype=np.float32) for k, s in self.observation_space.spaces.items()}
        obs["ee_pos"] = self.pos.astype(np.float32)
        obs["ee_vel"] = self.vel.astype(np.float32)
        return obs

    def _info(self) -> dict[str, Any]:
        info: dict[str, Any] = {"time_s": self.k * DT_S, "in_contact": False}
        if self.lid is not None:
            info["lid"] = self.lid.info()
        return info


class ScriptedDetection(gym.Wrapper):
    """Puts ``detector(obs, info)`` into ``info["detection"]`` at reset and every step."""

    def __init__(self, env: gym.Env, detector: Callable[[dict, dict], Detection | None]) -> None:
        super().__init__(env)
        self.detector = detector

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        info["detection"] = self.detector(obs, info)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["detection"] = self.detector(obs, info)
        return obs, reward, terminated, truncated, info


class RegionDetector:
    """Detects ``label`` while the tool is inside an axis-aligned box; one Detection object per phase."""

    def __init__(self, label: str, lo_m, hi_m, *, confidence: float = 0.9) -> None:
        self.label, self.confidence = label, confidence
        self.lo, self.hi = np.asarray(lo_m, dtype=float), np.asarray(hi_m, dtype=float)
        self.current: Detection | None = None
        self.phases = 0

    def __call__(self, obs, info) -> Detection | None:
        p = np.asarray(obs["ee_pos"], dtype=float)
        if np.all(p >= self.lo) and np.all(p <= self.hi):
            if self.current is None:
                self.current = Detection(time_s=info["time_s"], label=self.label, confidence=self.confidence)
                self.phases += 1
        else:
            self.current = None
        return self.current


class TimedDetector:
    """Answers scripted detections: ``(from_s, to_s, label, confidence)`` phases, one object each."""

    def __init__(self, phases: Sequence[tuple[float, float, str, float]]) -> None:
        self.phases = [(a, b, Detection(time_s=a, label=label, confidence=c)) for a, b, label, c in phases]

    def __call__(self, obs, info) -> Detection | None:
        t = info["time_s"]
        for a, b, det in self.phases:
            if a - 1e-9 <= t < b - 1e-9:
                return det
        return None


def down(speed_mps: float = 0.1) -> np.ndarray:
    """The agent's action: straight down at ``speed_mps``."""
    return np.array([0.0, 0.0, -speed_mps / SCALE_MPS, 0.0, 0.0, 0.0], dtype=np.float32)


def drive(strategy, *, pos_m, vel_mps, t_s: float = 0.0, steps: int, lid: StubLid | None = None):
    """Run a started strategy on the point model for up to ``steps`` steps.

    Returns:
        (positions (n+1, 3), actions (n, 6), states (n,)): the run stops after the first None.
    """
    pos, vel = np.asarray(pos_m, dtype=float), np.asarray(vel_mps, dtype=float)
    positions, actions, states = [pos.copy()], [], []
    for k in range(steps):
        info: dict[str, Any] = {"time_s": t_s + k * DT_S}
        if lid is not None:
            info["lid"] = lid.info()
        a = strategy.act({"ee_pos": pos, "ee_vel": vel}, info)
        states.append(strategy.state)
        if a is None:
            break
        actions.append(a)
        vel = np.asarray(a[:3], dtype=float) * SCALE_MPS
        pos = pos + vel * DT_S
        if lid is not None:
            lid.update(pos)
        positions.append(pos.copy())
    return np.array(positions), np.array(actions).reshape(-1, 6), states

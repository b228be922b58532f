"""The compiled sensing kernel of a world step against its documented formula."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from envs.physics.drive_vibration import drive_tones
from envs.world.sensing import sense_rigid


@pytest.fixture(scope="module")
def sensing():
    env = gym.make("ImpactGym/ImpactProtocol-v0", robot="panda")
    env.reset(seed=0)
    yield env.unwrapped.world.sensing
    env.close()


def _copy(state: tuple) -> tuple:
    return tuple(x.copy() if isinstance(x, np.ndarray) else x for x in state)


def test_sense_rigid_is_the_ramp_to_the_specific_force_and_rate_in_the_sensor_frame(sensing) -> None:
    """Random states: the bins ramp from the last end values to ``R^T (dv/dt + tones - g)`` and ``R^T w``."""
    rng = np.random.default_rng(3)
    frames, tones, rigid = sensing.args[0], _copy(sensing.args[1]), _copy(sensing.args[2])
    ref_tones = _copy(tones)
    out = np.empty((40, 6))
    for _ in range(50):
        q, dq = rng.uniform(-2.0, 2.0, 7), rng.normal(0.0, 1.0, 7)
        vel_before, prev = rigid[0].copy(), rigid[1].copy()
        sense_rigid(q, dq, sensing.chain, frames, tones, rigid, out)
        rot, jac_imu, jac_tool = frames[1][0], frames[2][0], frames[2][1]
        tones_acc = np.empty(3)
        drive_tones(ref_tones, dq, rigid[3], tones_acc)
        assert np.array_equal(tones[0], ref_tones[0])  # the phases advanced once
        twist = jac_imu @ dq
        acc = (twist[:3] - vel_before) / rigid[3] + tones_acc + np.array([0.0, 0.0, 9.81])
        end = np.concatenate((rot.T @ acc, rot.T @ twist[3:]))
        ramp = prev + (end - prev) * (np.arange(1, 41) / 40.0)[:, None]
        np.testing.assert_allclose(out, ramp, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(rigid[1], end, rtol=1e-12, atol=1e-9)  # the next step ramps from here
        np.testing.assert_allclose(rigid[0], twist[:3], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(rigid[2], jac_tool[:3] @ dq, rtol=1e-12, atol=1e-12)


def test_the_linear_tool_jacobian_is_a_view_of_the_frames(sensing) -> None:
    """``jac_tool_lin`` follows the kinematics (the world's hot loop holds it across steps)."""
    q = np.linspace(-0.5, 0.5, 7)
    sensing.update_kinematics(q, np.zeros(7))
    assert np.shares_memory(sensing.jac_tool_lin, sensing.frames.jac)
    np.testing.assert_array_equal(sensing.jac_tool_lin, sensing.jac_tool[:3])

"""Gravity compensation (IMU paper eq. 1) in static poses: the resting reading compensates to about zero."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401 - registers the ids
from detection.gravity import STANDARD_GRAVITY_MPS2, GravityCompensation, magnitude
from envs.model.kinematics import SerialChain
from envs.model.robots import check_robot, urdf_path

GC = GravityCompensation("panda")


def test_resting_reading_has_the_magnitude_of_g_in_any_pose():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(-2.8, 2.8, GC.dof)  # any pose: the reading is a rotation of g
        g = GC.gravity_reading(q)
        assert np.linalg.norm(g) == pytest.approx(STANDARD_GRAVITY_MPS2, rel=1e-12)
        np.testing.assert_allclose(GC.compensate(g[None, :], q), 0.0, atol=1e-12)


def test_sensor_pointing_down_reads_minus_z_of_its_frame():
    # Flange pointing down (the IMU's z along -z of the base): a resting sensor reads -g along its z.
    _text, _ = urdf_path(check_robot("panda"))
    q = np.array(GC.seed_q)
    r = GC.rotation(q)
    assert r[:, 2] @ np.array([0, 0, -1.0]) > 0.99
    assert GC.gravity_reading(q)[2] == pytest.approx(-STANDARD_GRAVITY_MPS2, abs=0.1)


def test_rotation_agrees_with_the_compiled_chain():
    text, _ = urdf_path(check_robot("panda"))
    chain = SerialChain(text, check_robot("panda").joint_names, ("imu_link",))
    q = np.array([0.3, -0.4, 0.2, -2.0, 0.5, 1.8, -0.3])
    _, rot, _ = chain.compute(q)
    np.testing.assert_allclose(rot[0], GC.rotation(q), atol=1e-12)


@pytest.mark.parametrize(
    "scenario",
    [
        {"location": "C2", "direction_deg": 90.0},
        {"location": "C3", "direction_deg": 30.0},
        {"location": "C2", "direction_deg": 45.0, "azimuth_deg": 90.0},
    ],
)
def test_simulated_imu_at_rest_compensates_to_about_zero(scenario):
    """In the env's static phase, the compensated magnitude is the sensor's noise and bias only."""
    with gym.make("ImpactGym/ImpactProtocol-v0", material="none") as env:
        obs, _ = env.reset(seed=4, options=scenario)
        acc, qs = [obs["imu_acc"]], [obs["joint_pos"]]
        for _ in range(200):  # the protocol rests 0.3 s first; zero action keeps it still
            obs, *_ = env.step(np.zeros(6, dtype=np.float32))
            acc.append(obs["imu_acc"])
            qs.append(obs["joint_pos"])
    raw = np.concatenate(acc)
    comp = GC.compensate_record(raw, np.array(qs), 10)
    assert np.linalg.norm(raw.mean(axis=0)) == pytest.approx(STANDARD_GRAVITY_MPS2, rel=0.02)
    # ICM-42688-P: bias within tens of mg, noise 70 ug/sqrt(Hz) at 10 kHz (about 0.035 m/s^2 rms).
    assert np.linalg.norm(comp.mean(axis=0)) < 0.3
    assert magnitude(comp).mean() < 0.4


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="7 entries"):
        GC.rotation(np.zeros(6))
    with pytest.raises(ValueError, match=r"\(K, 3\)"):
        GC.compensate(np.zeros((4, 2)), np.zeros(7))
    with pytest.raises(ValueError, match="K T, 3"):
        GC.compensate_record(np.zeros((25, 3)), np.zeros((3, 7)), 10)
    with pytest.raises(ValueError, match="unknown robot"):
        GravityCompensation("ur5")

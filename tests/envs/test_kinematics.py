"""The robot-model layer's one forward kinematics against Pinocchio, on random configurations of every robot."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from detection.gravity import STANDARD_GRAVITY_MPS2, GravityCompensation
from envs.model.dynamics import RobotDynamics
from envs.model.kinematics import SerialChain, forward_kinematics, frame_rotation
from envs.model.robots import ROBOTS, urdf_path

FRAMES = ("imu_link", "tool_sphere")


def _mid_link(urdf_text: str, joint: str) -> str:
    """The child link of ``joint`` (a mid-arm frame, where the modal paper puts an accelerometer)."""
    element = next(j for j in ET.fromstring(urdf_text).findall("joint") if j.get("name") == joint)
    return element.find("child").get("link")


def _configurations(dyn: RobotDynamics, count: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(dyn.lower, dyn.upper, size=(count, dyn.nv))


@pytest.mark.parametrize("name", list(ROBOTS))
def test_forward_kinematics_equals_pinocchio_to_1e_9(name: str) -> None:
    spec = ROBOTS[name]
    text, _ = urdf_path(spec)
    frames = (*FRAMES, _mid_link(text, spec.joint_names[2]))
    dyn = RobotDynamics(text, spec.joint_names, frames)
    chain = SerialChain(text, spec.joint_names, frames)
    out = chain.frames_buffer()
    worst = 0.0
    for q in _configurations(dyn, 200, seed=1):
        forward_kinematics(q, chain.args, tuple(out))
        for k, frame in enumerate(frames):
            p, r = dyn.placement(q, frame)
            worst = max(
                worst,
                np.abs(out.pos[k] - p).max(),
                np.abs(out.rot[k] - r).max(),
                np.abs(out.jac[k] - dyn.jacobian(q, frame)).max(),
            )
    assert worst < 1e-9


@pytest.mark.parametrize("name", list(ROBOTS))
def test_frame_rotations_are_the_forward_kinematics_rotations_bit_for_bit(name: str) -> None:
    spec = ROBOTS[name]
    text, _ = urdf_path(spec)
    dyn = RobotDynamics(text, spec.joint_names, FRAMES)
    chain = SerialChain(text, spec.joint_names, FRAMES)
    qs = _configurations(dyn, 50, seed=2)
    batch = chain.rotations(qs, "imu_link")
    out = chain.frames_buffer()
    one = np.empty((3, 3))
    for q, r in zip(qs, batch, strict=True):
        forward_kinematics(q, chain.args, tuple(out))
        frame_rotation(q, chain.args, 1, one)
        assert np.array_equal(r, out.rot[0]) and np.array_equal(one, out.rot[1])


@pytest.mark.parametrize("name", list(ROBOTS))
def test_gravity_compensation_reads_pinocchios_resting_reading(name: str) -> None:
    """GravityCompensation's (compiled, fused) resting reading is R^T (-g) with Pinocchio's R."""
    spec = ROBOTS[name]
    text, _ = urdf_path(spec)
    model = pin.buildModelFromXML(text)
    data = model.createData()
    fid = model.getFrameId("imu_link")
    gc = GravityCompensation(name)
    qs = _configurations(RobotDynamics(text, spec.joint_names, FRAMES), 100, seed=3)
    expected = []
    for q in qs:
        pin.framesForwardKinematics(model, data, q)
        expected.append(data.oMf[fid].rotation.T @ np.array([0.0, 0.0, STANDARD_GRAVITY_MPS2]))
        np.testing.assert_allclose(gc.rotation(q), data.oMf[fid].rotation, rtol=0, atol=1e-9)
        np.testing.assert_allclose(gc.gravity_reading(q), expected[-1], rtol=0, atol=1e-9)
    record = gc.compensate_record(np.repeat(np.array(expected), 2, axis=0), qs, 2)
    assert np.abs(record).max() < 1e-9


def test_a_frame_off_the_chain_is_refused() -> None:
    spec = ROBOTS["panda"]
    text, _ = urdf_path(spec)
    with pytest.raises(ValueError, match="not fixed to a link moved by"):
        SerialChain(text, spec.joint_names, ("world",))
    chain = SerialChain(text, spec.joint_names, FRAMES)
    with pytest.raises(ValueError, match=r"frame 'panda_link3' is not one of this chain's frames \['imu_link'"):
        chain.rotation(np.zeros(7), "panda_link3")

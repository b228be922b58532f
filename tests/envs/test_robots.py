"""Robots: the instrumented URDF, mesh inertia, compiled kinematics against Pinocchio, reach."""

from __future__ import annotations

import numpy as np
import pytest

from envs.model.dynamics import RobotDynamics
from envs.model.kinematics import SerialChain
from envs.model.robots import ROBOTS, build_urdf, check_robot, mesh_inertia, tool_down_rotation, urdf_path


@pytest.mark.parametrize("name", list(ROBOTS))
def test_compiled_kinematics_equal_pinocchio(name: str) -> None:
    spec = ROBOTS[name]
    text, _ = urdf_path(spec)
    # The flange frames, and a mid-arm link (where the modal paper puts an accelerometer near joint 2).
    mid = {"panda": "panda_link3", "iiwa": "lbr_iiwa_link_3", "xarm6": "link3"}[name]
    frames = ("imu_link", "tool_sphere", mid)
    dyn = RobotDynamics(text, spec.joint_names, frames)
    chain = SerialChain(text, spec.joint_names, frames)
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = rng.uniform(dyn.lower, dyn.upper)
        pos, rot, jac = chain.compute(q)
        for k, frame in enumerate(frames):
            p, r = dyn.placement(q, frame)
            assert np.allclose(pos[k], p, atol=1e-12)
            assert np.allclose(rot[k], r, atol=1e-12)
            assert np.allclose(jac[k], dyn.jacobian(q, frame), atol=1e-12)


@pytest.mark.parametrize("name", list(ROBOTS))
def test_every_impact_location_is_reachable_with_the_tool_down(name: str) -> None:
    spec = ROBOTS[name]
    text, _ = urdf_path(spec)
    dyn = RobotDynamics(text, spec.joint_names, ("tool_sphere",))
    for location in spec.locations_m.values():
        for angle in (90.0, 30.0):
            a = np.radians(angle)
            touch = np.array(location) + [0.0, 0.0, spec.tool.sphere_radius_m]
            start = touch - 0.08 * np.array([np.cos(a), 0.0, -np.sin(a)])
            for target in (start, touch):
                _, err = dyn.inverse_kinematics(
                    "tool_sphere", target, tool_down_rotation(spec.tool_yaw_rad), np.array(spec.seed_q)
                )
                assert err < 1e-4


def test_panda_gets_mesh_inertia_and_keeps_its_masses() -> None:
    text = build_urdf(ROBOTS["panda"])
    assert "panda_hand" not in text and "tool_sphere" in text and "imu_link" in text
    dyn = RobotDynamics(text, ROBOTS["panda"].joint_names, ("tool_sphere",))
    masses = [dyn.model.inertias[i].mass for i in range(1, dyn.model.njoints)]
    assert masses[:6] == pytest.approx([2.7, 2.73, 2.04, 2.08, 3.0, 1.3])
    assert masses[6] == pytest.approx(0.2 + 0.08 + 0.564)  # link 7 + IMU housing + sphere
    inertias = [np.diag(dyn.model.inertias[i].inertia) for i in range(1, 8)]
    assert max(i.max() for i in inertias) < 0.05  # not the 0.1 kg m^2 placeholders


def test_mesh_inertia_of_a_cube(tmp_path) -> None:
    v = [(x, y, z) for x in (0, 1) for y in (0, 1) for z in (0, 1)]
    faces = [(2, 4, 3, 1), (7, 8, 6, 5), (5, 6, 2, 1), (4, 8, 7, 3), (3, 7, 5, 1), (6, 8, 4, 2)]  # outward
    path = tmp_path / "cube.obj"
    path.write_text(
        "".join(f"v {x} {y} {z}\n" for x, y, z in v) + "".join(f"f {a} {b} {c} {d}\n" for a, b, c, d in faces)
    )
    com, inertia = mesh_inertia(path, 6.0)
    assert np.allclose(com, 0.5)
    assert np.allclose(inertia, np.eye(3) * 6.0 * (1 + 1) / 12)


def test_unknown_robot_names_the_allowed_ones() -> None:
    with pytest.raises(ValueError, match=r"'ur5'.*panda, iiwa"):
        check_robot("ur5")


def test_joint_states_set_in_one_call_read_back_and_keep_the_motors_off() -> None:
    from envs.world.sim import Simulation

    spec = ROBOTS["panda"]
    _, urdf_file = urdf_path(spec)
    sim = Simulation(dt_s=1e-3)
    try:
        sim.load_robot("robot", urdf_file)
        joints = sim.joint_indices("robot", spec.joint_names)
        q0 = np.array(spec.seed_q, dtype=float)
        sim.reset_joints("robot", joints, q0)
        q, dq = sim.joint_states("robot", joints)
        assert np.array_equal(q, q0) and not dq.any()
        q1, dq1 = q0 + 0.01 * np.arange(7), 0.1 * np.arange(7) - 0.3
        sim.set_joint_states("robot", joints, q1, dq1)
        q, dq = sim.joint_states("robot", joints)
        assert np.array_equal(q, q1) and np.array_equal(dq, dq1)
        # No motor holds the arm: with zero torque it falls under gravity from rest.
        sim.set_joint_states("robot", joints, q0, np.zeros(7))
        set_torques, step, states = sim.joint_io("robot", joints)
        set_torques(np.zeros(7))
        for _ in range(50):
            step()
        assert np.abs(states()[0] - q0).max() > 1e-3
        with pytest.raises(ValueError, match="7 joints"):
            sim.reset_joints("robot", joints, q0[:6])
    finally:
        sim.close()

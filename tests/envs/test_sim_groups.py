"""The PyBullet facade's collision groups (N arms in one world) and its raw joint-state reader."""

from __future__ import annotations

import numpy as np
import pytest

from envs.model.robots import ROBOTS, urdf_path
from envs.world.sim import Simulation
from envs.world.timing import WORLD_DT_S


def _two_arms(groups: tuple[int, int] | None) -> tuple[Simulation, list[int]]:
    robot = ROBOTS["panda"]
    _, urdf_file = urdf_path(robot)
    sim = Simulation(dt_s=WORLD_DT_S)
    q0 = np.array(robot.seed_q)
    for i, name in enumerate(("a", "b")):
        sim.load_robot(name, urdf_file)
        if groups is not None:
            sim.set_collision_group(name, groups[i])
        joints = sim.joint_indices(name, robot.joint_names)
        sim.reset_joints(name, joints, q0)
    return sim, joints


def _contacts(sim: Simulation) -> int:
    sim.client.stepSimulation()
    return len(sim.client.getContactPoints(sim._bodies["a"], sim._bodies["b"]))


def test_arms_in_different_groups_pass_through_each_other() -> None:
    sim, _ = _two_arms(None)  # the same pose, default filters: the coincident links touch
    try:
        assert _contacts(sim) > 0
    finally:
        sim.close()
    sim, _ = _two_arms((0, 1))
    try:
        assert _contacts(sim) == 0
    finally:
        sim.close()
    sim, _ = _two_arms((3, 3))  # one group: they collide again
    try:
        assert _contacts(sim) > 0
    finally:
        sim.close()


def test_a_bad_group_is_refused_and_the_raw_states_are_the_arrays() -> None:
    sim, joints = _two_arms((0, 1))
    try:
        for bad in (31, -1, True, 2.5):
            with pytest.raises(ValueError, match=rf"must be an integer in \[0, 30\], got {bad!r}"):
                sim.set_collision_group("a", bad)
        raw = sim.joint_states_raw("b", joints)()
        q, dq = sim.joint_states("b", joints)
        assert np.array_equal([s[0] for s in raw], q) and np.array_equal([s[1] for s in raw], dq)
    finally:
        sim.close()

"""The world's one compiled call per world step (``world_step``) against its separate calls, bit for bit.

``ImpactWorld.fused`` switches the default path's fused call off (the separate calls: the drive, the
coupling's exchange and follow, the step kernel). Over controlled ImpactProtocol episodes that meet a
hard and a soft target, at one and at two world steps per control step (the second folds the next
world step's drive and exchange into the call after PyBullet's), every observation, the contact's
infos and the world's state must be the same bytes; the fused runs must have taken the fused call,
corrected the arm onto the subsystem's motion and started a contact's joint modes (the split call).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs
from envs.world.step import WORLD_FOLLOW, WORLD_PRE, WORLD_SENSE

OBS_KEYS = ("imu_acc", "imu_gyro", "joint_pos", "joint_vel", "joint_torque", "ee_pos", "ee_vel")


def _episode(env: gym.Env, fused: bool, options: dict) -> tuple[list, dict]:
    """One controlled episode's observations and infos (copies), with counts of what the fused path did."""
    obs, info = env.reset(seed=3, options=options)
    world = env.unwrapped.world
    world.fused = fused
    counts = {"calls": 0, "pre": 0, "pre_in_post": 0, "split": 0, "corrections": 0, "starts": 0}
    bound, bound_pre = world._world_call, world._world_pre_call

    class Counted:  # the world's BoundKernel, counted (its own call rebinds itself on the first call)
        def call(self, *args):
            flags = args[4]
            counts["calls"] += 1
            counts["pre_in_post"] += bool(flags & WORLD_PRE and flags & WORLD_SENSE)
            counts["split"] += not flags & WORLD_SENSE and bool(flags & WORLD_FOLLOW)
            return bound.call(*args)

    class CountedPre:
        def call(self, *args):
            counts["pre"] += 1
            return bound_pre.call(*args)

    set_states = world.sim.set_joint_states

    def counted_states(*args):
        counts["corrections"] += 1
        return set_states(*args)

    world._world_call, world._world_pre_call, world.sim.set_joint_states = Counted(), CountedPre(), counted_states
    ctrl = envs.ProtocolController(env)
    out = []
    ringing = False
    try:
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(ctrl.act(obs, info))
            starting = world.structure.joint_ringing and not ringing
            counts["starts"] += starting
            ringing = world.structure.joint_ringing
            out.append(
                [np.copy(obs[k]) for k in OBS_KEYS]
                + [np.copy(info["contact_force_n"]), float(info["peak_force_n"]), float(info["onset_time_s"])]
                + [world._q.copy(), world._dq.copy(), world._tau.copy()]
            )
            done = terminated or truncated
    finally:
        world._world_call, world._world_pre_call, world.sim.set_joint_states = bound, bound_pre, set_states
    return out, counts


@pytest.mark.parametrize(
    ("robot", "material", "control_dt_s"),
    [
        ("panda", "metal", 0.001),
        ("panda", "metal", 0.002),
        ("panda", "foam", 0.001),
        ("panda", "foam", 0.002),
        ("iiwa", "metal", 0.001),
        ("iiwa", "foam", 0.002),
    ],
)
def test_the_fused_call_gives_the_separate_calls_observations_bit_for_bit(
    robot: str, material: str, control_dt_s: float
) -> None:
    with gym.make("ImpactGym/ImpactProtocol-v0", robot=robot, control_dt_s=control_dt_s) as env:
        options = {"material": material, "location": "C2"}
        fused, counts = _episode(env, True, options)
        separate, counts_separate = _episode(env, False, options)
    assert len(fused) == len(separate) > 100
    for step, (a, b) in enumerate(zip(fused, separate, strict=True)):
        for x, y in zip(a, b, strict=True):
            assert np.array_equal(x, y, equal_nan=True), (robot, material, control_dt_s, step)
    n_world = round(control_dt_s / 1e-3)
    # Per control step: one call for the first world step's drive and exchange, one per world step after
    # PyBullet's (two on a contact's start).
    assert counts["pre"] == len(fused) and counts["calls"] == len(fused) * n_world + counts["split"]
    assert counts_separate["calls"] == counts_separate["pre"] == 0
    assert (counts["pre_in_post"] > 0) == (n_world > 1)
    assert counts["starts"] >= 1 and counts["split"] >= counts["starts"]  # a contact's start splits the call
    if material == "metal":  # a stiff contact: PyBullet's arm ends steps off the subsystem's motion
        assert counts["corrections"] > 0 and counts["corrections"] == counts_separate["corrections"]


def test_the_fused_state_handed_on_is_fresh_each_step() -> None:
    """The world's q, dq and torques after a step are new arrays (a caller may keep the last ones)."""
    with gym.make("ImpactGym/ImpactProtocol-v0", robot="panda") as env:
        obs, info = env.reset(seed=0)
        world = env.unwrapped.world
        ctrl = envs.ProtocolController(env)
        kept = []
        for _ in range(5):
            obs, *_, info = env.step(ctrl.act(obs, info))
            kept.append((world._q, world._dq, world._tau, world._q.copy()))
        assert world._world_call.bound
    for i, (q, dq, tau, q_copy) in enumerate(kept):
        assert np.array_equal(q, q_copy)  # not overwritten by the later steps
        for later in kept[i + 1 :]:
            assert q is not later[0] and dq is not later[1] and tau is not later[2]

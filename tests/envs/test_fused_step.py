"""The world's fused compiled calls against the calls they replace, bit for bit, and the bound entry points."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from envs.model.controller import CartesianVelocityController, ControllerSpec
from envs.model.dynamics import RobotDynamics
from envs.model.kinematics import SerialChain
from envs.model.robots import ROBOTS, urdf_path
from envs.physics.friction import FRICTION
from envs.world.fastcall import BoundKernel
from envs.world.impact_world import _as_twist
from envs.world.sensing import SENSED_FRAMES
from envs.world.step import drive_torques, link_side_torque, new_drive_kernel, new_drive_work
from envs.world.timing import WORLD_DT_S


def _controller(spec, dyn):
    ctl = CartesianVelocityController(
        dyn,
        ControllerSpec(stiffness_nm_per_rad=spec.stiffness_nm_per_rad, effort_limits_nm=spec.effort_limits_nm),
        frame="tool_sphere",
        dt_s=WORLD_DT_S,
    )
    ctl.reset(np.array(spec.seed_q))
    return ctl


def _kernel(ctl, friction, normal):
    rigid, no_acc, nle, posture, q_ref, k, d, max_error, effort, lam2, gain, dt = ctl.compiled_state()
    phi = (np.empty(0),) * 3 if friction is None else friction.arrays
    gains = np.array([lam2, gain, dt, WORLD_DT_S])
    six, work = new_drive_work(q_ref.size)
    return new_drive_kernel(rigid, no_acc, nle, posture, q_ref, k, d, max_error, effort, *phi, normal, gains, six, work)


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_drive_torques_equal_the_controller_and_the_friction_bit_for_bit(name):
    """One call for the controller's law and the link-side friction gives what the two calls give."""
    spec = ROBOTS[name]
    text, _ = urdf_path(spec)
    dyn = RobotDynamics(text, spec.joint_names, ("tool_sphere", "imu_link"))
    chain = SerialChain(text, spec.joint_names, SENSED_FRAMES)
    friction = FRICTION.get(name)
    reference, fused = _controller(spec, dyn), _controller(spec, dyn)
    normal = np.array([0.0, 0.0, 1.0])
    kernel = _kernel(fused, friction, normal)
    call = BoundKernel(drive_torques)
    rng = np.random.default_rng(3)
    seed_q = np.array(spec.seed_q)
    for step in range(40):  # q_ref moves in place: both controllers see the same sequence
        q = seed_q + rng.uniform(-0.05, 0.05, dyn.nv)
        dq = rng.uniform(-1.0, 1.0, dyn.nv) * rng.choice([1e-3, 1.0])
        twist = rng.uniform(-0.3, 0.3, 6)
        force = float(rng.choice([0.0, rng.uniform(0.0, 30.0)]))
        jac = np.ascontiguousarray(chain.compute(q)[2][1])
        tau = reference.torque(q, dq, twist, jac)
        if friction is None:
            link = tau
        else:
            link = np.empty(dyn.nv)
            phi1, phi2, phi3 = friction.arrays
            jac3 = np.ascontiguousarray(jac[:3])
            link_side_torque(q, dq, tau, jac3, normal, force, reference.rigid_args, phi1, phi2, phi3, WORLD_DT_S, link)
        out_tau, out_link = np.empty(dyn.nv), np.empty(dyn.nv)
        call.call(kernel, jac, twist, q, dq, force, out_tau, out_link)
        assert np.array_equal(out_tau, tau), (name, step)
        assert np.array_equal(out_link, link), (name, step)
        assert np.array_equal(fused.q_ref, reference.q_ref), (name, step)
    assert call.bound


def test_a_bound_kernel_gives_the_dispatchers_results_and_binds_once():
    @njit
    def axpy(a, x, y, out):
        for i in range(x.size):
            out[i] = a * x[i] + y[i]
        return out.sum()

    bound = BoundKernel(axpy)
    assert not bound.bound
    x, y = np.arange(5.0), np.ones(5)
    first, second = np.empty(5), np.empty(5)
    assert bound.call(2.0, x, y, first) == axpy(2.0, x, y, second)
    assert bound.bound and bound.call is not axpy
    assert bound.call(3.0, x, y, first) == axpy(3.0, x, y, second)
    assert np.array_equal(first, second)


def test_a_plain_function_is_left_unbound():
    bound = BoundKernel(lambda a, b: a + b)
    assert bound.call(1, 2) == 3
    assert not bound.bound and bound.call(2, 3) == 5


def test_the_twist_must_be_six_numbers():
    twist = np.zeros(6)
    assert _as_twist(twist) is twist  # no copy of what the controller takes already
    assert _as_twist(np.zeros(6, np.float32)).dtype == np.float64
    assert _as_twist(np.zeros(12)[::2]).flags.c_contiguous  # a strided view is copied
    with pytest.raises(ValueError, match=r"shape \(6,\).*got shape \(7,\)"):
        _as_twist(np.zeros(7))

"""The link side's joint readings of the elastic-joint modes (docs/physics.md section 7.6), against closed forms.

One elastic joint of link inertia ``J`` and stiffness ``K`` against its motor side held by its loop, with the
modes' equation ``J x'' + D x' + K (x - e) = f`` (``D = 2 zeta w J``, ``w^2 = K / J``): the encoder reads
``q + x``, the torque sensor the transmission's torque on the link, ``tau + K (e - x) - D x' + f_static``
less the contact's static share, which is ``tau + J x''`` (``StructureSpec(link_side_readings=True)``); the
old readings are ``q`` and ``tau + K (x - x_static)``. A step force ``f`` from rest gives
``J x'' = f e^(-zeta w t) (cos w_d t - zeta / sqrt(1 - zeta^2) sin w_d t)`` and ``K (x - x_static) = -f
e^(-zeta w t) (cos w_d t + zeta / sqrt(1 - zeta^2) sin w_d t)``. On the Panda's modes, a joint turning at a
constant speed under the kinematic error: the momentum observer fed the link side's readings sees no
external torque; fed the old ones it sees the mesh ripple.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest

from detection.observer import MomentumObserver
from envs.model.robots import ROBOTS, urdf_path
from envs.physics.transmission import JointTransmission
from envs.world.structure import Structure, StructureSpec, structure_step
from envs.world.timing import BIN_DT_S, BINS_PER_STEP

STEP_S = BINS_PER_STEP * BIN_DT_S
ZETA = StructureSpec().joint_damping_ratio
INERTIA, STIFFNESS, LEVER = 0.3, 1.5e4, 0.5  # kg m^2, Nm/rad, m: about 35.6 Hz
ONE_JOINT = SimpleNamespace(name="one-joint", dof=1, joint_elasticity_nm_per_rad=(STIFFNESS,))
GEAR = JointTransmission(gear_sizes=(20,), gear_ratio=100.0, nominal_stiffness_nm_per_rad=(STIFFNESS,))


def _contact_joint(link_side: bool) -> Structure:
    st = Structure(StructureSpec(frequency_spread=0.0, link_side_readings=link_side), ONE_JOINT)
    st.reset(np.random.default_rng(0))
    jac_tool = np.array([[0.0], [0.0], [LEVER]])
    st.start_contact(np.array([[INERTIA]]), jac_tool, np.array([0.0, 0.0, 1.0]), np.zeros((6, 1)))
    return st


def _step_response(link_side: bool, force_n: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """A force step at t = 0 held for ``steps`` world steps: the torque reading less ``tau`` and the encoder's ``x``."""
    st = _contact_joint(link_side)
    q, dq = np.array([0.3]), np.array([0.0])
    out, force = np.zeros((BINS_PER_STEP, 6)), np.full(BINS_PER_STEP, force_n)
    ring, x = np.empty(steps), np.empty(steps)
    for s in range(steps):
        ring[s] = structure_step(st.args, force, True, np.eye(3), True, q, dq, out)[0]
        x[s] = st.joint_readings(q, dq)[0][0] - q[0]
        if link_side:
            assert st.state.link_read[0, 0] == q[0] + x[s]  # the compiled read's encoder, the same
    return ring, x


def _damped(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    w = math.sqrt(STIFFNESS / INERTIA)
    wd = w * math.sqrt(1.0 - ZETA**2)
    decay = np.exp(-ZETA * w * t)
    return decay * np.cos(wd * t), decay * np.sin(wd * t) * ZETA / math.sqrt(1.0 - ZETA**2), wd


def test_a_contact_steps_the_link_side_torque_by_j_x_ddot_and_the_old_reading_by_the_opposite_sign() -> None:
    f = 20.0 * LEVER  # Nm: 20 N on the 0.5 m lever
    steps = 60
    t = np.arange(1, steps + 1) * STEP_S
    cos, sin, wd = _damped(t)
    new, x = _step_response(True, 20.0, steps)
    old, _ = _step_response(False, 20.0, steps)
    # The link side: tau + J x'' (f at the onset, through zero near a quarter period, about -f at half of one).
    np.testing.assert_allclose(new, f * (cos - sin), atol=1e-9 * f)
    # The old reading: K (x - x_static), the ringing of the opposite sign (-f at the onset).
    np.testing.assert_allclose(old, -f * (cos + sin), atol=1e-9 * f)
    # The encoder reads the deflection x = (f / K)(1 - e^(-zeta w t)(cos + zeta' sin)): from 0, the static f / K
    # first reached at a quarter of the damped period, where the spring torque -K x has built up to -f.
    np.testing.assert_allclose(x, f / STIFFNESS * (1.0 - cos - sin), atol=1e-9 * f / STIFFNESS)
    quarter = math.pi / 2.0 / wd
    crossing = t[np.argmax(x >= f / STIFFNESS)]
    assert quarter <= crossing < quarter + STEP_S
    assert new[0] > 0.9 * f and old[0] < -0.9 * f  # the sign at the onset: +f link side, -f old


def test_a_link_at_rest_reads_nothing_of_the_modes() -> None:
    st = _contact_joint(True)
    q, dq = np.array([0.3]), np.array([0.0])
    ring = structure_step(st.args, np.zeros(BINS_PER_STEP), False, np.eye(3), True, q, dq, np.zeros((BINS_PER_STEP, 6)))
    assert ring[0] == 0.0 and np.array_equal(st.state.link_read, [[0.3], [0.0]])


@pytest.mark.parametrize("dq", [0.3, 2.0])  # the mesh tone below and above the joint's resonance (35.6 Hz)
def test_the_mesh_tone_reads_as_the_link_s_momentum_change_and_its_deflection(dq: float) -> None:
    """Steady state under the error ``e = a sin(W t + p)``: ``x = H e``, the torque reading ``J x'' = -J W^2 x``."""
    robot = SimpleNamespace(name="one-joint", dof=1, joint_elasticity_nm_per_rad=(STIFFNESS,))
    rings, xs, vs = {}, {}, {}
    for link_side in (True, False):
        st = Structure(
            StructureSpec(frequency_spread=0.0, gear_error=True, link_side_readings=link_side), robot, transmission=GEAR
        )
        k = float(GEAR.stiffness_at(np.array([0.0]))[0])
        st.reset(np.random.default_rng(3), np.array([0.2]), np.array([[INERTIA]]), np.zeros((6, 1)), np.array([0.0]))
        w = math.sqrt(k / INERTIA)
        steps = round((8.0 / (ZETA * w) + 0.5) / STEP_S)
        out, zero, dqa = np.zeros((BINS_PER_STEP, 6)), np.zeros(BINS_PER_STEP), np.array([dq])
        ring, x, v = np.empty(steps), np.empty(steps), np.empty(steps)
        for s in range(steps):
            q = np.array([0.2 + dq * (s + 1) * STEP_S])
            ring[s] = structure_step(st.args, zero, False, np.eye(3), False, q, dqa, out)[0]
            ql, dql = st.joint_readings(q, dqa)
            x[s], v[s] = ql[0] - q[0], dql[0] - dq
        tail = slice(steps - round(0.5 / STEP_S), steps)
        rings[link_side], xs[link_side], vs[link_side] = ring[tail], x[tail], v[tail]
    big_w = 2.0 * GEAR.gear_ratio * dq
    amp = float(np.max(np.abs(rings[True])))
    # The link side's torque less tau is J x'' = -J W^2 x in steady state (the sign and the size).
    np.testing.assert_allclose(rings[True], -INERTIA * big_w**2 * xs[True], atol=2e-3 * amp)
    # The old reading K (x - e) is its negative less the damping torque: old + new = -D x'.
    d = 2.0 * ZETA * math.sqrt(k * INERTIA)
    np.testing.assert_allclose(rings[False] + rings[True], -d * vs[True], atol=2e-3 * amp)
    assert np.all(xs[False] == 0.0)  # the old encoders read the rigid arm


def _panda_mesh_run(link_side: bool, seconds: float, speed_radps: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Joint 1 of the Panda turning at a constant speed (M(q) and g(q) do not depend on q1) under the error.

    The rigid arm's torque is its inverse dynamics (no external force); the readings are fed, noise-free, to
    the momentum observer. Returns the observer's residual per step (steps, 7), the readings' torque less the
    rigid torque, and the link side's largest damping torque ``|M Phi 2 zeta Omega eta'|``.
    """
    robot = ROBOTS["panda"]
    model = pin.buildModelFromXML(urdf_path(robot)[0])
    data = model.createData()
    q0 = np.array(robot.seed_q, dtype=float)
    mass = pin.crba(model, data, q0)
    mass = np.triu(mass) + np.triu(mass, 1).T
    gravity = pin.computeGeneralizedGravity(model, data, q0).copy()
    st = Structure(StructureSpec(frequency_spread=0.0, gear_error=True, link_side_readings=link_side), robot)
    st.reset(np.random.default_rng(4), q0, mass, np.zeros((6, 7)), gravity)
    observer = MomentumObserver("panda", gain_per_s=50.0, threshold_nm=1e3)
    steps = round(seconds / STEP_S)
    dq = np.zeros(7)
    dq[0] = speed_radps
    out, zero = np.zeros((BINS_PER_STEP, 6)), np.zeros(BINS_PER_STEP)
    residual, ripple = np.empty((steps, 7)), np.empty((steps, 7))
    damping = 0.0
    for s in range(steps):
        q = q0 + dq * (s + 1) * STEP_S
        tau = pin.rnea(model, data, q, dq, np.zeros(7)).copy()
        ring = structure_step(st.args, zero, False, np.eye(3), False, q, dq, out)
        ql, dql = st.joint_readings(q, dq)
        ripple[s] = ring
        observer.advance({"joint_pos": ql, "joint_vel": dql, "joint_torque": tau + ring}, {"time_s": (s + 1) * STEP_S})
        residual[s] = observer.residual
        if link_side:
            damping = max(damping, float(np.max(np.abs(st.state.link_damp @ st.state.mesh_state[:, 1]))))
    return residual, ripple, damping


def test_the_observer_fed_the_link_side_readings_sees_no_mesh_ripple_where_the_old_readings_show_it() -> None:
    seconds, speed = 1.5, 0.35  # the tone at 2 N dq = 70 rad/s (11 Hz), near the Panda's lowest joint modes
    tail = slice(round(0.5 / STEP_S), None)  # past the observer's start (1 / K_O = 20 ms) and the modes' transient
    new, ripple, damping = _panda_mesh_run(True, seconds, speed)
    old, old_ripple, _ = _panda_mesh_run(False, seconds, speed)
    old_amp = float(np.max(np.abs(old[tail])))
    assert old_amp > 0.5 * float(np.max(np.abs(old_ripple[tail])))  # the old residual carries the ripple
    assert float(np.max(np.abs(ripple[tail]))) > 0.05  # Nm: the link side's torque does ripple
    new_amp = float(np.max(np.abs(new[tail])))
    # The link side's residual: below the damping torque's size, a small fraction of the old one.
    assert new_amp < max(damping, 0.02 * old_amp)
    assert new_amp < 0.05 * old_amp


def test_the_link_side_is_the_default_the_old_readings_a_switch_and_both_are_validated() -> None:
    assert StructureSpec().link_side_readings
    assert Structure(StructureSpec(), ONE_JOINT).link_side
    with pytest.raises(ValueError, match="link_side_readings"):
        StructureSpec(link_side_readings="yes")
    q, dq = np.array([0.1]), np.array([0.2])
    st = Structure(StructureSpec(link_side_readings=False), ONE_JOINT)
    assert not st.link_side
    assert st.joint_readings(q, dq) == (q, dq)  # off: the rigid arm's state itself


def _world_readings(structure: StructureSpec, steps: int, control_dt_s: float = 1e-3) -> tuple[list, list]:
    """The Panda's world moving the tool at 0.2 m/s, noise-free joint sensors: readings and the expected ones.

    The first pair is the reset's reading (the arm at rest: the start's static deflection in the encoders).
    A control period above one world step takes the readings outside the compiled step.
    """
    from envs.world.impact_world import ImpactWorld
    from envs.world.sensors import JointSensorSpec

    exact = JointSensorSpec(
        torque_noise_nm=0.0, torque_bias_nm=0.0, velocity_noise_radps=0.0, position_resolution_rad=1e-12
    )
    world = ImpactWorld(ROBOTS["panda"], control_dt_s=control_dt_s, structure=structure, joint_sensors=exact)
    try:
        rng = np.random.default_rng(0)
        r = world.reset(world.start_configuration(np.array([0.45, 0.05, 0.35])), rng)
        q, dq = world.structure.joint_readings(world._q, world._dq)
        got, expected = [(r.joint_pos, r.joint_vel, r.joint_torque)], [(q, dq, world._tau, world._q)]
        twist = np.array([0.0, 0.2, 0.0, 0.0, 0.0, 0.0])
        for _ in range(steps):
            r = world.step(twist, rng)
            q, dq = world.structure.joint_readings(world._q, world._dq)
            got.append((r.joint_pos, r.joint_vel, r.joint_torque))
            expected.append((q, dq, world._tau + world.structure.ring_torque, world._q))
        return got, expected
    finally:
        world.close()


def test_the_world_reads_the_link_side_with_the_switch_and_the_rigid_arm_without() -> None:
    got, expected = _world_readings(StructureSpec(), 400)  # the defaults: the error on, the link side's readings
    deflection = 0.0
    for (q_m, dq_m, tau_m), (q, dq, tau, q_rigid) in zip(got, expected, strict=True):
        np.testing.assert_allclose(q_m, q, rtol=0, atol=4e-7)  # float32 readings
        np.testing.assert_allclose(dq_m, dq, rtol=0, atol=1e-7)
        np.testing.assert_allclose(tau_m, tau, rtol=2e-7, atol=1e-5)
        deflection = max(deflection, float(np.max(np.abs(q - q_rigid))))
    assert deflection > 5e-6  # rad: the modes' deflection is in the encoders' reading
    assert float(np.max(np.abs(expected[0][0] - expected[0][3]))) > 5e-6  # already at the reset, at rest
    got, expected = _world_readings(StructureSpec(gear_error=False, link_side_readings=False), 50)
    for (q_m, dq_m, _), (q, dq, _, q_rigid) in zip(got, expected, strict=True):
        np.testing.assert_array_equal(q, q_rigid)  # off: the encoders read the rigid arm's q
        np.testing.assert_allclose(q_m, q_rigid, rtol=0, atol=4e-7)
        np.testing.assert_allclose(dq_m, dq, rtol=0, atol=1e-7)


def test_the_readings_outside_the_compiled_step_are_the_link_side_s_too() -> None:
    got, expected = _world_readings(StructureSpec(), 100, control_dt_s=2e-3)
    for (q_m, dq_m, tau_m), (q, dq, tau, _) in zip(got, expected, strict=True):
        np.testing.assert_allclose(q_m, q, rtol=0, atol=4e-7)
        np.testing.assert_allclose(dq_m, dq, rtol=0, atol=1e-7)
        np.testing.assert_allclose(tau_m, tau, rtol=2e-7, atol=1e-5)

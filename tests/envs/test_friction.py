"""Joint friction (Gaz et al. 2019) against its closed form, and the iiwa's scaled model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.model.robots import ROBOTS
from envs.physics.friction import (
    FRICTION,
    IIWA_FRICTION,
    PANDA_FRICTION,
    GazFriction,
    check_friction_robot,
    gaz_friction_torque,
)


def _closed_form(dq: float, p1: float, p2: float, p3: float) -> float:
    return p1 / (1.0 + math.exp(-p2 * (dq + p3))) - p1 / (1.0 + math.exp(-p2 * p3))


@pytest.mark.parametrize("model", [PANDA_FRICTION, IIWA_FRICTION])
def test_zero_at_rest(model: GazFriction) -> None:
    np.testing.assert_array_equal(model.torque(np.zeros(7)), 0.0)
    out = np.full(7, np.nan)
    gaz_friction_torque(np.zeros(7), *model.arrays, out)
    np.testing.assert_array_equal(out, 0.0)


def test_values_at_a_few_speeds_match_the_closed_form() -> None:
    speeds = np.array([-1.0, -0.2, -0.01, 0.01, 0.05, 0.2, 1.0, 2.0])
    p1, p2, p3 = (np.asarray(x) for x in PANDA_FRICTION.arrays)
    for v in speeds:
        dq = np.full(7, v)
        got = PANDA_FRICTION.torque(dq)
        out = np.empty(7)
        gaz_friction_torque(dq, p1, p2, p3, out)
        want = [_closed_form(v, p1[i], p2[i], p3[i]) for i in range(7)]
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(out, want, rtol=1e-12, atol=1e-15)
    # Joint 4 at 0.5 rad/s, worked by hand: 1.2794 / (1 + e^-2.9975) - 1.2794 / (1 + e^-0.20234) = 0.5144 Nm.
    assert PANDA_FRICTION.torque(np.full(7, 0.5))[3] == pytest.approx(0.5144, abs=1e-4)


def test_shape_is_odd_ish_and_opposes_motion() -> None:
    v = np.linspace(0.01, 3.0, 50)[:, None] * np.ones(7)
    pos, neg = PANDA_FRICTION.torque(v), PANDA_FRICTION.torque(-v)
    assert np.all(pos > 0.0) and np.all(neg < 0.0)  # sign(tau_f) = sign(dq): it dissipates
    p1, p2, p3 = PANDA_FRICTION.arrays
    # Nearly odd: the asymmetry comes from the phi3 offset alone, bounded by phi1 |1 - 2 s0|, s0 = tau_f's offset term.
    s0 = 1.0 / (1.0 + np.exp(-p2 * p3))
    assert np.all(np.abs(pos + neg) <= p1 * np.abs(1.0 - 2.0 * s0) + 1e-12)
    assert np.all(np.abs(1.0 - 2.0 * s0) < 0.25)
    # Monotone in speed.
    assert np.all(np.diff(pos, axis=0) >= 0.0) and np.all(np.diff(pos[:10], axis=0) > 0.0)


def test_saturation_levels() -> None:
    p1, p2, p3 = PANDA_FRICTION.arrays
    s0 = 1.0 / (1.0 + np.exp(-p2 * p3))
    hi, lo = PANDA_FRICTION.saturation_nm()
    np.testing.assert_allclose(hi, p1 * (1.0 - s0))
    np.testing.assert_allclose(lo, -p1 * s0)
    np.testing.assert_allclose(hi - lo, p1)  # the sigmoid's full height is phi1
    np.testing.assert_allclose(PANDA_FRICTION.torque(np.full(7, 50.0)), hi, rtol=1e-12)
    np.testing.assert_allclose(PANDA_FRICTION.torque(np.full(7, -50.0)), lo, rtol=1e-12)
    assert np.all(np.isfinite(PANDA_FRICTION.torque(np.full(7, 1e6))))  # no overflow


def test_slope_at_rest() -> None:
    p1, p2, p3 = PANDA_FRICTION.arrays
    s0 = 1.0 / (1.0 + np.exp(-p2 * p3))
    eps = 1e-7
    slope = (PANDA_FRICTION.torque(np.full(7, eps)) - PANDA_FRICTION.torque(np.full(7, -eps))) / (2 * eps)
    np.testing.assert_allclose(slope, p1 * p2 * s0 * (1.0 - s0), rtol=1e-6)


def test_link_side_torque_is_the_sensor_torque_less_friction() -> None:
    tau_j = np.linspace(-5.0, 5.0, 7)
    dq = np.linspace(-1.0, 1.0, 7)
    np.testing.assert_allclose(
        PANDA_FRICTION.applied_link_torque(tau_j, dq), tau_j - PANDA_FRICTION.torque(dq), rtol=1e-15
    )


def test_iiwa_is_the_panda_scaled_by_the_torque_limits() -> None:
    ratio = np.asarray(ROBOTS["iiwa"].effort_limits_nm) / np.asarray(ROBOTS["panda"].effort_limits_nm)
    np.testing.assert_allclose(np.asarray(IIWA_FRICTION.phi1_nm) / np.asarray(PANDA_FRICTION.phi1_nm), ratio)
    assert IIWA_FRICTION.phi2_s_per_rad == PANDA_FRICTION.phi2_s_per_rad
    assert IIWA_FRICTION.phi3_radps == PANDA_FRICTION.phi3_radps
    # The xArm6 has no published friction identification: no model (its world runs friction-free).
    assert set(FRICTION) == {"panda", "iiwa"} and set(FRICTION) < set(ROBOTS)


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="equal"):
        GazFriction(phi1_nm=(1.0,), phi2_s_per_rad=(1.0, 2.0), phi3_radps=(0.0,))
    with pytest.raises(ValueError, match="phi2_s_per_rad"):
        GazFriction(phi1_nm=(1.0,), phi2_s_per_rad=(0.0,), phi3_radps=(0.0,))
    with pytest.raises(ValueError, match="6"):
        PANDA_FRICTION.torque(np.zeros(6))
    with pytest.raises(ValueError, match="ur5"):
        check_friction_robot("ur5")
    assert check_friction_robot("panda") is PANDA_FRICTION


# ---------------------------------------------------------------------- in the world
def _free_motion_residuals(robot: str, steps: int = 400) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A friction-free and a Gaz-model observer on the world's true joint state in free motion.

    Returns the last residuals of both observers, the closed-form residual of the friction-free one (its
    first-order response ``r' = K_O (tau_ext - r)`` to ``tau_ext = -tau_f(dq(t))``) and the last joint velocities.
    """
    from detection.observer import MomentumObserver
    from envs.world.impact_world import ImpactWorld

    world = ImpactWorld(ROBOTS[robot], control_dt_s=1e-3)
    try:
        q0 = world.start_configuration(np.array([0.45, 0.05, 0.35]))
        rng = np.random.default_rng(0)
        world.reset(q0, rng)
        plain = MomentumObserver(robot, gain_per_s=50.0, threshold_nm=100.0)
        modelled = MomentumObserver(robot, gain_per_s=50.0, threshold_nm=100.0, friction=FRICTION[robot].torque)
        twist = np.array([0.0, 0.12, -0.10, 0.0, 0.0, 0.0])
        expected = np.zeros(ROBOTS[robot].dof)
        for _ in range(steps):
            world.step(twist, rng)
            obs = {"joint_pos": world._q, "joint_vel": world._dq, "joint_torque": world._tau}
            info = {"time_s": world.time_s}
            plain.update(obs, info)
            modelled.update(obs, info)
            expected += 50.0 * 1e-3 * (-FRICTION[robot].torque(world._dq) - expected)
        return plain.residual.copy(), modelled.residual.copy(), expected, world._dq.copy()
    finally:
        world.close()


@pytest.mark.parametrize("robot", ["panda", "iiwa"])
def test_the_worlds_link_side_friction_is_gazs_torque_in_a_friction_free_residual(robot: str) -> None:
    # The link is driven by tau_J - tau_f(dq) and the sensor reads tau_J (docs/physics.md section 7.2), so a
    # friction-free observer on tau_J sees r = -tau_f(dq) in steady free motion, and one that subtracts
    # Gaz's model sees the observer's own error only (the same URDF, 1 kHz trapezoidal integration).
    plain, modelled, expected, dq = _free_motion_residuals(robot)
    tau_f = FRICTION[robot].torque(dq)
    assert np.max(np.abs(dq)) > 0.05  # the arm moves
    np.testing.assert_allclose(plain, expected, atol=0.01 + 0.05 * np.max(np.abs(tau_f)))
    assert np.max(np.abs(modelled)) < 0.01 + 0.05 * np.max(np.abs(tau_f))


def test_the_implicit_step_is_gazs_torque_in_steady_motion_and_stable_on_a_light_joint() -> None:
    rng = np.random.default_rng(4)
    a = rng.standard_normal((7, 7))
    mass = a @ a.T + 0.05 * np.eye(7)
    dq = rng.uniform(-0.6, 0.6, 7)
    tau_f = PANDA_FRICTION.torque(dq)
    steady = np.linalg.solve(mass, tau_f)  # the acceleration without friction that friction exactly balances
    tau = rng.standard_normal(7)
    out = PANDA_FRICTION.implicit_link_torque(tau, dq, steady, mass, 1e-3)
    np.testing.assert_allclose(tau - out, tau_f, rtol=1e-12, atol=1e-15)
    # One joint of 5e-4 kg m^2 near rest, nothing else acting: Gaz's model is a viscous term of slope c; its
    # implicit Euler step is v1 = v0 / (1 + c dt / I) (explicit: v1 = v0 (1 - c dt / I), which flips and grows).
    one = GazFriction(phi1_nm=(0.56489,), phi2_s_per_rad=(10.336,), phi3_radps=(0.0,))
    inertia, dt, v = 5e-4, 1e-3, 1e-4
    c = float(one.slope(np.array([v]))[0])
    applied = float(one.implicit_link_torque(np.zeros(1), np.array([v]), np.zeros(1), np.array([[inertia]]), dt)[0])
    v1 = v + dt * applied / inertia
    assert c * dt / inertia > 2.0  # the explicit step would diverge
    assert v1 == pytest.approx(v / (1.0 + c * dt / inertia), rel=1e-3)


def test_the_default_detector_observer_models_the_simulated_friction() -> None:
    from detection.observer import default_observer

    dq = np.full(7, 0.3)
    for robot in ("panda", "iiwa"):
        np.testing.assert_array_equal(default_observer(robot).friction(dq), FRICTION[robot].torque(dq))
    assert default_observer("xarm6").friction is None

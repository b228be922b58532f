"""The gears' kinematic error drives the elastic-joint modes (docs/physics.md section 7.3), against closed forms.

One elastic joint (inertia ``J``, stiffness ``K(tau)``, modal damping ``zeta``) with the displacement source
``e(q) = a sin(2 N q + phase)`` in series with its gear: ``J x'' + 2 zeta w J x' + K x = K e`` with
``w^2 = K / J``. At constant joint speed ``dq`` the source is a sine at ``W = 2 N dq`` and, in steady state,
the link deflection is ``x = H e`` with ``H = w^2 / (w^2 - W^2 + 2 i zeta w W)``; the link-side torque less
its static share is ``K (x - e)`` in the old readings (``link_side_readings=False``), of amplitude
``K a |H - 1|``, and the transmission's torque on the link ``J x''`` in the link side's (docs/physics.md
section 7.6), of amplitude ``J W^2 a |H|``; the IMU on a lever ``r`` feels ``r W^2 a |H|``.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from envs.physics.transmission import TRANSMISSIONS, JointTransmission
from envs.world.structure import Structure, StructureSpec, structure_step
from envs.world.timing import BIN_DT_S, BINS_PER_STEP

SPEC = StructureSpec(frequency_spread=0.0, gear_error=True, link_side_readings=False)  # the old readings
LINK_SIDE = StructureSpec(frequency_spread=0.0, gear_error=True)  # the link side's readings: the default
GEAR = JointTransmission(gear_sizes=(20,), gear_ratio=100.0, nominal_stiffness_nm_per_rad=(1.5e4,))
INERTIA = 0.3  # kg m^2: f_n = sqrt(K / J) / 2 pi, about 30 Hz free and 36 Hz on K3
LEVER = 0.5  # m: the IMU's distance from the joint axis
STEP_S = BINS_PER_STEP * BIN_DT_S
FREE, PRESSED = np.array([0.0]), np.array([40.0])  # joint torque: the gear on K1, and on K3 (T2 = 25 Nm)


def _joint(seed: int, tau: np.ndarray, q0: float = 0.2, spec: StructureSpec = SPEC) -> Structure:
    robot = SimpleNamespace(name="one-joint", dof=1, joint_elasticity_nm_per_rad=(1.5e4,))
    st = Structure(spec, robot, transmission=GEAR)
    jac_imu = np.zeros((6, 1))
    jac_imu[1, 0] = LEVER  # tangential velocity per rad/s (the sensor frame is the world frame here)
    jac_imu[5, 0] = 1.0
    st.reset(np.random.default_rng(seed), np.array([q0]), np.array([[INERTIA]]), jac_imu, tau)
    return st


def _run(st: Structure, dq: float, seconds: float, q0: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """Constant joint speed from ``q0``: the ring torque per step and the IMU's tangential input per bin."""
    steps = round(seconds / STEP_S)
    ring, imu = np.empty(steps), np.empty((steps, BINS_PER_STEP))
    out = np.zeros((BINS_PER_STEP, 6))
    zero, rot = np.zeros(BINS_PER_STEP), np.eye(3)
    dqa = np.array([dq])
    for s in range(steps):
        out[:] = 0.0
        q = np.array([q0 + dq * (s + 1) * STEP_S])
        ring[s] = structure_step(st.args, zero, False, rot, False, q, dqa, out)[0]
        imu[s] = out[:, 1]
    return ring, imu


def _tone(signal: np.ndarray, dt: float, omega: float) -> float:
    """Least-squares amplitude of the sine at ``omega`` (rad/s) in ``signal`` sampled every ``dt``."""
    t = np.arange(signal.size) * dt
    basis = np.column_stack([np.sin(omega * t), np.cos(omega * t), np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(basis, signal, rcond=None)
    return float(np.hypot(coef[0], coef[1]))


def _closed_form(k: float, omega: float) -> tuple[complex, float]:
    w = math.sqrt(k / INERTIA)
    z = SPEC.joint_damping_ratio
    h = w * w / (w * w - omega * omega + 2j * z * w * omega)
    return h, w


@pytest.mark.parametrize("dq", [0.3, -0.8, 2.0])  # source below, near (30-36 Hz at 2N dq = 1.9 rad/s) and above
def test_the_transmitted_mesh_torque_and_the_imu_follow_the_single_joint_transfer_function(dq: float) -> None:
    st = _joint(3, FREE)
    a = st.mesh_amplitude_rad[0]
    k = float(GEAR.stiffness_at(FREE)[0])
    omega = 2.0 * GEAR.gear_ratio * abs(dq)
    h, w = _closed_form(k, omega)
    settle = 8.0 / (SPEC.joint_damping_ratio * w)  # the start's transient decays by e^-8
    ring, imu = _run(st, dq, settle + 1.0)
    tail = ring.size - round(1.0 / STEP_S)
    np.testing.assert_allclose(_tone(ring[tail:], STEP_S, omega), k * a * abs(h - 1.0), rtol=2e-3)
    acc = imu[tail:].ravel()  # bins of 25 us, the first bin's midpoint half a bin in
    np.testing.assert_allclose(_tone(acc, BIN_DT_S, omega), LEVER * omega**2 * a * abs(h), rtol=2e-3)


@pytest.mark.parametrize("dq", [0.3, 2.0])
def test_the_link_side_reads_the_link_s_momentum_change_of_the_mesh_tone(dq: float) -> None:
    assert LINK_SIDE.link_side_readings
    st = _joint(3, FREE, spec=LINK_SIDE)
    a = st.mesh_amplitude_rad[0]
    k = float(GEAR.stiffness_at(FREE)[0])
    omega = 2.0 * GEAR.gear_ratio * abs(dq)
    h, w = _closed_form(k, omega)
    ring, imu = _run(st, dq, 8.0 / (SPEC.joint_damping_ratio * w) + 1.0)
    tail = ring.size - round(1.0 / STEP_S)
    np.testing.assert_allclose(_tone(ring[tail:], STEP_S, omega), INERTIA * omega**2 * a * abs(h), rtol=2e-3)
    acc = imu[tail:].ravel()  # the IMU as with the old readings
    np.testing.assert_allclose(_tone(acc, BIN_DT_S, omega), LEVER * omega**2 * a * abs(h), rtol=2e-3)


def test_the_tone_sits_at_twice_the_wave_generator_frequency() -> None:
    dq = -0.7
    st = _joint(5, PRESSED)
    ring, _ = _run(st, dq, 6.0)
    tail = ring[2000:]
    spec = np.abs(np.fft.rfft(tail * np.hanning(tail.size)))
    freqs = np.fft.rfftfreq(tail.size, STEP_S)
    expected = float(GEAR.mesh_frequency_hz(np.array([dq]))[0])  # 2 N |dq| / 2 pi, about 22.3 Hz
    assert abs(freqs[int(spec.argmax())] - expected) <= freqs[1]


@pytest.mark.parametrize("dq", [0.15, 0.5])
def test_a_pressed_joint_transmits_in_the_ratio_of_the_two_transfer_functions(dq: float) -> None:
    omega = 2.0 * GEAR.gear_ratio * dq
    amps = {}
    for name, tau in (("free", FREE), ("pressed", PRESSED)):
        st = _joint(11, tau)
        ring, _ = _run(st, dq, 4.0)
        amps[name] = _tone(ring[-1000:], STEP_S, omega)
    k_free, k_pressed = (float(GEAR.stiffness_at(t)[0]) for t in (FREE, PRESSED))
    assert k_pressed > 1.3 * k_free  # K1 -> K3 of the size-20 gear in series with the rest
    h_free, _ = _closed_form(k_free, omega)
    h_pressed, _ = _closed_form(k_pressed, omega)
    expected = k_pressed * abs(h_pressed - 1.0) / (k_free * abs(h_free - 1.0))
    np.testing.assert_allclose(amps["pressed"] / amps["free"], expected, rtol=5e-3)


def test_at_rest_nothing_rings_and_the_imu_feels_nothing() -> None:
    st = _joint(2, PRESSED)
    ring, imu = _run(st, 0.0, 0.2)
    assert np.max(np.abs(ring)) < 1e-12
    assert np.max(np.abs(imu)) < 1e-12
    assert st.mesh_driven and not st.joint_ringing


def test_the_errors_are_drawn_per_episode_from_the_seed_within_the_sourced_range() -> None:
    tr = TRANSMISSIONS["panda"]
    a, b = tr.draw_mesh(np.random.default_rng(7)), tr.draw_mesh(np.random.default_rng(7))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    c = tr.draw_mesh(np.random.default_rng(8))
    assert not np.array_equal(a[1], c[1])
    lo, hi = tr.mesh_error_range_rad
    assert np.all((a[0] >= lo) & (a[0] <= hi)) and np.all((a[1] >= 0.0) & (a[1] < 2.0 * math.pi))
    # The same seed gives the same torque trace; another seed another one.
    r1, _ = _run(_joint(4, FREE), 0.5, 0.3)
    r2, _ = _run(_joint(4, FREE), 0.5, 0.3)
    r3, _ = _run(_joint(9, FREE), 0.5, 0.3)
    np.testing.assert_array_equal(r1, r2)
    assert not np.allclose(r1, r3)


def test_a_bad_range_names_the_value() -> None:
    with pytest.raises(ValueError, match="mesh_error_range_rad"):
        JointTransmission(
            gear_sizes=(20,), gear_ratio=100.0, nominal_stiffness_nm_per_rad=(1.5e4,), mesh_error_range_rad=(1.0, 2.0)
        )


def _world_at_rest(structure: StructureSpec | None):
    from envs.model.robots import ROBOTS
    from envs.world.impact_world import ImpactWorld

    world = ImpactWorld(ROBOTS["panda"], control_dt_s=1e-3, structure=structure)
    world.reset(world.start_configuration(np.array([0.45, 0.05, 0.35])), np.random.default_rng(0))
    return world


def test_by_default_the_world_drives_the_error_from_the_start_and_drops_the_prior_meshing_tone() -> None:
    world = _world_at_rest(None)  # the defaults: on for a robot with a transmission model
    try:
        dof = world.robot.dof
        assert world.structure.mesh_driven and not world.structure.joint_ringing
        amp = world.sensing.drive.tones.amp_per_radps
        assert np.all(amp[:dof] == 0.0)  # meshing: the transmission model's, not the prior's
        assert np.all(amp[dof:] > 0.0)  # commutation stays
        lo, hi = TRANSMISSIONS["panda"].mesh_error_range_rad
        assert np.all((world.structure.mesh_amplitude_rad >= lo) & (world.structure.mesh_amplitude_rad <= hi))
    finally:
        world.close()


def test_with_the_error_off_the_prior_meshing_tone_stays() -> None:
    world = _world_at_rest(StructureSpec(gear_error=False))
    try:
        dof = world.robot.dof
        assert not world.structure.mesh_driven
        assert np.all(world.structure.mesh_amplitude_rad == 0.0)
        assert np.all(world.sensing.drive.tones.amp_per_radps[:dof] > 0.0)  # the prior's meshing tone
    finally:
        world.close()


def test_gear_error_must_be_a_bool_and_needs_a_transmission_model() -> None:
    with pytest.raises(ValueError, match="gear_error"):
        StructureSpec(gear_error="no")
    robot = SimpleNamespace(name="xarm6", dof=6, joint_elasticity_nm_per_rad=(1e4,) * 6)
    with pytest.raises(ValueError, match=r"'xarm6' has none.*panda"):
        Structure(StructureSpec(gear_error=True), robot)
    assert not Structure(StructureSpec(), robot).mesh_driven  # the default: off for a robot without one
    assert not Structure(StructureSpec(), robot).gear_error
    panda = SimpleNamespace(name="panda", dof=7, joint_elasticity_nm_per_rad=(1e4,) * 7)
    assert Structure(StructureSpec(), panda).gear_error  # the default: on for a robot with one

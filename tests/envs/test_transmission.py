"""Load-dependent strain-wave transmissions against the catalogue's three-segment law and the mesh frequency."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.model.robots import ROBOTS
from envs.physics.transmission import (
    CATALOGUE_STIFFNESS,
    TRANSMISSIONS,
    HarmonicDriveStiffness,
    JointTransmission,
    check_transmission_robot,
    hd_tangent_stiffness,
    hd_torque,
    mesh_error_rad,
)

GEARS = sorted(CATALOGUE_STIFFNESS)


@pytest.mark.parametrize("size", GEARS)
def test_segment_stiffnesses(size: int) -> None:
    g = CATALOGUE_STIFFNESS[size]
    p1, p2 = g.phi1_rad, g.phi2_rad
    for a, b, k in [
        (0.1 * p1, 0.9 * p1, g.k1_nm_per_rad),
        (p1 + 0.1 * (p2 - p1), p1 + 0.9 * (p2 - p1), g.k2_nm_per_rad),
    ]:
        assert (g.torque(b) - g.torque(a)) / (b - a) == pytest.approx(k, rel=1e-12)
    assert (g.torque(3.0 * p2) - g.torque(2.0 * p2)) / p2 == pytest.approx(g.k3_nm_per_rad, rel=1e-12)
    assert g.k1_nm_per_rad < g.k2_nm_per_rad < g.k3_nm_per_rad


@pytest.mark.parametrize("size", GEARS)
def test_torque_is_continuous_at_t1_and_t2(size: int) -> None:
    g = CATALOGUE_STIFFNESS[size]
    for phi, t in [(g.phi1_rad, g.t1_nm), (g.phi2_rad, g.t2_nm)]:
        assert float(g.torque(phi)) == pytest.approx(t, rel=1e-12)
        left, right = float(g.torque(phi * (1 - 1e-12))), float(g.torque(phi * (1 + 1e-12)))
        assert abs(right - left) < 1e-6 * t
    theta = np.linspace(-3.0 * g.phi2_rad, 3.0 * g.phi2_rad, 2001)
    np.testing.assert_allclose(g.deflection(g.torque(theta)), theta, atol=1e-15)
    np.testing.assert_allclose(g.torque(-theta), -g.torque(theta))


def test_catalogue_worked_example() -> None:
    # CHA manual section 4.2: size 32, T = 60 Nm -> 7.15e-4 rad (2.5 arcmin).
    assert float(CATALOGUE_STIFFNESS[32].deflection(60.0)) == pytest.approx(7.15e-4, abs=5e-7)


@pytest.mark.parametrize("size", GEARS)
def test_tangent_stiffness_is_monotone_in_torque(size: int) -> None:
    g = CATALOGUE_STIFFNESS[size]
    tau = np.linspace(0.0, 3.0 * g.t2_nm, 3001)
    k = g.tangent(tau)
    assert np.all(np.diff(k) >= 0.0)
    np.testing.assert_array_equal(g.tangent(-tau), k)
    assert k[0] == g.k1_nm_per_rad and k[-1] == g.k3_nm_per_rad
    sec = g.secant(tau)
    assert np.all(np.diff(sec) >= -1e-9) and np.all(sec <= k + 1e-9)  # the secant lags the tangent
    kernel = np.array([hd_tangent_stiffness(t, g.params) for t in tau])
    np.testing.assert_array_equal(kernel, k)
    theta = np.linspace(-2 * g.phi2_rad, 2 * g.phi2_rad, 101)
    np.testing.assert_allclose([hd_torque(t, g.params) for t in theta], g.torque(theta), rtol=1e-12)


@pytest.mark.parametrize("robot", ["panda", "iiwa"])
def test_joint_stiffness_follows_the_load(robot: str) -> None:
    tr = TRANSMISSIONS[robot]
    np.testing.assert_allclose(tr.nominal_stiffness_nm_per_rad, ROBOTS[robot].joint_elasticity_nm_per_rad)
    assert tr.gear_ratio == ROBOTS[robot].gear_ratio
    high = np.array([3.0 * g.t2_nm for g in tr.gears])
    np.testing.assert_allclose(tr.stiffness_at(high), tr.nominal_stiffness_nm_per_rad, rtol=1e-12)
    free = tr.stiffness_at(np.zeros(7))
    k1 = np.array([g.k1_nm_per_rad for g in tr.gears])
    np.testing.assert_allclose(free, 1.0 / (1.0 / k1 + 1.0 / tr.series_stiffness_nm_per_rad))
    assert np.all(free < np.asarray(tr.nominal_stiffness_nm_per_rad))
    loads = np.linspace(0.0, 1.0, 200)[:, None] * high
    k = tr.stiffness_at(loads)
    assert k.shape == (200, 7) and np.all(np.diff(k, axis=0) >= 0.0)


def test_kinematic_error_is_at_twice_the_wave_generator_frequency() -> None:
    tr = TRANSMISSIONS["panda"]
    fs, dur, dq = 2000.0, 10.0, 0.8  # rad/s at the joint
    t = np.arange(int(fs * dur)) / fs
    e = tr.mesh_error(dq * t, 0.3)
    spec = np.abs(np.fft.rfft(e * np.hanning(e.size)))
    f = np.fft.rfftfreq(e.size, 1.0 / fs)
    wave_generator_hz = tr.gear_ratio * dq / (2.0 * math.pi)
    assert f[np.argmax(spec)] == pytest.approx(2.0 * wave_generator_hz, abs=1.0 / dur)
    assert float(tr.mesh_frequency_hz(dq)) == pytest.approx(2.0 * wave_generator_hz)
    assert np.max(np.abs(e)) == pytest.approx(tr.mesh_error_rad, rel=1e-3)
    assert mesh_error_rad(0.1, tr.gear_ratio, tr.mesh_error_rad, 0.3) == pytest.approx(float(tr.mesh_error(0.1, 0.3)))


def test_mesh_torque_grows_with_the_load() -> None:
    tr = TRANSMISSIONS["panda"]
    q = np.full(7, math.pi / (4.0 * tr.gear_ratio))  # 2 N q = pi / 2: the error at its peak
    free = tr.mesh_torque(q, np.zeros(7), np.zeros(7))
    loaded = tr.mesh_torque(q, np.full(7, 30.0), np.zeros(7))
    np.testing.assert_allclose(free, tr.stiffness_at(np.zeros(7)) * tr.mesh_error_rad)
    assert np.all(loaded >= free) and np.any(loaded > free)


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="t1_nm"):
        HarmonicDriveStiffness(t1_nm=5.0, t2_nm=2.0, k1_nm_per_rad=1.0, k2_nm_per_rad=2.0, k3_nm_per_rad=3.0)
    with pytest.raises(ValueError, match="k1"):
        HarmonicDriveStiffness(t1_nm=1.0, t2_nm=2.0, k1_nm_per_rad=3.0, k2_nm_per_rad=2.0, k3_nm_per_rad=3.0)
    with pytest.raises(ValueError, match="99"):
        JointTransmission(gear_sizes=(99,), gear_ratio=100.0, nominal_stiffness_nm_per_rad=(1e3,))
    with pytest.raises(ValueError, match="K3"):
        JointTransmission(gear_sizes=(14,), gear_ratio=100.0, nominal_stiffness_nm_per_rad=(8e3,))
    with pytest.raises(ValueError, match="6"):
        TRANSMISSIONS["panda"].stiffness_at(np.zeros(6))
    with pytest.raises(ValueError, match="ur5"):
        check_transmission_robot("ur5")

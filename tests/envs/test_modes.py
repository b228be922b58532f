"""Structural modes: the generalised eigenproblem and the exact modal integration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.world.modes import ModalBank, elastic_joint_modes


def test_elastic_joint_modes_solve_k_x_equals_w2_m_x() -> None:
    rng = np.random.default_rng(0)
    a = rng.standard_normal((7, 7))
    m = a @ a.T + 7 * np.eye(7)
    k = rng.uniform(1e3, 2e4, 7)
    freqs, phi = elastic_joint_modes(m, k)
    w2 = (2 * math.pi * freqs) ** 2
    assert np.allclose(np.diag(k) @ phi, m @ phi * w2, rtol=1e-9, atol=1e-6)
    assert np.allclose(phi.T @ m @ phi, np.eye(7), atol=1e-9)
    assert np.all(np.diff(freqs) >= 0)


def test_modal_bank_impulse_response_is_the_damped_oscillator() -> None:
    f, zeta, h = 50.0, 0.05, 25e-6
    bank = ModalBank(np.array([f]), zeta, bin_dt_s=h)
    n = 40
    force = np.zeros(n)
    force[0] = 1.0 / h  # unit impulse in the first bin
    vel = [bank.step(force, np.ones(1))[1][:, 0]]
    for _ in range(99):
        vel.append(bank.step(np.zeros(n), np.ones(1))[1][:, 0])
    v = np.concatenate(vel)
    t = np.arange(1, v.size + 1) * h - h / 2  # the impulse is spread over the first bin: centred at h/2
    w = 2 * math.pi * f
    wd = w * math.sqrt(1 - zeta**2)
    # Velocity after a unit impulse: e^{-z w t} (cos wd t - z w / wd sin wd t).
    exact = np.exp(-zeta * w * t) * (np.cos(wd * t) - zeta * w / wd * np.sin(wd * t))
    assert np.abs(v[5:] - exact[5:]).max() < 2e-4


def test_sensor_projection_matches_the_modal_step() -> None:
    bank_a = ModalBank(np.array([30.0, 200.0]), 0.05, bin_dt_s=25e-6)
    bank_b = ModalBank(np.array([30.0, 200.0]), 0.05, bin_dt_s=25e-6)
    force = np.linspace(0, 100, 40)
    gain = np.array([0.5, -2.0])
    lin = np.array([[1.0, 0.0], [0.0, 2.0], [0.5, 0.5]])
    ang = np.array([[0.1, 0.0], [0.0, 0.0], [0.0, 0.3]])
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    acc, vel, _ = bank_a.step(force, gain)
    out = np.zeros((40, 6))
    largest = bank_b.step_into_sensor(force, gain, lin, ang, rot, out)
    assert np.allclose(out[:, :3], acc @ lin.T @ rot)
    assert np.allclose(out[:, 3:], vel @ ang.T @ rot)
    assert largest == pytest.approx(np.abs(acc @ lin.T @ rot).max())


def test_bad_modes_are_refused() -> None:
    with pytest.raises(ValueError, match="positive"):
        ModalBank(np.array([-1.0]), 0.1, bin_dt_s=1e-5)

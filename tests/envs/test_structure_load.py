"""The elastic-joint modes follow the joint-torque load (docs/physics.md section 7.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.model.robots import ROBOTS
from envs.physics.transmission import TRANSMISSIONS
from envs.world.structure import Structure, StructureSpec

SPEC = StructureSpec(frequency_spread=0.0, joint_modes_max_hz=1e4)


def _modes(robot: str, tau: np.ndarray | None) -> Structure:
    spec = ROBOTS[robot]
    st = Structure(SPEC, spec)
    st.draw_spread(np.random.default_rng(0))
    st.reset(np.random.default_rng(1))
    n = spec.dof
    # A diagonal mass matrix: each mode is one joint, f = sqrt(K(tau) / m) / 2 pi in closed form.
    masses = np.linspace(0.2, 2.0, n)
    st.start_contact(np.diag(masses), np.ones((3, n)), np.array([0.0, 0.0, 1.0]), np.ones((6, n)), joint_torque_nm=tau)
    return st


@pytest.mark.parametrize("robot", ["panda", "iiwa"])
def test_joint_modes_under_a_press_are_sqrt_k_of_the_load_over_m(robot: str) -> None:
    n = ROBOTS[robot].dof
    masses = np.linspace(0.2, 2.0, n)
    tr = TRANSMISSIONS[robot]
    for tau in (np.zeros(n), np.full(n, 10.0), np.full(n, 500.0)):
        st = _modes(robot, tau)
        k = tr.stiffness_at(tau)
        expected = np.sort(np.sqrt(k / masses) / (2.0 * math.pi))
        np.testing.assert_allclose(st.joint_modes.freqs_hz, expected, rtol=1e-10)
        np.testing.assert_allclose(st.contact_stiffness, k)
    # Under high load (every gear on K3) the joint has its nominal elasticity; near zero load it is softer,
    # so the mode shifts by sqrt(K(0) / K_nominal) (Tuttle & Seering's softening, CHA Table 50.4 values).
    free, pressed = _modes(robot, np.zeros(n)), _modes(robot, np.full(n, 500.0))
    np.testing.assert_allclose(pressed.contact_stiffness, ROBOTS[robot].joint_elasticity_nm_per_rad, rtol=1e-12)
    ratio = np.sort(free.joint_modes.freqs_hz) / np.sort(pressed.joint_modes.freqs_hz)
    assert np.all(ratio < 1.0)
    shift = np.sqrt(tr.stiffness_at(np.zeros(n)) / np.asarray(ROBOTS[robot].joint_elasticity_nm_per_rad))
    np.testing.assert_allclose(np.sort(ratio), np.sort(shift), rtol=1e-10)


def test_the_ringing_torque_uses_the_loaded_stiffness_and_no_load_keeps_the_constant_one() -> None:
    n = ROBOTS["panda"].dof
    tau = np.full(n, 10.0)
    st = _modes("panda", tau)
    k = TRANSMISSIONS["panda"].stiffness_at(tau)
    phi = st.state.joint_tau / k[:, None]  # joint_tau = K Phi
    masses = np.linspace(0.2, 2.0, n)
    np.testing.assert_allclose(phi.T @ np.diag(masses) @ phi, np.eye(n), atol=1e-9)  # mass-normalised shapes
    legacy = _modes("panda", None)
    np.testing.assert_allclose(legacy.contact_stiffness, ROBOTS["panda"].joint_elasticity_nm_per_rad)
    # A robot without a transmission model keeps its constant elasticity whatever the load.
    xarm = Structure(SPEC, ROBOTS["xarm6"])
    assert xarm.transmission is None

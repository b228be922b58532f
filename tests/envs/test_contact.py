"""The contact law and the impact subsystem against closed forms (ISO/TS 15066 Annex A, Hertz)."""

from __future__ import annotations

import math

import pytest

from envs.physics.contact import (
    HuntCrossley,
    damping_constant,
    effective_modulus,
    hertz_contact_time,
    hertz_stiffness,
    linear_half_period,
    linear_peak_force,
    power_law_contact_time,
)
from envs.physics.impact import TargetDynamics, ToolMount, simulate_impact
from envs.physics.materials import MATERIALS, sample_specimen

SPEEDS = (0.05, 0.25, 0.45)
PLATES = [name for name, m in MATERIALS.items() if not m.is_body]


@pytest.mark.parametrize("speed", SPEEDS)
@pytest.mark.parametrize(("mass", "stiffness"), [(2.0, 1e4), (0.6, 7.5e4), (4.0, 3e4)])
def test_linear_impact_matches_iso_annex_a(speed: float, mass: float, stiffness: float) -> None:
    law = HuntCrossley(stiffness=stiffness, exponent=1.0, restitution=1.0)
    r = simulate_impact(contact=law, target=TargetDynamics(), mass_kg=mass, speed_mps=speed, bin_dt_s=1e-5)
    assert r.peak_force_n == pytest.approx(linear_peak_force(speed, mass, stiffness), rel=2e-3)
    assert r.contact_duration_s == pytest.approx(linear_half_period(mass, stiffness), rel=2e-3)


@pytest.mark.parametrize("speed", SPEEDS)
def test_hertz_contact_time(speed: float) -> None:
    e_star = effective_modulus(210e9, 0.3, 210e9, 0.3)
    law = HuntCrossley(stiffness=hertz_stiffness(e_star, 0.025), exponent=1.5, restitution=1.0)
    r = simulate_impact(contact=law, target=TargetDynamics(), mass_kg=0.514, speed_mps=speed, bin_dt_s=1e-6)
    assert r.contact_duration_s == pytest.approx(hertz_contact_time(0.514, 0.025, e_star, speed), rel=0.01)
    assert r.rebound_speed_mps == pytest.approx(speed, rel=1e-4)


def test_power_law_contact_time_reduces_to_both_closed_forms() -> None:
    assert power_law_contact_time(2.0, 1e4, 1.0, 0.3) == pytest.approx(linear_half_period(2.0, 1e4), rel=1e-12)
    e_star = 1e11
    k = hertz_stiffness(e_star, 0.025)
    # 2.87 is Johnson's rounding of 2 * I(1.5) * (15/16)^(2/5) = 2.868...
    assert power_law_contact_time(1.0, k, 1.5, 0.2) == pytest.approx(
        hertz_contact_time(1.0, 0.025, e_star, 0.2), rel=2e-3
    )


@pytest.mark.parametrize("name", PLATES)
def test_restitution_is_the_configured_one_at_every_speed(name: str) -> None:
    material = MATERIALS[name]
    for e in (material.restitution_range[0], material.restitution, material.restitution_range[1]):
        law = HuntCrossley(stiffness=material.stiffness, exponent=material.exponent, restitution=e)
        for speed in SPEEDS:
            r = simulate_impact(contact=law, target=TargetDynamics(), mass_kg=2.0, speed_mps=speed, bin_dt_s=5e-6)
            assert r.rebound_speed_mps / speed == pytest.approx(e, abs=2e-3), (name, e, speed)


def test_damping_constant_is_exact_energy_balance() -> None:
    for e in (0.15, 0.3, 0.6, 0.9):
        c = damping_constant(e)
        assert (c - math.log1p(c)) == pytest.approx(-c * e - math.log1p(-c * e), rel=1e-9)
    assert damping_constant(1.0) == 0.0


@pytest.mark.parametrize("name", list(MATERIALS))
@pytest.mark.parametrize("speed", SPEEDS)
def test_no_contact_creates_energy(name: str, speed: float) -> None:
    material = MATERIALS[name]
    target = TargetDynamics.for_specimen(sample_specimen(material, None))
    mount = ToolMount(tool_mass_kg=0.644, mount_freq_hz=500.0)
    r = simulate_impact(
        contact=material.nominal_contact, target=target, mass_kg=2.5, speed_mps=speed, mount=mount, bin_dt_s=5e-6
    )
    assert r.peak_force_n > 0.0 and r.force_n.min() >= 0.0  # a contact pushes, never pulls
    assert abs(r.rebound_speed_mps) <= speed * (1.0 + 1e-6)


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"stiffness": -1.0, "exponent": 1.5, "restitution": 0.5}, "stiffness"),
        ({"stiffness": 1.0, "exponent": 7.0, "restitution": 0.5}, "exponent"),
        ({"stiffness": 1.0, "exponent": 1.5, "restitution": 1.5}, "restitution"),
    ],
)
def test_bad_contact_parameters_are_refused(kwargs: dict, word: str) -> None:
    with pytest.raises(ValueError, match=word):
        HuntCrossley(**kwargs)

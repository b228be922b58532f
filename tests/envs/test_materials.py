"""Materials, specimens and the PRMS-like body surrogates against ISO/TS 15066 Annex A."""

from __future__ import annotations

import numpy as np
import pytest

from envs.physics.contact import linear_peak_force, reduced_mass
from envs.physics.impact import ImpactSubsystem, TargetDynamics, ToolMount, simulate_impact
from envs.physics.materials import BODY_REGIONS, MATERIALS, check_material, sample_specimen


def _surrogate(name: str) -> TargetDynamics:
    return TargetDynamics.for_specimen(sample_specimen(MATERIALS[name], None))


@pytest.mark.parametrize("region", BODY_REGIONS)
@pytest.mark.parametrize("robot_mass", [1.0, 2.0, 4.0])
@pytest.mark.parametrize("speed", [0.1, 0.25, 0.45])
def test_prms_peak_force_matches_iso_transient_formula(region: str, robot_mass: float, speed: float) -> None:
    body = MATERIALS[region].body
    expected = linear_peak_force(speed, reduced_mass(robot_mass, body.mass_kg), body.stiffness_n_per_m)
    r = simulate_impact(
        contact=MATERIALS[region].nominal_contact,
        target=_surrogate(region),
        mass_kg=robot_mass,
        speed_mps=speed,
        bin_dt_s=1e-5,
    )
    assert r.peak_force_n == pytest.approx(expected, rel=0.15)
    assert r.peak_force_n < body.transient_limit_n


def test_iso_table_values() -> None:
    # ISO/TS 15066 Table A.3 (k in N/mm, m_H in kg) and Table A.2 transient limits.
    expected = {"hand": (75, 0.6, 280), "lower_arm": (40, 2.0, 320), "upper_arm": (30, 3.0, 300)}
    for name, (k, m, f) in expected.items():
        b = MATERIALS[name].body
        assert (b.stiffness_n_per_m / 1e3, b.mass_kg, b.transient_limit_n) == (k, m, f)


def test_specimens_stay_in_their_ranges_and_vary() -> None:
    rng = np.random.default_rng(0)
    for material in MATERIALS.values():
        draws = [sample_specimen(material, rng) for _ in range(50)]
        ks = np.array([d.contact.stiffness for d in draws]) / material.stiffness
        es = np.array([d.contact.restitution for d in draws])
        lo, hi = material.stiffness_factor_range
        assert ks.min() >= lo - 1e-12 and ks.max() <= hi + 1e-12 and ks.std() > 0
        assert es.min() >= material.restitution_range[0] and es.max() <= material.restitution_range[1]
    nominal = sample_specimen(MATERIALS["metal"], None)
    assert nominal.contact.stiffness == MATERIALS["metal"].stiffness


def test_unknown_material_names_the_allowed_ones() -> None:
    with pytest.raises(ValueError, match=r"'glass'.*foam, cardboard, wood, metal, plastic, hand"):
        check_material("glass")
    assert check_material("none") == "none"
    with pytest.raises(ValueError, match="none"):
        check_material("none", allow_none=False)


PANELS = [name for name, m in MATERIALS.items() if m.panel is not None]


def test_box_walls_are_panels_and_the_rest_are_not() -> None:
    assert PANELS == ["cardboard", "plastic"]
    assert TargetDynamics.for_specimen(sample_specimen(MATERIALS["wood"], None)).is_fixed


def test_panel_specimens_ring_within_their_documented_range() -> None:
    rng = np.random.default_rng(1)
    for name in PANELS:
        panel = MATERIALS[name].panel
        draws = [sample_specimen(MATERIALS[name], rng) for _ in range(200)]
        freqs = np.array([d.panel_freq_hz for d in draws])
        ks = np.array([d.panel_stiffness_n_per_m for d in draws]) / panel.stiffness_n_per_m
        zetas = np.array([d.panel_damping_ratio for d in draws])
        assert panel.freq_range_hz[0] - 1e-9 <= freqs.min() and freqs.max() <= panel.freq_range_hz[1] + 1e-9
        assert freqs.std() > 0 and ks.std() > 0
        lo, hi = panel.stiffness_factor_range
        assert ks.min() >= lo - 1e-12 and ks.max() <= hi + 1e-12
        assert zetas.min() >= panel.damping_ratio_range[0] and zetas.max() <= panel.damping_ratio_range[1]
    nominal = sample_specimen(MATERIALS["plastic"], None)
    assert nominal.panel_freq_hz == pytest.approx(50.0)
    assert nominal.panel_stiffness_n_per_m == MATERIALS["plastic"].panel.stiffness_n_per_m


@pytest.mark.parametrize("name", ["cardboard", "plastic"])
def test_a_released_panel_rings_at_its_damped_frequency_and_decays(name: str) -> None:
    """The integrator's free wall: zero crossings give f sqrt(1 - z^2); peaks decay as exp(-z w t)."""
    specimen = sample_specimen(MATERIALS[name], None)
    target = TargetDynamics.for_specimen(specimen)
    sub = ImpactSubsystem(contact=specimen.contact, target=target, mount=ToolMount(tool_mass_kg=0.6))
    sub.reset()
    sub.state.w_face = 1e-3
    dt, n = 1e-3, 400
    w = np.empty(n)
    for i in range(n):
        sub.relax_target(40)  # 40 bins of 25 us
        w[i] = sub.state.w_face
    zeta, f = specimen.panel_damping_ratio, specimen.panel_freq_hz
    crossings = np.flatnonzero(np.diff(np.sign(w)) != 0)
    measured = (crossings.size - 1) / (2.0 * (crossings[-1] - crossings[0]) * dt)
    assert measured == pytest.approx(f * np.sqrt(1.0 - zeta**2), rel=0.03)
    t_half = crossings[2] * dt
    envelope = np.abs(w[crossings[-3] : crossings[-1]]).max()
    assert envelope < 1e-3 * np.exp(-zeta * 2 * np.pi * f * (crossings[-3] * dt - t_half)) * 1.2


def test_a_plastic_wall_tap_chatters_and_a_fixed_plate_does_not() -> None:
    """A light tap on the PP wall: the face is kicked away and returns, so the contact breaks and re-forms."""
    specimen = sample_specimen(MATERIALS["plastic"], None)

    def contacts(target: TargetDynamics) -> int:
        r = simulate_impact(contact=specimen.contact, target=target, mass_kg=2.0, speed_mps=0.1, bin_dt_s=5e-6)
        touching = (r.force_n > 0.0).astype(int)
        return int(np.count_nonzero(np.diff(touching) == 1)) + int(touching[0])

    assert contacts(TargetDynamics.for_specimen(specimen)) >= 2
    assert contacts(TargetDynamics()) == 1


@pytest.mark.parametrize("name", ["cardboard", "plastic"])
def test_a_wall_yields_more_than_its_local_contact_on_a_rigid_backing(name: str) -> None:
    specimen = sample_specimen(MATERIALS[name], None)
    kwargs = {"contact": specimen.contact, "mass_kg": 2.0, "speed_mps": 0.2, "bin_dt_s": 5e-6}
    wall = simulate_impact(target=TargetDynamics.for_specimen(specimen), **kwargs)
    backed = simulate_impact(target=TargetDynamics(), **kwargs)
    assert wall.peak_force_n < backed.peak_force_n
    assert wall.contact_duration_s > backed.contact_duration_s

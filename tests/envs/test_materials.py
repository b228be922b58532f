"""Materials, specimens and the PRMS-like body surrogates against ISO/TS 15066 Annex A."""

from __future__ import annotations

import numpy as np
import pytest

from envs.contact import linear_peak_force, reduced_mass
from envs.impact import TargetDynamics, simulate_impact
from envs.materials import BODY_REGIONS, MATERIALS, check_material, sample_specimen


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

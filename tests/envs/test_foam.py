"""Foam as a cellular solid against closed forms: Winkler integrals, densification, hysteresis, thickness modes."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
from scipy.integrate import quad

from envs.physics.foam import FOAM_RANGES, FoamLayer, FoamSpec, foam_substep, sample_foam

H, R, E, RHO = 0.05, 0.025, 50e3, 30.0


def _linear(profile: str) -> FoamLayer:
    return FoamLayer(FoamSpec(profile=profile, hysteresis_loss=0.0, loss_factor=0.0), linear_elastic=True)


@cache
def _layer(profile: str = "sphere", loss: float = 0.45) -> FoamLayer:
    """A nominal layer (shared: the tests that mutate a layer's state build their own)."""
    return FoamLayer(FoamSpec(profile=profile, hysteresis_loss=loss))


def test_linear_winkler_paraboloid_is_todays_law_exactly() -> None:
    layer = _linear("paraboloid")
    d = np.linspace(1e-4, 0.045, 40)
    f, k = layer.static_force(d)
    np.testing.assert_allclose(f, math.pi * R * E / H * d**2, rtol=1e-9)
    np.testing.assert_allclose(k, 2.0 * math.pi * R * E / H * d, rtol=1e-9)


def test_avalle_law_tends_to_the_linear_law_at_small_strain() -> None:
    layer = _layer("paraboloid")
    d = np.array([2e-5, 4e-5])
    dev = layer.static_force(d)[0] / (math.pi * R * E / H * d**2) - 1.0
    assert abs(dev[0]) < 3e-3
    assert dev[1] == pytest.approx(2.0 * dev[0], rel=0.02)  # the deviation is first order in the strain


@pytest.mark.parametrize("profile", ["paraboloid", "sphere"])
@pytest.mark.parametrize("delta", [0.002, 0.02, 0.03, 0.045])
def test_closed_form_equals_the_winkler_integral(profile: str, delta: float) -> None:
    layer = _layer(profile)
    spec = layer.spec
    if profile == "paraboloid":
        a, z = math.sqrt(2.0 * R * delta), lambda r: r * r / (2.0 * R)
    else:
        a, z = (math.sqrt(2.0 * R * delta - delta**2) if delta < R else R), lambda r: R - math.sqrt(R * R - r * r)
    ref = quad(lambda r: float(spec.stress((delta - z(r)) / H)) * 2.0 * math.pi * r, 0.0, a, epsrel=1e-11, limit=200)
    assert layer.static_force(delta)[0][0] == pytest.approx(ref[0], rel=1e-8)


def test_flat_punch_is_area_times_stress() -> None:
    layer = _layer("flat")
    d = np.array([0.005, 0.02, 0.04])
    np.testing.assert_allclose(layer.static_force(d)[0], math.pi * R**2 * layer.spec.stress(d / H), rtol=1e-8)


def test_sphere_and_paraboloid_agree_for_shallow_presses() -> None:
    f_p = _layer("paraboloid").static_force(5e-4)[0][0]
    f_s = _layer("sphere").static_force(5e-4)[0][0]
    assert f_s == pytest.approx(f_p, rel=5e-4 / R)


@pytest.mark.parametrize("profile", ["paraboloid", "sphere"])
def test_densification_makes_the_force_rise_steeply(profile: str) -> None:
    layer = _layer(profile)
    e_d = layer.spec.densification_strain
    k_plateau, k_dense = layer.static_force(np.array([0.4, e_d + 0.2]) * H)[1]
    assert k_dense > 10.0 * k_plateau
    # The stress itself: past the densification strain its slope is far above the plateau's and the
    # linear-elastic modulus.
    e = np.array([0.4, e_d + 0.1])
    slope = (layer.spec.stress(e + 1e-6) - layer.spec.stress(e - 1e-6)) / 2e-6
    assert slope[1] > 20.0 * slope[0] and slope[1] > E
    assert layer.spec.stress(e_d) == pytest.approx(2.0 * layer.spec.plateau_pa, rel=0.01)


@pytest.mark.parametrize("loss", [0.3, 0.45, 0.6])
@pytest.mark.parametrize("strain_max", [0.1, 0.5, 0.8, 0.95])
def test_hysteresis_loop_loses_the_stated_fraction(loss: float, strain_max: float) -> None:
    layer = _layer("sphere", loss)
    up = np.linspace(0.0, strain_max * H, 4001)
    path = np.concatenate([up, up[::-1]])
    f = layer.quasi_static_path(path)
    f_up, f_down = f[: up.size], f[up.size :][::-1]
    w_load, w_back = np.trapezoid(f_up, up), np.trapezoid(f_down, up)
    assert 1.0 - w_back / w_load == pytest.approx(loss, abs=5e-3)
    assert 0.3 - 5e-3 <= 1.0 - w_back / w_load <= 0.6 + 5e-3
    assert np.all(f_down <= f_up + 1e-9)  # unloading below loading
    assert f_down[-1] == pytest.approx(f_up[-1], rel=1e-9)  # continuous at the turning point
    assert w_back < w_load


def test_partial_unloading_and_reloading_stay_below_the_loading_curve() -> None:
    layer = FoamLayer(FoamSpec())
    d = np.concatenate([np.linspace(0, 0.03, 500), np.linspace(0.03, 0.01, 300), np.linspace(0.01, 0.04, 600)])
    f = layer.quasi_static_path(d)
    virgin = layer.static_force(d)[0]
    assert np.all(f <= virgin + 1e-9)
    assert f[-1] == pytest.approx(virgin[-1], rel=1e-9)  # back on the loading curve past the old maximum


@pytest.mark.parametrize(("mass", "speed"), [(0.514, 0.05), (2.0, 0.25), (2.0, 0.45)])
def test_impact_never_returns_more_energy_than_it_took(mass: float, speed: float) -> None:
    spec = FoamSpec(hysteresis_loss=0.45, loss_factor=0.01)
    r = FoamLayer(spec).simulate_impact(mass_kg=mass, speed_mps=speed, dt_s=5e-6)
    e = r.rebound_speed_mps / speed
    assert 0.0 < e < 1.0
    # Rate-independent loop, light layer: the energy returned is (1 - loss) of what was stored.
    assert e == pytest.approx(math.sqrt(1.0 - spec.hysteresis_loss), abs=0.03)
    lossy = FoamLayer(FoamSpec(hysteresis_loss=0.45, loss_factor=0.5)).simulate_impact(
        mass_kg=mass, speed_mps=speed, dt_s=5e-6
    )
    assert lossy.rebound_speed_mps < r.rebound_speed_mps


def _ring(layer: FoamLayer, delta: float, w0: float, n: int, dt: float) -> np.ndarray:
    layer.reset()
    layer.state[0] = w0
    w = np.empty(n)
    for i in range(n):
        foam_substep(layer.state, delta, 0.0, dt, layer.params, layer.tables, layer.loss_exponents)
        w[i] = layer.state[0]
    return w


def _frequency(x: np.ndarray, dt: float) -> float:
    x = x - x.mean()
    up = np.flatnonzero((x[:-1] < 0.0) & (x[1:] >= 0.0))
    t = (up - x[up] / (x[up + 1] - x[up])) * dt  # interpolated upward zero crossings
    return (len(t) - 1) / (t[-1] - t[0])


@pytest.mark.parametrize("profile", ["paraboloid", "sphere", "flat"])
def test_clamped_thickness_mode_is_c_over_2h(profile: str) -> None:
    layer = _linear(profile)
    d0 = 0.002
    dt = 2e-6
    w = _ring(layer, d0, 0.75 * d0 * (1.0 + 1e-4), 25_000, dt)
    assert _frequency(w, dt) == pytest.approx(math.sqrt(E / RHO) / (2.0 * H), rel=2e-3)
    assert layer.spec.clamped_mode_hz == pytest.approx(math.sqrt(E / RHO) / (2.0 * H))


def test_free_thickness_mode_is_c_over_4h() -> None:
    layer = _linear("flat")
    dt = 2e-6
    w = _ring(layer, -1.0, 1e-5, 50_000, dt)
    assert _frequency(w, dt) == pytest.approx(math.sqrt(E / RHO) / (4.0 * H), rel=2e-3)
    assert layer.spec.free_mode_hz == pytest.approx(204.1, abs=0.1)


def test_free_thickness_mode_has_the_stated_loss_factor() -> None:
    eta = 0.2
    layer = FoamLayer(FoamSpec(profile="flat", hysteresis_loss=0.0, loss_factor=eta), linear_elastic=True)
    dt = 2e-6
    w = _ring(layer, -1.0, 1e-5, 20_000, dt)
    peaks = np.flatnonzero((w[1:-1] > w[:-2]) & (w[1:-1] >= w[2:])) + 1
    decrement = np.log(w[peaks[0]] / w[peaks[1]])
    zeta = decrement / math.sqrt(4.0 * math.pi**2 + decrement**2)
    assert zeta == pytest.approx(eta / 2.0, rel=0.03)


def test_substep_bound_resolves_the_stiffest_mode() -> None:
    layer = FoamLayer(FoamSpec())
    dt = layer.substep_bound_s()
    fine = layer.simulate_impact(mass_kg=2.0, speed_mps=0.45, dt_s=1e-6)
    coarse = layer.simulate_impact(mass_kg=2.0, speed_mps=0.45, dt_s=dt)
    assert 1e-6 < dt < 1e-4
    assert coarse.peak_force_n == pytest.approx(fine.peak_force_n, rel=0.02)


def test_press_depth_inverts_the_loading_curve() -> None:
    layer = FoamLayer(FoamSpec())
    d = layer.press_depth_m(20.0)
    assert layer.static_force(d)[0][0] == pytest.approx(20.0, rel=1e-9)


def test_sample_foam_stays_in_its_ranges() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        spec = sample_foam(rng)
        for name, (lo, hi) in FOAM_RANGES.items():
            assert lo <= getattr(spec, name) <= hi


@pytest.mark.parametrize(
    ("kw", "word"),
    [
        ({"profile": "cube"}, "cube"),
        ({"thickness_m": 0.0}, "thickness_m"),
        ({"densification_strain": 1.2}, "1.2"),
        ({"hysteresis_loss": 1.0}, "hysteresis_loss"),
        ({"solid_strain": 0.5}, "solid_strain"),
    ],
)
def test_bad_foam_is_refused(kw: dict[str, object], word: str) -> None:
    with pytest.raises(ValueError, match=word):
        FoamSpec(**kw)


# ---------------------------------------------------------------------- the layer in the impact subsystem
def _foam_subsystem(spec: FoamSpec | None = None, mass: float = 2.0):
    from envs.physics.impact import ImpactSubsystem, TargetDynamics, ToolMount
    from envs.physics.materials import foam_equivalent_contact

    spec = spec or FoamSpec()
    return ImpactSubsystem(
        contact=foam_equivalent_contact(spec),
        target=TargetDynamics(),
        mount=ToolMount(tool_mass_kg=mass, mount_freq_hz=None),
        foam=spec,
    )


def test_a_slow_press_in_the_subsystem_follows_the_layers_static_law() -> None:
    # A 2 kg tool resting on the foam, pushed by 10, 30 then 60 N, each held 0.8 s, through a viscous drag
    # (60 N s/m, as a controller's damping: it does not move a static equilibrium, it only stops the tool
    # ringing on the layer). At the end of each hold the depth is the loading curve's depth at the push
    # (FoamLayer.press_depth_m, the Winkler integral of Avalle's law) and the contact force is the push.
    mass, n_bins = 2.0, 40
    sub = _foam_subsystem(mass=mass)
    sub.reset(s_arm_m=0.0, v_arm_mps=0.0)
    st, layer = sub.state, _layer()
    assert sub.foam.substep_bound_s() == pytest.approx(layer.substep_bound_s())
    for push in (10.0, 30.0, 60.0):
        for _ in range(800):
            out = sub.step(
                n_bins=n_bins,
                s_arm_m=st.s_arm,
                v_arm_mps=st.v_arm,
                reflected_mass_kg=mass,
                free_acc_mps2=(push - 60.0 * st.v_arm) / mass,
            )
        assert st.s_arm == pytest.approx(layer.press_depth_m(push), rel=0.01)
        assert out.force_n.mean() == pytest.approx(push, rel=0.01)


@pytest.mark.parametrize("speed", [0.1, 0.25, 0.45])
def test_impact_in_the_subsystem_loses_at_least_the_hysteresis(speed: float) -> None:
    # Returned work <= (1 - psi) of the loading work (the layer's dampers only take more), so the rebound
    # speed is at most sqrt(1 - psi) of the approach: no contact creates energy. The lumped layer's
    # dampers take little at these speeds: e stays within 0.03 of the bound.
    from envs.physics.impact import TargetDynamics, simulate_impact
    from envs.physics.materials import foam_equivalent_contact

    spec = FoamSpec()
    r = simulate_impact(
        contact=foam_equivalent_contact(spec), target=TargetDynamics(), mass_kg=2.0, speed_mps=speed, foam=spec
    )
    bound = math.sqrt(1.0 - spec.hysteresis_loss)
    assert bound - 0.03 < r.rebound_speed_mps / speed <= bound
    # The same impact as the standalone layer's (its own loop, a free mass): peak force within 0.5 %.
    alone = FoamLayer(spec).simulate_impact(mass_kg=2.0, speed_mps=speed)
    assert r.peak_force_n == pytest.approx(alone.peak_force_n, rel=5e-3)


def test_foam_specimens_draw_the_layer_in_its_ranges() -> None:
    from envs.physics.impact import ImpactSubsystem
    from envs.physics.materials import MATERIALS, sample_specimen

    rng = np.random.default_rng(3)
    for _ in range(20):
        sp = sample_specimen(MATERIALS["foam"], rng)
        for name, (lo, hi) in FOAM_RANGES.items():
            assert lo <= getattr(sp.foam, name) <= hi
        assert sp.contact.stiffness == pytest.approx(math.pi * R * sp.foam.modulus_pa / sp.foam.thickness_m)
        assert sp.contact.restitution == pytest.approx(math.sqrt(1.0 - sp.foam.hysteresis_loss))
    assert sample_specimen(MATERIALS["foam"], None).foam == FoamSpec()
    from envs.physics.impact import TargetDynamics, ToolMount

    with pytest.raises(ValueError, match="fixed target"):
        ImpactSubsystem(
            contact=sp.contact,
            target=TargetDynamics.panel(stiffness_n_per_m=1e4, modal_mass_kg=0.1, damping_ratio=0.1),
            mount=ToolMount(tool_mass_kg=1.0),
            foam=sp.foam,
        )

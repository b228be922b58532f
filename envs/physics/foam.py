"""Foam as a cellular solid: a finite layer under the tool, with its three regimes, hysteresis and mass.

The stress-strain law of the foam is Avalle, Belingardi & Montanini (Int. J. Impact Eng. 25(5):455-472,
2001), fitted across the three regimes of an elastomeric open-cell foam (Gibson & Ashby, *Cellular
Solids*, 2nd ed. 1997, ch. 5):

``sigma(eps) = A (1 - exp(-(E/A) eps (1 - eps)^m)) + B (eps / (1 - eps))^n``

linear-elastic (``sigma ~ E eps``) to about ``A/E`` strain, a plateau at about ``A`` (elastic buckling
of the cell edges), then densification, the stress rising without bound as ``eps -> 1``. Here ``A``
is the plateau stress, ``A = plateau_to_modulus * E`` (Gibson & Ashby eqs. 5.6 and 5.11: ``E* ~
E_s (rho*/rho_s)^2`` and ``sigma_el* ~ 0.05 E_s (rho*/rho_s)^2``, so ``A/E ~ 0.05``), and ``B`` is set
so that the densification term equals the plateau at the densification strain ``eps_D``.

**Winkler layer.** Under a tool of profile ``z(r)`` (its height above its lowest point at radius
``r``) pressed ``delta`` into a layer of thickness ``h``, every column is strained uniformly through
the thickness, ``eps(r) = (delta - z(r)) / h``, and ``F(delta) = int sigma(eps(r)) 2 pi r dr`` over the
contact. With the cumulative integrals ``S(x) = int_0^x sigma`` and ``T(x) = int_0^x eps sigma`` this
is exact in closed form for each profile (``eps_p = delta/h``, the pole strain):

* ``"paraboloid"`` (``z = r^2 / 2R``, docs/physics.md section 7.1): ``F = 2 pi R h S(eps_p)``; ``sigma = E eps``
  gives today's ``F = (pi R E / h) delta^2``.
* ``"sphere"`` (the real sphere, ``z = R - sqrt(R^2 - r^2)``, contact radius at most ``R``):
  ``F = 2 pi h [(R - delta)(S(eps_p) - S(eps_0)) + h (T(eps_p) - T(eps_0))]``,
  ``eps_0 = max(0, (delta - R)/h)``; equal to the paraboloid to ``O(delta/R)``.
* ``"flat"`` (a flat punch of radius ``R``): ``F = pi R^2 sigma(eps_p)``.

``S`` and ``T`` are tabulated once per foam (composite Simpson on a fine grid, about 1e-10 relative)
and read back by cubic Hermite interpolation with their exact derivatives (``sigma`` and
``eps sigma``), so the compiled kernel evaluates ``F`` and its tangent in a few dozen flops.

**Hysteresis** (docs/physics.md section 7.1 [R]: flexible PU foams lose 30-60 % of the loading work per
compression cycle, unloading below loading). Rate-independent, per contact: loading follows ``F``;
after the largest deflection ``delta_max`` of the contact, unloading and reloading follow
``F(delta) (delta / delta_max)^k``, below the loading curve, steeper at the turning point, and zero at
zero deflection. ``k`` is solved per ``delta_max`` (tabulated) so that the cycle ``0 -> delta_max -> 0``
loses exactly the fraction ``hysteresis_loss`` of its loading work, in every regime. A new contact
starts on the loading curve (the foam recovers between contacts).

**The layer's mass.** Foam of density ``rho*`` has a thickness mode; for a linear layer fixed at its
base it is ``c/4h`` with the top free (quarter wave) and ``c/2h`` with the top clamped (half wave),
``c = sqrt(E/rho*)``. A tool of 0.5-2 kg against the column under it (grams) is a clamp at a few
hundred hertz (its impedance ``M w`` is about 1000 x the column's ``rho c A``), so in contact the
sensed mode is the clamped one. The model lumps the layer into one mass at a quarter of the thickness
below the surface: the top quarter is a Winkler layer ``G_t(x) = F(4x)`` between tool and mass, the
bottom three quarters ``G_b(w) = F(4w/3)`` between mass and base. Both are statically exact (in
equilibrium ``w = 3 delta/4`` and the tool feels ``F(delta)``), and with the mass
``m = 16/(3 pi^2) rho* h A`` (``A`` the loaded footprint) a linear layer has *both* thickness modes
exactly: ``c/4h`` with the top free and ``c/2h`` under a clamping tool, at every indentation (stiffness
and mass both scale with the footprint). Kelvin-Voigt dampers across both parts set the free mode's
loss factor to ``loss_factor`` (docs/physics.md section 7.1: 0.1-0.5 [R]); the clamped mode, at twice the
frequency, gets twice that damping ratio. This was chosen over a modal model of the continuous layer
because it keeps the nonlinear static law exact, needs two states, and reproduces both boundary
conditions' frequencies; its limit is one mode per boundary condition (no overtones) and a
footprint-proportional mass (the mass accreting into a growing contact is not given momentum: that
force, ``v dm/dt = (16/3 pi^2) rho* h 2 pi R v^2``, is below 0.01 N at 0.25 m/s). A consequence worth
knowing: since a sphere's contact grows from zero area, an impact excites the thickness mode only weakly
(about 2 mN of ringing on a 5-7 N pulse at 2 kg, 0.25 m/s); the mode is there, the sphere barely drives it.

Interfaces for the sub-stepped contact (``envs.physics.impact``): :func:`foam_substep` advances the
layer mass one sub-step and returns the force on the tool with its tangent stiffness and damping (for
the linearly implicit tool update); :func:`foam_static_force` is the quasi-static law.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = [
    "FOAM_NOMINAL",
    "FOAM_RANGES",
    "PROFILES",
    "FoamImpact",
    "FoamLayer",
    "FoamSpec",
    "avalle_stress",
    "foam_static_force",
    "foam_substep",
    "sample_foam",
]

PROFILES: tuple[str, ...] = ("paraboloid", "sphere", "flat")
_TOP_FRACTION = 0.25  # the lumped mass sits this fraction of the thickness below the surface
_BOTTOM_FRACTION = 1.0 - _TOP_FRACTION
# m = 4 rho A h / (beta_b pi^2): the free (top-free) mode at c/4h; with beta_t = 1/4 the clamped one at c/2h.
_MASS_FACTOR = 4.0 / (_BOTTOM_FRACTION * math.pi**2)
_GRID_END = 2.0  # the tables run to twice the thickness (a tool through the foam meets the solid law)
_GRID_POINTS = 4001
_LOSS_POINTS = 400  # turning points at which the unloading exponent is solved


def avalle_stress(
    strain: NDArray[np.float64] | float,
    *,
    modulus_pa: float,
    plateau_pa: float,
    densification_b_pa: float,
    densification_exponent: float,
    plateau_m: float,
) -> NDArray[np.float64]:
    """Avalle et al. (2001) compressive stress ``A (1 - exp(-(E/A) e (1-e)^m)) + B (e/(1-e))^n``, in Pa.

    Valid for ``0 <= strain < 1``; negative strains (tension) are linear, ``E * strain``.

    >>> float(avalle_stress(1e-6, modulus_pa=5e4, plateau_pa=2.5e3, densification_b_pa=460.0,
    ...                     densification_exponent=2.0, plateau_m=0.0)) / 5e4 / 1e-6  # doctest: +ELLIPSIS
    0.99...
    """
    e = np.asarray(strain, dtype=float)
    ec = np.clip(e, 0.0, 1.0 - 1e-12)
    first = plateau_pa * -np.expm1(-(modulus_pa / plateau_pa) * ec * (1.0 - ec) ** plateau_m)
    second = densification_b_pa * (ec / (1.0 - ec)) ** densification_exponent
    return np.where(e < 0.0, modulus_pa * e, first + second)


@dataclass(frozen=True, kw_only=True)
class FoamSpec:
    """A foam block under the tool.

    Attributes:
        thickness_m: layer thickness ``h`` (docs/physics.md section 6: the 50 mm block; section 7.1: 30-60 mm).
        modulus_pa: Young's modulus ``E*`` of the foam (linear-elastic regime).
        density_kg_per_m3: foam density ``rho*``.
        plateau_to_modulus: plateau stress over modulus, ``A / E``.
        densification_strain: strain at which the densification term equals the plateau stress.
        densification_exponent: Avalle's ``n``.
        plateau_m: Avalle's ``m`` (the plateau's decline before densification); 0 is a flat plateau.
        hysteresis_loss: fraction of the loading work lost in a compression cycle.
        loss_factor: loss factor of the layer's free thickness mode.
        tool_radius_m: radius ``R`` of the tool (the 50 mm sphere).
        profile: tool profile, one of :data:`PROFILES`.
        solid_strain: above this strain the stress continues linearly with its tangent there (the
            Avalle law is singular at 1; the table must stay finite).
    """

    thickness_m: float = 0.05  # docs/physics.md section 6: PU foam block 50 mm
    modulus_pa: float = 50e3  # docs/physics.md section 6: E ~ 50 kPa (2.1: 20-200 kPa)
    density_kg_per_m3: float = 30.0  # docs/physics.md section 7.1: rho* = 20-50 kg/m^3
    plateau_to_modulus: float = 0.05  # Gibson & Ashby 1997 eqs. 5.6, 5.11: sigma_el*/E* ~ 0.05 [R]
    densification_strain: float = 0.7  # docs/physics.md section 7.1: flexible PU densifies from 0.6-0.8 [R]
    densification_exponent: float = 2.0  # Avalle et al. 2001 n, order of their PU fits [R]
    plateau_m: float = 0.0  # Avalle et al. 2001 m; a flat plateau [R]
    hysteresis_loss: float = 0.45  # docs/physics.md section 7.1: 30-60 % of the loading work per cycle [R]
    loss_factor: float = 0.3  # docs/physics.md section 7.1: thickness mode loss factor 0.1-0.5 [R]
    tool_radius_m: float = 0.025  # docs/physics.md section 2: 50 mm steel sphere
    profile: str = "sphere"
    solid_strain: float = 0.95

    def __post_init__(self) -> None:
        for name in ("thickness_m", "modulus_pa", "density_kg_per_m3", "plateau_to_modulus", "tool_radius_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        if not 0.0 < self.densification_strain < 1.0:
            raise ValueError(f"densification_strain must be in (0, 1), got {self.densification_strain!r}")
        if not self.densification_exponent >= 1.0:
            raise ValueError(f"densification_exponent must be >= 1, got {self.densification_exponent!r}")
        if not self.plateau_m >= 0.0:
            raise ValueError(f"plateau_m must be >= 0, got {self.plateau_m!r}")
        if not 0.0 <= self.hysteresis_loss < 1.0:
            raise ValueError(f"hysteresis_loss must be in [0, 1), got {self.hysteresis_loss!r}")
        if not 0.0 <= self.loss_factor < 2.0:
            raise ValueError(f"loss_factor must be in [0, 2), got {self.loss_factor!r}")
        if self.profile not in PROFILES:
            raise ValueError(f"unknown profile {self.profile!r}; allowed: {', '.join(PROFILES)}")
        if not self.densification_strain < self.solid_strain < 1.0:
            raise ValueError(
                f"solid_strain must lie in (densification_strain, 1), got {self.solid_strain!r} "
                f"(densification_strain {self.densification_strain!r})"
            )

    @property
    def plateau_pa(self) -> float:
        """Avalle's ``A``, the plateau stress, Pa."""
        return self.plateau_to_modulus * self.modulus_pa

    @property
    def densification_b_pa(self) -> float:
        """Avalle's ``B``, set so that the densification term equals ``A`` at ``densification_strain``."""
        e = self.densification_strain
        return self.plateau_pa * ((1.0 - e) / e) ** self.densification_exponent

    @property
    def wave_speed_mps(self) -> float:
        """Small-strain longitudinal wave speed ``c = sqrt(E*/rho*)``, m/s."""
        return math.sqrt(self.modulus_pa / self.density_kg_per_m3)

    @property
    def free_mode_hz(self) -> float:
        """The free layer's thickness mode ``c / 4h`` (top free, base fixed), Hz."""
        return self.wave_speed_mps / (4.0 * self.thickness_m)

    @property
    def clamped_mode_hz(self) -> float:
        """The thickness mode under a clamping tool ``c / 2h``, Hz."""
        return self.wave_speed_mps / (2.0 * self.thickness_m)

    def stress(self, strain: NDArray[np.float64] | float) -> NDArray[np.float64]:
        """The foam's stress at ``strain`` (Avalle law; linear beyond ``solid_strain``), Pa."""
        e = np.asarray(strain, dtype=float)
        kw = self._avalle_kw()
        es = self.solid_strain
        s_solid = float(avalle_stress(es, **kw))
        d_solid = float(_avalle_slope(es, **kw))
        return np.where(e <= es, avalle_stress(np.minimum(e, es), **kw), s_solid + d_solid * (e - es))

    def _avalle_kw(self) -> dict[str, float]:
        return {
            "modulus_pa": self.modulus_pa,
            "plateau_pa": self.plateau_pa,
            "densification_b_pa": self.densification_b_pa,
            "densification_exponent": self.densification_exponent,
            "plateau_m": self.plateau_m,
        }


FOAM_NOMINAL = FoamSpec()

# Spreads of a drawn specimen (docs/physics.md section 7.1); the modulus is drawn log-uniformly.
FOAM_RANGES: dict[str, tuple[float, float]] = {
    "thickness_m": (0.03, 0.06),  # docs/physics.md section 7.1: 30-60 mm specimens
    "modulus_pa": (20e3, 200e3),  # docs/physics.md sections 2.1 and 7.1
    "density_kg_per_m3": (20.0, 50.0),  # docs/physics.md section 7.1
    "densification_strain": (0.6, 0.8),  # docs/physics.md section 7.1
    "hysteresis_loss": (0.3, 0.6),  # docs/physics.md section 7.1
    "loss_factor": (0.1, 0.5),  # docs/physics.md section 7.1
}


def sample_foam(rng: np.random.Generator, *, base: FoamSpec = FOAM_NOMINAL) -> FoamSpec:
    """A foam specimen drawn over :data:`FOAM_RANGES` (modulus log-uniform, the rest uniform)."""
    kw: dict[str, float] = {}
    for name, (lo, hi) in FOAM_RANGES.items():
        if name == "modulus_pa":
            kw[name] = float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
        else:
            kw[name] = float(rng.uniform(lo, hi))
    return dataclasses.replace(base, **kw)


def _avalle_slope(
    strain: NDArray[np.float64] | float,
    *,
    modulus_pa: float,
    plateau_pa: float,
    densification_b_pa: float,
    densification_exponent: float,
    plateau_m: float,
) -> NDArray[np.float64]:
    """``d sigma / d eps`` of :func:`avalle_stress` (analytic), Pa."""
    e = np.clip(np.asarray(strain, dtype=float), 0.0, 1.0 - 1e-12)
    ratio = modulus_pa / plateau_pa
    arg = ratio * e * (1.0 - e) ** plateau_m
    d_arg = ratio * ((1.0 - e) ** plateau_m - plateau_m * e * (1.0 - e) ** (plateau_m - 1.0))
    n = densification_exponent
    first = plateau_pa * np.exp(-arg) * d_arg
    second = densification_b_pa * n * (e / (1.0 - e)) ** (n - 1.0) / (1.0 - e) ** 2
    return first + second


@dataclass(frozen=True)
class _Tables:
    """Uniform strain grid with sigma, d sigma, S = int sigma, T = int eps sigma (and the loss exponents)."""

    d_eps: float
    sigma: NDArray[np.float64]
    dsigma: NDArray[np.float64]
    s_int: NDArray[np.float64]
    t_int: NDArray[np.float64]


def _build_tables(spec: FoamSpec, *, linear_elastic: bool) -> _Tables:
    """Tabulate the stress and its cumulative integrals on ``[0, _GRID_END]`` (composite Simpson)."""
    eps = np.linspace(0.0, _GRID_END, _GRID_POINTS)
    d_eps = eps[1] - eps[0]
    kw = spec._avalle_kw()
    es = spec.solid_strain
    if linear_elastic:
        stress = lambda e: spec.modulus_pa * e
        sigma, dsigma = stress(eps), np.full_like(eps, spec.modulus_pa)
    else:
        stress = spec.stress
        sigma = stress(eps)
        dsigma = np.where(eps <= es, _avalle_slope(np.minimum(eps, es), **kw), float(_avalle_slope(es, **kw)))
    # Each cell integrated by Simpson on 8 sub-cells: exact to ~1e-10 relative for this smooth law.
    sub = 8
    fine = np.linspace(0.0, _GRID_END, (_GRID_POINTS - 1) * sub + 1)
    sf = stress(fine)
    w = np.ones(sub + 1)
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    h_f = fine[1] - fine[0]
    cells_s = (sf[:-1].reshape(-1, sub)[:, :] * w[:-1]).sum(axis=1) + sf[sub::sub] * w[-1]
    tf = sf * fine
    cells_t = (tf[:-1].reshape(-1, sub) * w[:-1]).sum(axis=1) + tf[sub::sub] * w[-1]
    s_int = np.concatenate([[0.0], np.cumsum(cells_s * h_f / 3.0)])
    t_int = np.concatenate([[0.0], np.cumsum(cells_t * h_f / 3.0)])
    return _Tables(d_eps=float(d_eps), sigma=sigma, dsigma=dsigma, s_int=s_int, t_int=t_int)


_PROFILE_CODE = {name: i for i, name in enumerate(PROFILES)}


@dataclass(frozen=True)
class FoamImpact:
    """One free impact on the layer, from :meth:`FoamLayer.simulate_impact`.

    Attributes:
        force_n: force on the impactor per step, N.
        delta_m: the impactor's indentation per step, m.
        dt_s: step, s.
        rebound_speed_mps: speed leaving the layer, m/s (>= 0 away from it).
        peak_force_n: highest force, N.
    """

    force_n: NDArray[np.float64]
    delta_m: NDArray[np.float64]
    dt_s: float
    rebound_speed_mps: float
    peak_force_n: float


class FoamLayer:
    """A foam layer under the tool: tabulated law, hysteresis exponents, and the layer-mass state.

    Args:
        spec: the foam.
        linear_elastic: replace the Avalle law by ``sigma = E eps`` (docs/physics.md section 6, today's foam law:
            ``F = (pi R E / h) delta^2`` for the paraboloid), keeping the hysteresis and the layer mass.

    The compiled kernels take :attr:`params` and :attr:`tables` (plain arrays); :attr:`state` is the
    layer's per-contact state ``[w, v, xmax_top, k_top, xmax_bottom, k_bottom]`` (mass position and
    velocity, m and m/s; each part's largest equivalent deflection on this contact and its unloading
    exponent).
    """

    def __init__(self, spec: FoamSpec = FOAM_NOMINAL, *, linear_elastic: bool = False) -> None:
        self.spec = spec
        self.linear_elastic = linear_elastic
        tab = _build_tables(spec, linear_elastic=linear_elastic)
        self._tab = tab
        c = spec.wave_speed_mps
        omega_free = 0.5 * math.pi * c / spec.thickness_m
        # params: h, R, profile, d_eps, rho, mass factor, loss factor, omega_free, top and bottom fractions
        self.params = np.array(
            [
                spec.thickness_m,
                spec.tool_radius_m,
                float(_PROFILE_CODE[spec.profile]),
                tab.d_eps,
                spec.density_kg_per_m3,
                _MASS_FACTOR,
                spec.loss_factor,
                omega_free,
                _TOP_FRACTION,
                _BOTTOM_FRACTION,
                0.0,  # d(pole strain) of the loss-exponent table, set below
            ]
        )
        self.tables = np.ascontiguousarray(np.stack([tab.sigma, tab.dsigma, tab.s_int, tab.t_int]))
        self.loss_exponents = self._solve_loss_exponents()
        self.params[10] = self._loss_d_ratio
        self.state = np.zeros(6)

    # ------------------------------------------------------------------ static law
    def static_force(self, delta_m: NDArray[np.float64] | float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Loading-curve force (N) and tangent stiffness (N/m) at indentation ``delta_m`` (vectorised)."""
        d = np.atleast_1d(np.asarray(delta_m, dtype=float))
        f, k = np.empty_like(d), np.empty_like(d)
        _static_many(d, self.params, self.tables, f, k)
        return f, k

    def footprint_m2(self, delta_m: float) -> float:
        """Loaded footprint area at indentation ``delta_m``, m^2."""
        return _footprint(delta_m, self.params)

    def press_depth_m(self, force_n: float) -> float:
        """Indentation at which the loading curve carries ``force_n`` (bisection), m."""
        if not force_n >= 0.0:
            raise ValueError(f"force_n must be >= 0, got {force_n!r}")
        lo, hi = 0.0, _GRID_END * self.spec.thickness_m
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if self.static_force(mid)[0][0] < force_n:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    def _solve_loss_exponents(self) -> NDArray[np.float64]:
        """Unloading exponent ``k(delta_max)`` for the cycle loss ``hysteresis_loss`` (bisection in log k)."""
        h = self.spec.thickness_m
        d_ratio = 1.0 / (_LOSS_POINTS - 1)  # grid in pole strain delta_max / h, on [0, 1]
        self._loss_d_ratio = d_ratio
        psi = self.spec.hysteresis_loss
        if psi == 0.0:
            return np.zeros(_LOSS_POINTS)
        ratios = np.linspace(0.0, 1.0, _LOSS_POINTS)
        ratios[0] = d_ratio * 1e-3
        u = np.linspace(0.0, 1.0, 401)
        wts = np.ones_like(u)
        wts[1:-1:2], wts[2:-1:2] = 4.0, 2.0
        f, _ = self.static_force((ratios[:, None] * h * u[None, :]).ravel())
        f = f.reshape(ratios.size, u.size)
        w_load = f @ wts
        lo, hi = np.full(ratios.size, -8.0), np.full(ratios.size, 6.0)  # log k
        log_u = np.log(np.maximum(u, 1e-300))
        for _ in range(44):
            mid = 0.5 * (lo + hi)
            w_un = (f * np.exp(np.exp(mid)[:, None] * log_u[None, :])) @ wts
            lost = 1.0 - w_un / w_load
            too_little = lost < psi
            lo = np.where(too_little, mid, lo)
            hi = np.where(too_little, hi, mid)
        return np.exp(0.5 * (lo + hi))

    def quasi_static_path(self, delta_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """Force along a prescribed indentation path, hysteresis included, without the layer's mass, N."""
        d = np.ascontiguousarray(np.asarray(delta_m, dtype=float))
        out = np.empty_like(d)
        _hysteretic_path(d, self.params, self.tables, self.loss_exponents, out)
        return out

    # ------------------------------------------------------------------ dynamics
    def reset(self) -> None:
        """The layer at rest, undeformed, no contact history."""
        self.state[:] = 0.0

    def substep(self, delta_m: float, rate_mps: float, dt_s: float) -> tuple[float, float, float]:
        """One sub-step of the layer under the tool (see :func:`foam_substep`)."""
        return foam_substep(self.state, delta_m, rate_mps, dt_s, self.params, self.tables, self.loss_exponents)

    def simulate_impact(
        self, *, mass_kg: float, speed_mps: float, dt_s: float = 2e-6, max_time_s: float = 1.0
    ) -> FoamImpact:
        """A free mass hitting the layer at ``speed_mps`` (symplectic Euler), for checks and figures."""
        if not (mass_kg > 0.0 and speed_mps > 0.0 and dt_s > 0.0):
            raise ValueError(f"mass, speed and dt must be positive, got {mass_kg!r}, {speed_mps!r}, {dt_s!r}")
        n = int(max_time_s / dt_s)
        force, delta = np.zeros(n), np.zeros(n)
        self.reset()
        end, v_out = _impact_loop(
            mass_kg, speed_mps, dt_s, self.state, self.params, self.tables, self.loss_exponents, force, delta
        )
        return FoamImpact(
            force_n=force[:end],
            delta_m=delta[:end],
            dt_s=dt_s,
            rebound_speed_mps=float(-v_out),
            peak_force_n=float(force[:end].max()) if end else 0.0,
        )

    def substep_bound_s(self, *, per_period: float = 20.0) -> float:
        """Largest stable sub-step for :func:`foam_substep`: ``per_period`` steps per clamped-mode period at
        the stiffest tabulated state (the solid cap of the law), s."""
        stiffest = float(self.tables[1].max())
        c = math.sqrt(max(stiffest, self.spec.modulus_pa) / self.spec.density_kg_per_m3)
        return (2.0 * self.spec.thickness_m / c) / per_period


# ---------------------------------------------------------------------- compiled kernels
@njit(cache=True)
def _hermite(x, d, y, dy):  # pragma: no cover - compiled
    """Cubic Hermite interpolation of ``y`` (derivative ``dy``) on the uniform grid ``i * d``; linear beyond."""
    n = y.size
    if x <= 0.0:
        return y[0] + dy[0] * x
    t = x / d
    i = int(t)
    if i >= n - 1:
        return y[n - 1] + dy[n - 1] * (x - (n - 1) * d)
    s = t - i
    s2 = s * s
    s3 = s2 * s
    return (
        (2.0 * s3 - 3.0 * s2 + 1.0) * y[i]
        + (s3 - 2.0 * s2 + s) * d * dy[i]
        + (-2.0 * s3 + 3.0 * s2) * y[i + 1]
        + (s3 - s2) * d * dy[i + 1]
    )


@njit(cache=True)
def _sigma(e, d, tables):  # pragma: no cover - compiled
    return _hermite(e, d, tables[0], tables[1])


@njit(cache=True)
def _dsigma(e, d, tables):  # pragma: no cover - compiled
    """Tangent of the stress: the derivative of the Hermite interpolant of sigma."""
    n = tables.shape[1]
    if e <= 0.0:
        return tables[1, 0]
    t = e / d
    i = int(t)
    if i >= n - 1:
        return tables[1, n - 1]
    s = t - i
    y, dy = tables[0], tables[1]
    return (
        (6.0 * s * s - 6.0 * s) * y[i] / d
        + (3.0 * s * s - 4.0 * s + 1.0) * dy[i]
        + (-6.0 * s * s + 6.0 * s) * y[i + 1] / d
        + (3.0 * s * s - 2.0 * s) * dy[i + 1]
    )


@njit(cache=True)
def _s_int(e, d, tables):  # pragma: no cover - compiled
    """``S(e) = int_0^e sigma``; beyond the grid the linear stress continues exactly."""
    n = tables.shape[1]
    last = (n - 1) * d
    if e >= last:
        x = e - last
        return tables[2, n - 1] + tables[0, n - 1] * x + 0.5 * tables[1, n - 1] * x * x
    return _hermite(e, d, tables[2], tables[0])


@njit(cache=True)
def _t_int(e, d, tables):  # pragma: no cover - compiled
    """``T(e) = int_0^e eps sigma``; Hermite with derivative ``eps sigma``; exact beyond the grid."""
    n = tables.shape[1]
    last = (n - 1) * d
    if e >= last:
        x = e - last
        s0, s1 = tables[0, n - 1], tables[1, n - 1]
        return tables[3, n - 1] + last * s0 * x + 0.5 * (last * s1 + s0) * x * x + s1 * x * x * x / 3.0
    t = e / d
    i = int(t)
    s = t - i
    s2 = s * s
    s3 = s2 * s
    e0, e1 = i * d, (i + 1) * d
    return (
        (2.0 * s3 - 3.0 * s2 + 1.0) * tables[3, i]
        + (s3 - 2.0 * s2 + s) * d * e0 * tables[0, i]
        + (-2.0 * s3 + 3.0 * s2) * tables[3, i + 1]
        + (s3 - s2) * d * e1 * tables[0, i + 1]
    )


@njit(cache=True)
def _laws_at(e, d, tables):  # pragma: no cover - compiled
    """``(sigma(e), S(e), T(e))`` as :func:`_sigma`, :func:`_s_int` and :func:`_t_int` give them, bit for bit.

    The three share the grid position ``t = e / d``, its cell ``i`` and the Hermite basis at ``s = t - i``
    (computed here once, not three times); each keeps its own branches (below the grid, past it) and its
    own sums in their order.
    """
    n = tables.shape[1]
    y, dy, s_tab, t_tab = tables[0], tables[1], tables[2], tables[3]
    last = (n - 1) * d
    t = e / d
    i = int(t)
    s = t - i
    s2 = s * s
    s3 = s2 * s
    h00 = 2.0 * s3 - 3.0 * s2 + 1.0
    h10 = s3 - 2.0 * s2 + s
    h01 = -2.0 * s3 + 3.0 * s2
    h11 = s3 - s2
    # _sigma: _hermite(e, d, y, dy)
    if e <= 0.0:
        sigma = y[0] + dy[0] * e
    elif i >= n - 1:
        sigma = y[n - 1] + dy[n - 1] * (e - (n - 1) * d)
    else:
        sigma = h00 * y[i] + h10 * d * dy[i] + h01 * y[i + 1] + h11 * d * dy[i + 1]
    if e >= last:  # _s_int and _t_int past the grid
        x = e - last
        s_int = s_tab[n - 1] + y[n - 1] * x + 0.5 * dy[n - 1] * x * x
        s0, s1 = y[n - 1], dy[n - 1]
        t_int = t_tab[n - 1] + last * s0 * x + 0.5 * (last * s1 + s0) * x * x + s1 * x * x * x / 3.0
        return sigma, s_int, t_int
    # _s_int: _hermite(e, d, s_tab, y)
    if e <= 0.0:
        s_int = s_tab[0] + y[0] * e
    elif i >= n - 1:
        s_int = s_tab[n - 1] + y[n - 1] * (e - (n - 1) * d)
    else:
        s_int = h00 * s_tab[i] + h10 * d * y[i] + h01 * s_tab[i + 1] + h11 * d * y[i + 1]
    e0, e1 = i * d, (i + 1) * d
    t_int = h00 * t_tab[i] + h10 * d * e0 * y[i] + h01 * t_tab[i + 1] + h11 * d * e1 * y[i + 1]
    return sigma, s_int, t_int


@njit(cache=True)
def foam_static_force(delta, params, tables):  # pragma: no cover - compiled
    """Loading-curve force of the layer at indentation ``delta`` (m) and its tangent: ``(F N, dF/ddelta N/m)``.

    ``params`` and ``tables`` are :attr:`FoamLayer.params` and :attr:`FoamLayer.tables`. Zero for
    ``delta <= 0``. The table reads at each strain go through :func:`_laws_at` (one Hermite basis for
    the stress and its two integrals there).
    """
    if delta <= 0.0:
        return 0.0, 0.0
    h, r, profile, d = params[0], params[1], int(params[2]), params[3]
    ep = delta / h
    sigma_p, s_p, t_p = _laws_at(ep, d, tables)
    if profile == 0:  # paraboloid
        return 2.0 * math.pi * r * h * s_p, 2.0 * math.pi * r * sigma_p
    if profile == 1:  # sphere
        e0 = max(0.0, (delta - r) / h)
        _, s_0, t_0 = _laws_at(e0, d, tables)
        f = 2.0 * math.pi * h * ((r - delta) * (s_p - s_0) + h * (t_p - t_0))
        k = 2.0 * math.pi * (r * sigma_p - h * (s_p - s_0))
        return f, k
    area = math.pi * r * r  # flat punch
    return area * sigma_p, area * _dsigma(ep, d, tables) / h


@njit(cache=True)
def _static_force_reference(delta, params, tables):  # pragma: no cover - compiled
    """:func:`foam_static_force` on :func:`_sigma`, :func:`_s_int` and :func:`_t_int` one by one (tests' reference)."""
    if delta <= 0.0:
        return 0.0, 0.0
    h, r, profile, d = params[0], params[1], int(params[2]), params[3]
    ep = delta / h
    if profile == 0:  # paraboloid
        return 2.0 * math.pi * r * h * _s_int(ep, d, tables), 2.0 * math.pi * r * _sigma(ep, d, tables)
    if profile == 1:  # sphere
        e0 = max(0.0, (delta - r) / h)
        s_p, s_0 = _s_int(ep, d, tables), _s_int(e0, d, tables)
        f = 2.0 * math.pi * h * ((r - delta) * (s_p - s_0) + h * (_t_int(ep, d, tables) - _t_int(e0, d, tables)))
        k = 2.0 * math.pi * (r * _sigma(ep, d, tables) - h * (s_p - s_0))
        return f, k
    area = math.pi * r * r  # flat punch
    return area * _sigma(ep, d, tables), area * _dsigma(ep, d, tables) / h


@njit(cache=True)
def _footprint(delta, params):  # pragma: no cover - compiled
    """Loaded footprint area (m^2) at the equivalent indentation ``delta``."""
    r, profile = params[1], int(params[2])
    x = abs(delta)
    if profile == 0:
        return 2.0 * math.pi * r * x
    if profile == 1:
        return math.pi * (2.0 * r * x - x * x) if x < r else math.pi * r * r
    return math.pi * r * r


@njit(cache=True)
def _static_many(d, params, tables, f, k):  # pragma: no cover - compiled
    for i in range(d.size):
        f[i], k[i] = foam_static_force(d[i], params, tables)


@njit(cache=True)
def _loss_exponent(xmax, params, k_table):  # pragma: no cover - compiled
    """Unloading exponent at the turning point ``xmax`` (linear in the pole-strain table)."""
    t = xmax / params[0] / params[10]
    i = int(t)
    if i >= k_table.size - 1:
        return k_table[k_table.size - 1]
    s = t - i
    return (1.0 - s) * k_table[i] + s * k_table[i + 1]


@njit(cache=True)
def _branch(x, xmax, k_exp, params, tables):  # pragma: no cover - compiled
    """Hysteretic force and tangent at equivalent deflection ``x`` below the turning point ``xmax``."""
    f, kt = foam_static_force(x, params, tables)
    if x >= xmax or k_exp == 0.0:
        return f, kt
    g = (x / xmax) ** k_exp
    return f * g, kt * g + f * k_exp * g / x


@njit(cache=True)
def _hysteretic_path(d, params, tables, k_table, out):  # pragma: no cover - compiled
    xmax = 0.0
    for i in range(d.size):
        x = d[i]
        if x <= 0.0:
            xmax = 0.0
            out[i] = 0.0
            continue
        if x > xmax:
            xmax = x
        out[i] = _branch(x, xmax, _loss_exponent(xmax, params, k_table), params, tables)[0]


@njit(cache=True)
def foam_substep(state, delta, rate, dt, params, tables, k_table):  # pragma: no cover - compiled
    """Advance the layer mass one sub-step ``dt`` under the tool; returns the force on the tool.

    Args:
        state: ``[w, v, xmax_top, k_top, xmax_bottom, k_bottom]``, updated in place (w: the lumped
            mass's descent, m; v: its velocity, m/s).
        delta: the tool's indentation of the undeformed surface, m (into the foam is positive).
        rate: ``d delta / dt``, m/s.
        dt: sub-step, s (at most :meth:`FoamLayer.substep_bound_s`).
        params, tables, k_table: :attr:`FoamLayer.params`, :attr:`FoamLayer.tables`,
            :attr:`FoamLayer.loss_exponents`.

    Returns:
        ``(force N >= 0, stiffness N/m, damping N s/m)``: the push of the foam on the tool at the start
        of the sub-step and its derivatives in ``delta`` and ``rate`` (for a linearly implicit tool).
    """
    h, rho, mfac, eta, w_free = params[0], params[4], params[5], params[6], params[7]
    bt, bb = params[8], params[9]
    w, v = state[0], state[1]
    # Top part, between tool and mass: unilateral, a Winkler layer of thickness bt h.
    x_t = (delta - w) / bt  # the full-layer indentation with the same strain
    f_t, k_t, c_t = 0.0, 0.0, 0.0
    if x_t > 0.0:
        if x_t > state[2]:
            state[2] = x_t
            state[3] = _loss_exponent(x_t, params, k_table)
        f_s, k_s = _branch(x_t, state[2], state[3], params, tables)
        k_t = k_s / bt
        c_t = eta * k_t / w_free
        f_t = f_s + c_t * (rate - v)
        if f_t < 0.0:
            f_t, k_t, c_t = 0.0, 0.0, 0.0
    else:
        state[2], state[3] = 0.0, 0.0
    # Bottom part, between mass and base (bonded: an odd extension carries the rebound of the mass).
    x_b = w / bb
    sign = 1.0 if x_b >= 0.0 else -1.0
    if abs(x_b) > state[4]:
        state[4] = abs(x_b)
        state[5] = _loss_exponent(abs(x_b), params, k_table)
    f_b, k_b = 0.0, 0.0
    if x_b != 0.0:
        f_b, k_b = _branch(abs(x_b), state[4], state[5], params, tables)
    if x_t <= 0.0 and x_b <= 0.0:  # the tool is off and the mass back up: the next contact starts afresh
        state[4], state[5] = 0.0, 0.0
    k_b /= bb
    f_b = sign * f_b + eta * k_b / w_free * v
    area = max(_footprint(x_b, params), _footprint(1e-3 * h, params))
    m = mfac * rho * h * area
    v += (f_t - f_b) / m * dt
    w += v * dt
    state[0], state[1] = w, v
    return f_t, k_t, c_t


@njit(cache=True)
def _impact_loop(mass, speed, dt, state, params, tables, k_table, force, delta):  # pragma: no cover - compiled
    """A free mass on the layer until it leaves (or the buffers end); returns (steps, final velocity)."""
    s, v = 0.0, speed
    touched = False
    for i in range(force.size):
        f, _, _ = foam_substep(state, s, v, dt, params, tables, k_table)
        force[i] = f
        delta[i] = s
        v -= f / mass * dt
        s += v * dt
        if f > 0.0:
            touched = True
        if touched and s < 0.0 and v < 0.0:
            return i + 1, v
    return force.size, v

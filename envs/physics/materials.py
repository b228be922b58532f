"""Materials and human-body surrogates: nominal parameters, spreads, and per-episode specimens.

The numbers are the recommended defaults of ``docs/physics.md`` section 6 (contact laws) and
section 1 (ISO/TS 15066 Annex A body model). Each episode draws a *specimen*: stiffness
log-uniformly over the material's spread, restitution uniformly over its range, so that 20
repetitions of one scenario are 20 different pieces of foam, not one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from envs.physics.contact import HuntCrossley
from envs.physics.foam import FOAM_NOMINAL, FOAM_RANGES, FoamSpec, sample_foam
from envs.validate import check_choice, check_positive

__all__ = [
    "BODY_REGIONS",
    "MATERIALS",
    "MATERIAL_NAMES",
    "BodyRegion",
    "Material",
    "Panel",
    "Specimen",
    "check_material",
    "foam_equivalent_contact",
    "sample_specimen",
]


@dataclass(frozen=True, kw_only=True)
class BodyRegion:
    """ISO/TS 15066 Annex A body region and the PRMS-like surrogate that emulates it.

    The surrogate is a pad (Hunt-Crossley) on a light face plate, a spring ``stiffness_n_per_m`` to
    the region's effective mass ``mass_kg``, and a soft support that returns that mass to rest.
    """

    stiffness_n_per_m: float  # ISO/TS 15066 Table A.3 k_eff
    mass_kg: float  # ISO/TS 15066 Table A.3 m_H
    quasi_static_limit_n: float  # ISO/TS 15066 Table A.2
    transient_limit_n: float  # ISO/TS 15066 Table A.2, 2 x quasi-static
    face_mass_kg: float = 0.03  # PRMS-like impact head, light so the ISO spring dominates [R]
    spring_damping_ratio: float = 0.05  # spring mechanism, light damping [R]
    support_freq_hz: float = 1.0  # soft return of the body mass [R]
    support_damping_ratio: float = 0.7  # [R]

    def __post_init__(self) -> None:
        for name in ("stiffness_n_per_m", "mass_kg", "face_mass_kg", "support_freq_hz"):
            check_positive(name, getattr(self, name))


@dataclass(frozen=True, kw_only=True)
class Panel:
    """The bending wall of a box: the structure behind the contact for cardboard and PP walls.

    docs/physics.md sections 2.1 and 6: for thin box walls "bending of the wall dominates, not Hertz", with a
    structural panel stiffness and a post-impact ringing frequency. The wall is its first bending
    mode: a modal mass on the panel spring to ground, with modal damping. The tool meets it through
    the material's local contact law (the ``Material``'s own law), so a press is as stiff as the
    panel and local contact in series, and the struck wall rings (and chatters against the tool) at
    its own frequency. Each specimen draws the stiffness log-uniformly over its spread, the
    frequency and damping uniformly over their ranges; the modal mass follows as ``k / (2 pi f)^2``.

    Attributes:
        stiffness_n_per_m: nominal panel stiffness at the struck point, N/m.
        stiffness_factor_range: (low, high) multipliers on it for the specimen spread.
        freq_range_hz: first bending (ringing) frequency of the wall, Hz.
        damping_ratio_range: modal damping ratio of that mode.
    """

    stiffness_n_per_m: float
    stiffness_factor_range: tuple[float, float]
    freq_range_hz: tuple[float, float]
    damping_ratio_range: tuple[float, float]

    def __post_init__(self) -> None:
        check_positive("stiffness_n_per_m", self.stiffness_n_per_m, unit="N/m")
        lo, hi = self.stiffness_factor_range
        if not 0.0 < lo <= 1.0 <= hi:
            raise ValueError(f"stiffness_factor_range must bracket 1, got {self.stiffness_factor_range!r}")
        lo, hi = self.freq_range_hz
        if not 0.0 < lo <= hi:
            raise ValueError(f"freq_range_hz must be positive and ordered, got {self.freq_range_hz!r}")
        lo, hi = self.damping_ratio_range
        if not 0.0 < lo <= hi < 1.0:
            raise ValueError(f"damping_ratio_range must lie in (0, 1) and be ordered, got {self.damping_ratio_range!r}")

    @property
    def nominal_freq_hz(self) -> float:
        """The middle of the frequency range."""
        return 0.5 * (self.freq_range_hz[0] + self.freq_range_hz[1])

    @property
    def nominal_damping_ratio(self) -> float:
        """The middle of the damping range."""
        return 0.5 * (self.damping_ratio_range[0] + self.damping_ratio_range[1])


@dataclass(frozen=True, kw_only=True)
class Material:
    """A target material: nominal contact law, its spread, friction and look.

    Attributes:
        name: material name as used in ``gym.make(..., material=name)``.
        exponent: Hunt-Crossley exponent n.
        stiffness: nominal k in N/m^n.
        stiffness_factor_range: (low, high) multipliers on k for the specimen spread.
        restitution: nominal coefficient of restitution against the steel sphere.
        restitution_range: (low, high) range of the specimen's restitution.
        friction: Coulomb friction coefficient of the steel sphere on the surface [R].
        rgba: colour of the rendered target.
        body: the ISO body region for human surrogates, else None; ``exponent``, ``stiffness`` and
            ``restitution`` are then the surrogate's damping pad.
        panel: the bending wall behind the contact for box walls, else None (a rigidly backed
            plate or block); ``exponent``, ``stiffness`` and ``restitution`` are then the local
            contact between the sphere and the wall.
        foam: the nominal cellular-solid layer (``envs.physics.foam``, docs/physics.md section 7.1) for
            a foam block, else None. The impact subsystem then resolves the contact with the layer's
            law in place of the power law; ``exponent``, ``stiffness`` and ``restitution`` are the
            layer's small-strain Winkler equivalent (docs/physics.md section 6), kept for estimates.
    """

    name: str
    exponent: float
    stiffness: float
    stiffness_factor_range: tuple[float, float]
    restitution: float
    restitution_range: tuple[float, float]
    friction: float
    rgba: tuple[float, float, float, float]
    body: BodyRegion | None = None
    panel: Panel | None = None
    foam: FoamSpec | None = None

    def __post_init__(self) -> None:
        if self.body is not None and self.panel is not None:
            raise ValueError(f"material {self.name!r}: a body surrogate has no panel")
        if self.foam is not None and (self.body is not None or self.panel is not None):
            raise ValueError(f"material {self.name!r}: a foam layer is rigidly backed (no body, no panel)")
        lo, hi = self.stiffness_factor_range
        if not 0.0 < lo <= 1.0 <= hi:
            raise ValueError(f"stiffness_factor_range must bracket 1, got {self.stiffness_factor_range!r}")
        lo, hi = self.restitution_range
        if not 0.0 < lo <= self.restitution <= hi <= 1.0:
            raise ValueError(f"restitution {self.restitution} must lie in restitution_range {self.restitution_range!r}")

    @property
    def is_body(self) -> bool:
        """True for the PRMS-like human-body surrogates."""
        return self.body is not None

    @property
    def nominal_contact(self) -> HuntCrossley:
        """The nominal contact law (the pad's, for a body surrogate)."""
        return HuntCrossley(stiffness=self.stiffness, exponent=self.exponent, restitution=self.restitution)


# Shore 70A damping pad of the PRMS-like surrogates: docs/physics.md section 1.4, k_pad 1-5e7 N/m^1.5, e 0.3-0.6 [R];
# the upper half of the stiffness range keeps the pad well stiffer than the ISO spring.
_PAD = {
    "exponent": 1.5,
    "stiffness": 4.0e7,
    "stiffness_factor_range": (0.75, 1.25),
    "restitution": 0.45,
    "restitution_range": (0.3, 0.6),
    "friction": 0.6,
}


def _foam_winkler_k(modulus_pa: float, thickness_m: float) -> float:
    """``pi R E / h``: the small-strain Winkler stiffness of a foam layer under the sphere, N/m^2 (section 6)."""
    return math.pi * FOAM_NOMINAL.tool_radius_m * modulus_pa / thickness_m


_FOAM_K_FACTORS = (
    _foam_winkler_k(FOAM_RANGES["modulus_pa"][0], FOAM_RANGES["thickness_m"][1])
    / _foam_winkler_k(FOAM_NOMINAL.modulus_pa, FOAM_NOMINAL.thickness_m),
    _foam_winkler_k(FOAM_RANGES["modulus_pa"][1], FOAM_RANGES["thickness_m"][0])
    / _foam_winkler_k(FOAM_NOMINAL.modulus_pa, FOAM_NOMINAL.thickness_m),
)
_FOAM_E_RANGE = (math.sqrt(1.0 - FOAM_RANGES["hysteresis_loss"][1]), math.sqrt(1.0 - FOAM_RANGES["hysteresis_loss"][0]))

MATERIALS: dict[str, Material] = {
    # docs/physics.md section 7.1: PU foam block as a cellular solid (Avalle law on a Winkler layer, hysteresis,
    # layer mass), drawn by envs.physics.foam.sample_foam over FOAM_RANGES. The power-law fields are its
    # small-strain Winkler equivalent (section 6: n = 2, k = pi R E / h = 7.85e4 nominal), with the spread
    # that FOAM_RANGES implies, and the restitution of the hysteresis alone, sqrt(1 - psi), psi 0.3-0.6.
    "foam": Material(
        name="foam",
        exponent=2.0,
        stiffness=_foam_winkler_k(FOAM_NOMINAL.modulus_pa, FOAM_NOMINAL.thickness_m),
        stiffness_factor_range=_FOAM_K_FACTORS,
        restitution=math.sqrt(1.0 - FOAM_NOMINAL.hysteresis_loss),
        restitution_range=_FOAM_E_RANGE,
        friction=0.6,
        rgba=(0.95, 0.85, 0.3, 1.0),
        foam=FOAM_NOMINAL,
    ),
    # docs/physics.md sections 2.1 and 6: corrugated box panel. Local contact: plastic flute crush at 150-250 kPa
    # over the sphere's cap (area 2 pi R delta for R = 25 mm: F = 2 pi R p delta, linear,
    # k = 2.4e4-3.9e4 N/m) [D], e 0.15-0.40 (highly dissipative). Behind it the panel: bending
    # stiffness 1e4 N/m x0.3-3, ringing 10-40 Hz; modal damping 0.10-0.20 [R] (board loss factor).
    "cardboard": Material(
        name="cardboard",
        exponent=1.0,
        stiffness=2.0 * math.pi * 0.025 * 2.0e5,
        stiffness_factor_range=(0.75, 1.25),
        restitution=0.30,
        restitution_range=(0.15, 0.40),
        friction=0.5,
        rgba=(0.72, 0.55, 0.35, 1.0),
        panel=Panel(
            stiffness_n_per_m=1.0e4,
            stiffness_factor_range=(0.3, 3.0),
            freq_range_hz=(10.0, 40.0),
            damping_ratio_range=(0.10, 0.20),
        ),
    ),
    # docs/physics.md section 6: beech plank face, Hertz n = 1.5, k x0.5-2, e 0.45-0.70.
    "wood": Material(
        name="wood",
        exponent=1.5,
        stiffness=3.6e8,
        stiffness_factor_range=(0.5, 2.0),
        restitution=0.60,
        restitution_range=(0.45, 0.70),
        friction=0.4,
        rgba=(0.6, 0.4, 0.2, 1.0),
    ),
    # docs/physics.md section 6: steel plate, Hertz n = 1.5, k = 2.4e10 x0.5-2, e 0.80-0.95.
    "metal": Material(
        name="metal",
        exponent=1.5,
        stiffness=2.4e10,
        stiffness_factor_range=(0.5, 2.0),
        restitution=0.90,
        restitution_range=(0.80, 0.95),
        friction=0.4,
        rgba=(0.7, 0.72, 0.75, 1.0),
    ),
    # docs/physics.md sections 2.1 and 6: PP thin box wall (2 mm). Local contact: Hertz on PP, k = 3.8e8 N/m^1.5
    # (the PP row, x0.5-2), with the thin wall's e 0.4-0.7. Behind it the wall's bending: panel
    # stiffness 6e3 N/m x0.3-3, ringing 30-70 Hz (2.3: a 300 mm PP plate, 2-3 mm, 29-43 Hz); modal
    # damping 0.02-0.05 [R] (PP loss factor 0.04-0.1).
    "plastic": Material(
        name="plastic",
        exponent=1.5,
        stiffness=3.8e8,
        stiffness_factor_range=(0.5, 2.0),
        restitution=0.60,
        restitution_range=(0.40, 0.70),
        friction=0.35,
        rgba=(0.2, 0.45, 0.85, 1.0),
        panel=Panel(
            stiffness_n_per_m=6.0e3,
            stiffness_factor_range=(0.3, 3.0),
            freq_range_hz=(30.0, 70.0),
            damping_ratio_range=(0.02, 0.05),
        ),
    ),
    # ISO/TS 15066 Table A.2 / A.3: hands and fingers.
    "hand": Material(
        name="hand",
        **_PAD,
        rgba=(0.9, 0.2, 0.2, 1.0),
        body=BodyRegion(stiffness_n_per_m=75e3, mass_kg=0.6, quasi_static_limit_n=140.0, transient_limit_n=280.0),
    ),
    # ISO/TS 15066 Table A.2 / A.3: lower arms and wrist joints.
    "lower_arm": Material(
        name="lower_arm",
        **_PAD,
        rgba=(0.85, 0.3, 0.3, 1.0),
        body=BodyRegion(stiffness_n_per_m=40e3, mass_kg=2.0, quasi_static_limit_n=160.0, transient_limit_n=320.0),
    ),
    # ISO/TS 15066 Table A.2 / A.3: upper arms and elbow joints.
    "upper_arm": Material(
        name="upper_arm",
        **_PAD,
        rgba=(0.8, 0.35, 0.4, 1.0),
        body=BodyRegion(stiffness_n_per_m=30e3, mass_kg=3.0, quasi_static_limit_n=150.0, transient_limit_n=300.0),
    ),
}

MATERIAL_NAMES: tuple[str, ...] = tuple(MATERIALS)
BODY_REGIONS: tuple[str, ...] = tuple(name for name, m in MATERIALS.items() if m.is_body)


def check_material(name: str, *, allow_none: bool = True) -> str:
    """Return ``name`` if it names a material (or "none"), else raise a ValueError naming the choices."""
    return check_choice("material", name, (("none",) if allow_none else ()) + MATERIAL_NAMES)


@dataclass(frozen=True, kw_only=True)
class Specimen:
    """One drawn specimen of a material: the parameters an episode actually uses.

    Attributes:
        material: the material it was drawn from.
        contact: the contact law (pad law for body surrogates).
        body_stiffness_n_per_m: surrogate spring, for body surrogates (else None).
        body_mass_kg: surrogate effective mass, for body surrogates (else None).
        panel_stiffness_n_per_m: the wall's bending stiffness, for box walls (else None).
        panel_mass_kg: the wall's modal mass, ``k / (2 pi f)^2``, for box walls (else None).
        panel_damping_ratio: the wall's modal damping ratio, for box walls (else None).
        foam: the drawn foam layer, for foam blocks (else None); ``contact`` is then its small-strain
            Winkler equivalent ``k = pi R E / h``, ``n = 2``, ``e = sqrt(1 - hysteresis_loss)``.
    """

    material: Material
    contact: HuntCrossley
    body_stiffness_n_per_m: float | None = None
    body_mass_kg: float | None = None
    panel_stiffness_n_per_m: float | None = None
    panel_mass_kg: float | None = None
    panel_damping_ratio: float | None = None
    foam: FoamSpec | None = None

    @property
    def panel_freq_hz(self) -> float | None:
        """The wall's ringing frequency, for box walls (else None)."""
        if self.panel_mass_kg is None:
            return None
        return math.sqrt(self.panel_stiffness_n_per_m / self.panel_mass_kg) / (2.0 * math.pi)


def foam_equivalent_contact(foam: FoamSpec) -> HuntCrossley:
    """The small-strain power law of a foam layer: ``F = (pi R E / h) delta^2`` (docs/physics.md sections 6, 7.1),
    with the restitution of its hysteresis alone, ``e = sqrt(1 - psi)`` (a cycle that keeps ``1 - psi`` of
    the loading work returns it as kinetic energy). For estimates (contact times, reports); the impact
    subsystem uses the layer itself."""
    k = math.pi * foam.tool_radius_m * foam.modulus_pa / foam.thickness_m
    return HuntCrossley(stiffness=k, exponent=2.0, restitution=math.sqrt(1.0 - foam.hysteresis_loss))


def _log_uniform(rng: np.random.Generator, factor_range: tuple[float, float]) -> float:
    """A factor drawn log-uniformly over ``(low, high)``."""
    lo, hi = factor_range
    return math.exp(rng.uniform(math.log(lo), math.log(hi)))


def sample_specimen(material: Material, rng: np.random.Generator | None) -> Specimen:
    """Draw a specimen; ``rng=None`` gives the nominal one.

    Body surrogates keep the ISO spring and mass within +-5 % (spring-set tolerance [R]); their pad
    varies like a material. A box wall draws its panel (see :class:`Panel`). A foam block draws its
    layer over ``envs.physics.foam.FOAM_RANGES`` (:func:`~envs.physics.foam.sample_foam`) and nothing else.
    """
    if material.foam is not None:
        layer = material.foam if rng is None else sample_foam(rng, base=material.foam)
        return Specimen(material=material, contact=foam_equivalent_contact(layer), foam=layer)
    if rng is None:
        k_factor, e = 1.0, material.restitution
        body_k_factor = body_m_factor = 1.0
    else:
        k_factor = _log_uniform(rng, material.stiffness_factor_range)
        e = float(rng.uniform(*material.restitution_range))
        body_k_factor, body_m_factor = rng.uniform(0.95, 1.05, size=2)
    contact = HuntCrossley(stiffness=material.stiffness * k_factor, exponent=material.exponent, restitution=e)
    panel = material.panel
    if panel is not None:
        if rng is None:
            k_panel, freq, zeta = panel.stiffness_n_per_m, panel.nominal_freq_hz, panel.nominal_damping_ratio
        else:
            k_panel = panel.stiffness_n_per_m * _log_uniform(rng, panel.stiffness_factor_range)
            freq = float(rng.uniform(*panel.freq_range_hz))
            zeta = float(rng.uniform(*panel.damping_ratio_range))
        return Specimen(
            material=material,
            contact=contact,
            panel_stiffness_n_per_m=float(k_panel),
            panel_mass_kg=float(k_panel / (2.0 * math.pi * freq) ** 2),
            panel_damping_ratio=zeta,
        )
    if material.body is None:
        return Specimen(material=material, contact=contact)
    return Specimen(
        material=material,
        contact=contact,
        body_stiffness_n_per_m=float(material.body.stiffness_n_per_m * body_k_factor),
        body_mass_kg=float(material.body.mass_kg * body_m_factor),
    )

"""The fast impact subsystem: the tool-target contact resolved far above the 1 kHz world rate.

Everything here lives on one axis, the approach axis ``s`` (into the target is positive). The
chain, from the robot side:

``arm (m_arm) --mount spring/damper-- tool (m_tool) --contact law-- face (m_face)
--link spring/damper-- body (m_body) --support spring/damper-- ground``

* ``m_arm + m_tool`` is the robot's reflected mass along the axis. PyBullet integrates the arm at
  1 kHz; here the arm is a point mass driven by the robot's own free acceleration ``a_free`` (drive,
  gravity, Coriolis projected on the axis), so that a contact of a fraction of a millisecond is
  resolved at microseconds and only its impulse is handed back to PyBullet.
* The tool (sphere, IMU and mount) hangs on the flange by a stiff mount mode. A sub-millisecond
  metal contact is over before the mount has moved, so only the tool's mass takes part; a 0.2 s
  foam contact carries the whole reflected mass (docs/physics.md section 2, "effectively coupled mass").
* The target is a fixed plate (no states); a box wall, whose first bending mode is the face (the
  wall's modal mass on the panel spring, the body grounded); or a PRMS-like surrogate: a pad on a
  light face plate, a spring to the ISO body mass, a soft support to ground.

The contact law is Hunt-Crossley (``envs.physics.contact``), except on foam: a foam block is a
cellular-solid layer (``envs.physics.foam.FoamLayer``, docs/physics.md section 7.1: Avalle's law on a
Winkler layer, rate-independent hysteresis, the layer's lumped mass), integrated by
:func:`_integrate_foam` with the sub-step at most ``FoamLayer.substep_bound_s()``; its layer state lives
in the subsystem and is zeroed on reset and whenever the tool is out of reach (the foam recovers
between contacts). The integration (compiled with numba) is symplectic
Euler with a sub-step chosen from the current contact's time scale (about 150 sub-steps per contact) and from
the chain's linear modes. Output comes in bins of ``bin_dt_s`` (25 us, 40 kHz): mean contact force
and mean tool acceleration per bin, which is what the IMU model and the impulse hand-back need.

:meth:`ImpactSubsystem.step` is one compiled call (:func:`impact_step`, on the state vector
``ImpactSubsystem.state.x`` and the constants ``ImpactSubsystem.constants``);
:meth:`ImpactSubsystem.step_reference` is the same step in Python around the compiled integrators,
equal to it bit for bit (tested). numba's cache keys a compiled function on its own file only: the
kernels here compile in ``envs.physics.foam``'s ``foam_substep``, so a change there must change this
file too (count up the callee revision comment below the imports); ``envs.world.coupling``
compiles in :func:`impact_step` and counts its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy.special import gamma

from envs.physics.contact import HuntCrossley, power_law_contact_time
from envs.physics.foam import FoamLayer, FoamSpec, foam_substep
from envs.physics.materials import Specimen
from envs.validate import check_positive

# Callee revision 2 (see the module docstring): 1, the compiled step; 2, foam_static_force reads its tables
# through foam._laws_at (one Hermite basis per strain).

__all__ = [
    "ImpactResult",
    "ImpactStep",
    "ImpactSubsystem",
    "TargetDynamics",
    "ToolMount",
    "impact_step",
    "simulate_impact",
]

_INF = math.inf
# Approach speeds below this set the Hunt-Crossley damping as if at this speed: a resting re-contact
# would otherwise get an unbounded alpha = c / v_in.
_MIN_DAMPING_SPEED = 0.01  # m/s
# Contacts that start closing slower than this are not impacts: no fine sub-stepping for them.
_SLOW_CONTACT_MPS = 0.005


@dataclass(frozen=True, kw_only=True)
class ToolMount:
    """The tool's local mass and the mount mode that couples it to the flange.

    Attributes:
        tool_mass_kg: sphere, IMU housing and mount, the mass that takes part in very short contacts.
        mount_freq_hz: natural frequency of the tool on the flange against the arm's mass; ``None``
            makes the tool rigid with the arm (a single point mass).
        mount_damping_ratio: damping ratio of that mode.
    """

    tool_mass_kg: float
    mount_freq_hz: float | None = 500.0  # flange/tool local mode, "several 100 Hz" (docs/physics.md section 3) [R]
    mount_damping_ratio: float = 0.04  # [R]

    def __post_init__(self) -> None:
        check_positive("tool_mass_kg", self.tool_mass_kg, unit="kg")
        if self.mount_freq_hz is not None:
            check_positive("mount_freq_hz", self.mount_freq_hz, unit="Hz; or None: a rigid tool")


@dataclass(frozen=True, kw_only=True)
class TargetDynamics:
    """Target chain behind the contact surface; ``face_mass_kg = inf`` is a fixed plate.

    Attributes:
        face_mass_kg: mass of the contacted face (inf: rigidly fixed).
        link_stiffness_n_per_m: spring from face to body (or to ground if ``body_mass_kg`` is inf).
        link_damping_ns_per_m: damper in parallel with that spring.
        body_mass_kg: mass behind the spring (inf: ground).
        support_stiffness_n_per_m: spring from body to ground.
        support_damping_ns_per_m: damper from body to ground.
    """

    face_mass_kg: float = _INF
    link_stiffness_n_per_m: float = 0.0
    link_damping_ns_per_m: float = 0.0
    body_mass_kg: float = _INF
    support_stiffness_n_per_m: float = 0.0
    support_damping_ns_per_m: float = 0.0

    def __post_init__(self) -> None:
        if not self.face_mass_kg > 0.0 or not self.body_mass_kg > 0.0:
            raise ValueError(f"masses must be positive, got {self.face_mass_kg!r}, {self.body_mass_kg!r}")
        if math.isfinite(self.face_mass_kg) and not self.link_stiffness_n_per_m > 0.0:
            raise ValueError("a movable face needs a positive link_stiffness_n_per_m")

    @classmethod
    def surrogate(
        cls,
        *,
        stiffness_n_per_m: float,
        mass_kg: float,
        face_mass_kg: float,
        spring_damping_ratio: float,
        support_freq_hz: float,
        support_damping_ratio: float,
    ) -> TargetDynamics:
        """A PRMS-like body surrogate: face plate, ISO spring, ISO effective mass, soft support."""
        mu = 1.0 / (1.0 / face_mass_kg + 1.0 / mass_kg)
        w_s = 2.0 * math.pi * support_freq_hz
        return cls(
            face_mass_kg=face_mass_kg,
            link_stiffness_n_per_m=stiffness_n_per_m,
            link_damping_ns_per_m=2.0 * spring_damping_ratio * math.sqrt(stiffness_n_per_m * mu),
            body_mass_kg=mass_kg,
            support_stiffness_n_per_m=mass_kg * w_s**2,
            support_damping_ns_per_m=2.0 * support_damping_ratio * mass_kg * w_s,
        )

    @classmethod
    def panel(cls, *, stiffness_n_per_m: float, modal_mass_kg: float, damping_ratio: float) -> TargetDynamics:
        """A box wall's first bending mode: its modal mass on the panel spring to ground."""
        return cls(
            face_mass_kg=modal_mass_kg,
            link_stiffness_n_per_m=stiffness_n_per_m,
            link_damping_ns_per_m=2.0 * damping_ratio * math.sqrt(stiffness_n_per_m * modal_mass_kg),
        )

    @classmethod
    def for_specimen(cls, specimen: Specimen) -> TargetDynamics:
        """The target of a drawn specimen: a fixed plate, a box wall's bending panel, or the PRMS-like
        surrogate of its body region."""
        body = specimen.material.body
        if specimen.panel_mass_kg is not None:
            return cls.panel(
                stiffness_n_per_m=specimen.panel_stiffness_n_per_m,
                modal_mass_kg=specimen.panel_mass_kg,
                damping_ratio=specimen.panel_damping_ratio,
            )
        if body is None:
            return cls()
        return cls.surrogate(
            stiffness_n_per_m=specimen.body_stiffness_n_per_m,
            mass_kg=specimen.body_mass_kg,
            face_mass_kg=body.face_mass_kg,
            spring_damping_ratio=body.spring_damping_ratio,
            support_freq_hz=body.support_freq_hz,
            support_damping_ratio=body.support_damping_ratio,
        )

    @property
    def is_fixed(self) -> bool:
        """True for a rigidly fixed plate."""
        return math.isinf(self.face_mass_kg)

    def fastest_period_s(self) -> float:
        """Shortest natural period of the target chain alone (inf for a fixed plate)."""
        if self.is_fixed:
            return _INF
        k = self.link_stiffness_n_per_m
        return 2.0 * math.pi * math.sqrt(self.face_mass_kg / k)


@dataclass
class ImpactStep:
    """Output of one world step of the impact subsystem.

    Attributes:
        force_n: mean normal contact force on the tool in each bin, N (>= 0).
        tool_acc_mps2: mean tool acceleration along the approach axis in each bin, m/s^2.
        impulse_ns: contact impulse on the tool over the step, N s (pushes the tool back).
        in_contact: whether the tool touches the target at the end of the step.
    """

    force_n: NDArray[np.float64]
    tool_acc_mps2: NDArray[np.float64]
    impulse_ns: float
    in_contact: bool


# The subsystem's state vector (ImpactSubsystem.state.x): the first ten entries are what _integrate
# takes; the compiled step (impact_step) reads and writes all of them.
_STATE_FIELDS = (
    "s_arm",  # the arm's position on the axis, m
    "v_arm",  # its velocity, m/s
    "u",  # tool deflection relative to the arm, m
    "du",  # its rate, m/s
    "w_face",  # the face's position, m
    "v_face",
    "w_body",  # the body's position, m
    "v_body",
    "in_contact",  # 1.0 in contact, 0.0 not
    "alpha",  # the current contact's Hunt-Crossley damping, s/m
    "contact_age_s",  # time since the current contact began
    "impact_time_s",  # contact time expected for the current contact's impact
    "tool_share",  # tool mass over reflected mass, from the last step
)
_X_IN_CONTACT, _X_ALPHA, _X_AGE, _X_IMPACT_TIME, _X_TOOL_SHARE = 8, 9, 10, 11, 12


class _State:
    """The subsystem's state, by name, over one float64 vector :attr:`x` (what the compiled step takes)."""

    __slots__ = ("x",)

    def __init__(self) -> None:
        self.x = np.zeros(len(_STATE_FIELDS))

    def __repr__(self) -> str:
        return "_State(" + ", ".join(f"{name}={getattr(self, name)!r}" for name in _STATE_FIELDS) + ")"


def _state_field(index: int) -> property:
    def get(self: _State) -> float:
        return float(self.x[index])

    def put(self: _State, value: float) -> None:
        self.x[index] = value

    return property(get, put)


def _get_in_contact(self: _State) -> bool:
    return bool(self.x[_X_IN_CONTACT] > 0.5)


def _put_in_contact(self: _State, value: bool) -> None:
    self.x[_X_IN_CONTACT] = 1.0 if value else 0.0


for _i, _name in enumerate(_STATE_FIELDS):
    setattr(_State, _name, _state_field(_i))
_State.in_contact = property(_get_in_contact, _put_in_contact)

# The constants of the compiled step (ImpactSubsystem.constants), by index.
(
    _P_K,
    _P_N,
    _P_C,
    _P_TOOL_KG,
    _P_MOUNT_HZ,  # NaN: a rigid tool
    _P_MOUNT_ZETA,
    _P_FACE_KG,
    _P_LINK_K,
    _P_LINK_C,
    _P_BODY_KG,
    _P_SUPPORT_K,
    _P_SUPPORT_C,
    _P_BIN_S,
    _P_SUBSTEPS,
    _P_FOAM_DT_S,  # inf: no foam
    _P_HAS_FOAM,
    _P_FASTEST_S,
    _P_TC_INTEGRAL,
) = range(18)
_N_CONSTANTS = 18


class ImpactSubsystem:
    """Sub-stepped 1-D contact between the robot's tool and a target.

    Args:
        contact: contact law between tool and face.
        target: the target chain.
        mount: the tool and its mount mode.
        bin_dt_s: output bin width, s (25 us gives 40 kHz, 4 x the 10 kHz IMU rate).
        substeps_per_contact: sub-steps per expected contact duration.
        foam: a foam layer (docs/physics.md section 7.1) in place of ``contact``'s power law; it needs a
            fixed target (the block is rigidly backed). None: the power law.
    """

    def __init__(
        self,
        *,
        contact: HuntCrossley,
        target: TargetDynamics,
        mount: ToolMount,
        bin_dt_s: float = 25e-6,
        substeps_per_contact: int = 150,
        foam: FoamSpec | None = None,
    ) -> None:
        check_positive("bin_dt_s", bin_dt_s, unit="s")
        if foam is not None and not target.is_fixed:
            raise ValueError(f"a foam layer needs a fixed target (a rigidly backed block), got {target!r}")
        if not (isinstance(substeps_per_contact, int) and substeps_per_contact >= 1):
            raise ValueError(f"substeps_per_contact must be a positive integer, got {substeps_per_contact!r}")
        self.foam = FoamLayer(foam) if foam is not None else None
        self._foam_dt_s = self.foam.substep_bound_s() if self.foam is not None else _INF
        self._contact = contact
        self._target = target
        self._bin_dt_s = bin_dt_s
        self._substeps_per_contact = substeps_per_contact
        self._c = contact.damping_c
        self.state = _State()
        p = np.zeros(_N_CONSTANTS)
        p[_P_K], p[_P_N], p[_P_C] = contact.stiffness, contact.exponent, self._c
        p[_P_FACE_KG], p[_P_LINK_K], p[_P_LINK_C] = (
            target.face_mass_kg,
            target.link_stiffness_n_per_m,
            target.link_damping_ns_per_m,
        )
        p[_P_BODY_KG], p[_P_SUPPORT_K], p[_P_SUPPORT_C] = (
            target.body_mass_kg,
            target.support_stiffness_n_per_m,
            target.support_damping_ns_per_m,
        )
        p[_P_BIN_S], p[_P_SUBSTEPS], p[_P_FOAM_DT_S] = bin_dt_s, float(substeps_per_contact), self._foam_dt_s
        p[_P_HAS_FOAM], p[_P_FASTEST_S] = float(self.foam is not None), target.fastest_period_s()
        p[_P_TC_INTEGRAL] = _contact_time_integral(contact.exponent)
        self.constants = p
        self.mount = mount
        # What the compiled step takes besides the state and the constants: _integrate's parameter
        # vector (scratch) and the foam layer's arrays (placeholders of the same types without foam).
        layer = self.foam
        if layer is None:
            self._foam_args = (np.zeros(6), np.zeros(11), np.zeros((4, 2)), np.zeros(2))
        else:
            self._foam_args = (layer.state, layer.params, layer.tables, layer.loss_exponents)
        self.args = (self.state.x, p, np.zeros(14), *self._foam_args)  # what impact_step takes, in order

    @property
    def contact(self) -> HuntCrossley:
        """The contact law between tool and face."""
        return self._contact

    @property
    def target(self) -> TargetDynamics:
        """The target chain."""
        return self._target

    @property
    def bin_dt_s(self) -> float:
        """The output bin width, s."""
        return self._bin_dt_s

    @property
    def substeps_per_contact(self) -> int:
        """Sub-steps per expected contact duration."""
        return self._substeps_per_contact

    @property
    def mount(self) -> ToolMount:
        """The tool and its mount mode (settable: the world draws a mount frequency per episode)."""
        return self._mount

    @mount.setter
    def mount(self, mount: ToolMount) -> None:
        self._mount = mount
        p = self.constants
        p[_P_TOOL_KG] = mount.tool_mass_kg
        p[_P_MOUNT_HZ] = math.nan if mount.mount_freq_hz is None else mount.mount_freq_hz
        p[_P_MOUNT_ZETA] = mount.mount_damping_ratio

    def reset(self, *, s_arm_m: float = -1.0, v_arm_mps: float = 0.0) -> None:
        """Zero every internal state; the arm starts at ``s_arm_m`` (negative: away from the target)."""
        x = self.state.x
        x[:] = 0.0
        x[0], x[1] = s_arm_m, v_arm_mps
        if self.foam is not None:
            self.foam.reset()

    # ------------------------------------------------------------------ helpers
    def _mount_constants(self, reflected_mass_kg: float) -> tuple[float, float, float, float]:
        """Tool mass, arm mass, mount stiffness and damping for the current reflected mass."""
        m_t = self.mount.tool_mass_kg
        if self.mount.mount_freq_hz is None:
            return reflected_mass_kg, _INF, 0.0, 0.0
        m_a = max(reflected_mass_kg - m_t, 0.1 * m_t)
        mu = m_t * m_a / (m_t + m_a)
        w = 2.0 * math.pi * self.mount.mount_freq_hz
        k_w = mu * w * w
        return m_t, m_a, k_w, 2.0 * self.mount.mount_damping_ratio * math.sqrt(k_w * mu)

    def _params(self, m_t: float, m_a: float, k_w: float, c_w: float, free_acc: float) -> NDArray[np.float64]:
        """The parameter vector of :func:`_integrate` for this contact law and target."""
        tgt = self.target
        return np.array(
            [
                self.contact.stiffness,
                self.contact.exponent,
                self._c,
                m_t,
                m_a,
                k_w,
                c_w,
                tgt.face_mass_kg,
                tgt.link_stiffness_n_per_m,
                tgt.link_damping_ns_per_m,
                tgt.body_mass_kg,
                tgt.support_stiffness_n_per_m,
                tgt.support_damping_ns_per_m,
                free_acc,
            ]
        )

    def centre_of_mass(self) -> tuple[float, float]:
        """Position and velocity on the axis of the robot side's centre of mass (arm and tool)."""
        x = self.state.x
        share = x[_X_TOOL_SHARE]
        return float(x[0] + share * x[2]), float(x[1] + share * x[3])

    def quiescent(self) -> bool:
        """Whether the tool's mount mode and the target are at rest (nothing to integrate)."""
        return self.tool_quiescent() and self.target_quiescent()

    def tool_quiescent(self) -> bool:
        """Whether the tool's mount mode is at rest."""
        st = self.state
        return abs(st.u) < 1e-10 and abs(st.du) < 1e-7

    def target_quiescent(self) -> bool:
        """Whether the target (a surrogate's face and body) is at rest."""
        st = self.state
        return abs(st.w_face) < 1e-9 and abs(st.v_face) < 1e-7 and abs(st.w_body) < 1e-9 and abs(st.v_body) < 1e-7

    def relax_target(self, n_bins: int) -> None:
        """Advance only the target over ``n_bins`` bins, the tool being away (no contact possible)."""
        st, tgt = self.state, self.target
        if tgt.is_fixed:
            return
        x = np.array([-1.0, 0.0, 0.0, 0.0, st.w_face, st.v_face, st.w_body, st.v_body, 0.0, 0.0])
        params = self._params(1.0, _INF, 0.0, 0.0, 0.0)  # a rigid tool far away
        n_sub = max(1, math.ceil(self.bin_dt_s / (tgt.fastest_period_s() / 60.0)))
        scratch = np.empty(n_bins)
        _integrate(x, params, n_sub, self.bin_dt_s / n_sub, self.bin_dt_s, scratch, np.empty(n_bins))
        st.w_face, st.v_face, st.w_body, st.v_body = x[4:8].tolist()

    # ------------------------------------------------------------------ main step
    def step(
        self,
        *,
        n_bins: int,
        s_arm_m: float,
        v_arm_mps: float,
        reflected_mass_kg: float,
        free_acc_mps2: float,
    ) -> ImpactStep:
        """Advance ``n_bins`` bins (one compiled call, :func:`impact_step`).

        Args:
            n_bins: number of output bins (the world step is ``n_bins * bin_dt_s``).
            s_arm_m: the world's arm position on the approach axis (0: tool touches the undeformed
                surface), m. Used while out of contact; in contact the subsystem keeps its own.
            v_arm_mps: the world's arm velocity on the axis, m/s.
            reflected_mass_kg: the robot's reflected mass along the axis at the tool, kg.
            free_acc_mps2: the robot's acceleration along the axis without contact, m/s^2.
        """
        force, acc = np.empty(n_bins), np.empty(n_bins)
        impulse = impact_step(
            *self.args, float(s_arm_m), float(v_arm_mps), float(reflected_mass_kg), float(free_acc_mps2), force, acc
        )
        return ImpactStep(force_n=force, tool_acc_mps2=acc, impulse_ns=impulse, in_contact=self.state.in_contact)

    def step_reference(
        self,
        *,
        n_bins: int,
        s_arm_m: float,
        v_arm_mps: float,
        reflected_mass_kg: float,
        free_acc_mps2: float,
    ) -> ImpactStep:
        """:meth:`step` in Python around the compiled integrators: the reference the compiled step is
        tested against (bit for bit), and the world's ``compiled=False`` path."""
        st = self.state
        dt_step = n_bins * self.bin_dt_s
        m_t, m_a, k_w, c_w = self._mount_constants(reflected_mass_kg)
        st.tool_share = share = 0.0 if math.isinf(m_a) else m_t / (m_t + m_a)
        if not st.in_contact:
            # The world's rigid arm is the chain's centre of mass (arm plus tool on its mount). Out of
            # contact the world places it; in contact the subsystem's own state rules, and the world is
            # moved onto it after each step (ImpactWorld), so the two never drift apart.
            st.s_arm = s_arm_m - share * st.u
            st.v_arm = v_arm_mps - share * st.du
        tgt = self.target
        rigid_tool = math.isinf(m_a)

        gap = st.w_face - (st.s_arm + st.u)
        closing = max(st.v_arm + st.du - st.v_face, 0.0)
        # Twice the distance the gap can close in this step, plus 10 um: an onset is never skipped.
        reach = 2.0 * closing * dt_step + abs(free_acc_mps2) * dt_step**2 + 1e-5
        force = np.zeros(n_bins)
        acc = np.zeros(n_bins)
        foam = self.foam
        if foam is not None and not st.in_contact and gap > reach:
            foam.reset()  # out of reach: the layer has recovered by the next contact (docs/physics.md section 7.1)
        if not st.in_contact and gap > reach and self.quiescent():
            st.s_arm += st.v_arm * dt_step + 0.5 * free_acc_mps2 * dt_step**2
            st.v_arm += free_acc_mps2 * dt_step
            acc[:] = free_acc_mps2
            return ImpactStep(force_n=force, tool_acc_mps2=acc, impulse_ns=0.0, in_contact=False)

        # Sub-step size: resolve the contact (if one can happen) and every linear mode.
        periods = [tgt.fastest_period_s()]
        if not rigid_tool:
            periods.append(2.0 * math.pi * math.sqrt(m_t * m_a / ((m_t + m_a) * k_w)))
        dt_sub = min(periods) / 60.0
        law = self.contact
        m_c = m_t if tgt.is_fixed else 1.0 / (1.0 / m_t + 1.0 / tgt.face_mass_kg)
        onset_possible = not st.in_contact and gap <= reach
        if foam is not None:
            dt_sub = min(dt_sub, self._foam_dt_s)  # the layer's stable sub-step (FoamLayer.substep_bound_s)
        elif (onset_possible and closing > _SLOW_CONTACT_MPS) or (
            st.in_contact and st.contact_age_s < 2.0 * st.impact_time_s
        ):
            # An impact: ~150 sub-steps over the contact time expected at this closing speed.
            t_c = power_law_contact_time(m_c, law.stiffness, law.exponent, max(closing, _SLOW_CONTACT_MPS))
            if onset_possible:
                st.impact_time_s = t_c
            dt_sub = min(dt_sub, t_c / self.substeps_per_contact)
        elif (st.in_contact or onset_possible) and not tgt.is_fixed:
            # Sustained or creeping contact: the tool side is implicit in the contact (see the loop);
            # the light face of a surrogate is explicit, so resolve its mode on the pad.
            delta = max(-gap, 0.0) * 1.5 + 1e-7
            k_lin = law.exponent * law.stiffness * delta ** (law.exponent - 1.0)
            dt_sub = min(dt_sub, 2.0 * math.pi * math.sqrt(tgt.face_mass_kg / k_lin) / 20.0)
        n_sub = max(1, math.ceil(self.bin_dt_s / dt_sub))
        h = self.bin_dt_s / n_sub

        x = np.array(
            [
                st.s_arm,
                st.v_arm,
                st.u,
                st.du,
                st.w_face,
                st.v_face,
                st.w_body,
                st.v_body,
                1.0 if st.in_contact else 0.0,
                st.alpha,
            ]
        )
        params = self._params(m_t, m_a, k_w, c_w, free_acc_mps2)
        if foam is None:
            impulse = _integrate(x, params, n_sub, h, self.bin_dt_s, force, acc)
        else:
            impulse = _integrate_foam(
                x,
                params,
                n_sub,
                h,
                self.bin_dt_s,
                force,
                acc,
                foam.state,
                foam.params,
                foam.tables,
                foam.loss_exponents,
            )
        st.s_arm, st.v_arm, st.u, st.du, st.w_face, st.v_face, st.w_body, st.v_body = x[:8].tolist()
        in_c, alpha = bool(x[8] > 0.5), float(x[9])
        st.contact_age_s = st.contact_age_s + dt_step if in_c and st.in_contact else 0.0
        st.in_contact, st.alpha = in_c, alpha
        return ImpactStep(force_n=force, tool_acc_mps2=acc, impulse_ns=impulse, in_contact=in_c)


@dataclass(frozen=True)
class ImpactResult:
    """One free impact, from :func:`simulate_impact`.

    Attributes:
        peak_force_n: highest bin-mean contact force, N.
        contact_duration_s: time with non-zero contact force, s.
        rebound_speed_mps: speed of the tool leaving the target, m/s (>= 0 away from it).
        force_n: contact force per bin, N.
        bin_dt_s: bin width, s.
    """

    peak_force_n: float
    contact_duration_s: float
    rebound_speed_mps: float
    force_n: NDArray[np.float64]
    bin_dt_s: float


def simulate_impact(
    *,
    contact: HuntCrossley,
    target: TargetDynamics,
    mass_kg: float,
    speed_mps: float,
    mount: ToolMount | None = None,
    bin_dt_s: float = 5e-6,
    max_time_s: float = 1.0,
    foam: FoamSpec | None = None,
) -> ImpactResult:
    """A free mass (no drive, no gravity) hitting the target at ``speed_mps``; for closed-form checks.

    With ``mount=None`` the impactor is one rigid mass ``mass_kg``; otherwise ``mass_kg`` is the
    reflected mass and ``mount`` its tool. ``foam``: a foam layer in place of ``contact``'s law.
    """
    check_positive("speed_mps", speed_mps, unit="m/s")
    mount = mount or ToolMount(tool_mass_kg=mass_kg, mount_freq_hz=None)
    sub = ImpactSubsystem(contact=contact, target=target, mount=mount, bin_dt_s=bin_dt_s, foam=foam)
    sub.reset(s_arm_m=-1e-7, v_arm_mps=speed_mps)
    chunk = 200
    forces: list[NDArray[np.float64]] = []
    started = False
    t = 0.0
    st = sub.state
    while t < max_time_s:
        # Keep the subsystem on its own trajectory: in free flight the "world" is the subsystem.
        out = sub.step(n_bins=chunk, s_arm_m=st.s_arm, v_arm_mps=st.v_arm, reflected_mass_kg=mass_kg, free_acc_mps2=0.0)
        forces.append(out.force_n)
        t += chunk * bin_dt_s
        started = started or out.impulse_ns > 0.0
        if started and not out.in_contact and out.force_n[-1] == 0.0 and _left_for_good(sub):
            break
    force = np.concatenate(forces)
    touching = np.flatnonzero(force > 0.0)
    duration = (touching[-1] - touching[0] + 1) * bin_dt_s if touching.size else 0.0
    rebound = -(st.v_arm + st.du)
    return ImpactResult(
        peak_force_n=float(force.max()),
        contact_duration_s=float(duration),
        rebound_speed_mps=float(rebound),
        force_n=force,
        bin_dt_s=bin_dt_s,
    )


def _left_for_good(sub: ImpactSubsystem) -> bool:
    """Whether a separated tool can no longer meet the target (for :func:`simulate_impact`).

    A fixed plate or a body surrogate: the first separation ends the impact. A box wall's face rings
    on its panel spring after a tap and can meet the tool again: the impact ends once the tool moves
    away beyond the face's reach (the amplitude its energy allows).
    """
    tgt, st = sub.target, sub.state
    if tgt.is_fixed or math.isfinite(tgt.body_mass_kg):
        return True
    moving_away = st.v_arm + st.tool_share * st.du < 0.0
    reach = math.sqrt(st.w_face**2 + tgt.face_mass_kg * st.v_face**2 / tgt.link_stiffness_n_per_m)
    return moving_away and st.s_arm + st.u < -reach


def _contact_time_integral(exponent: float) -> float:
    """``I(n)`` of :func:`envs.physics.contact.power_law_contact_time`: the contact time over ``2 delta_max / v``."""
    p = 1.0 / (exponent + 1.0)
    return math.sqrt(math.pi) * float(gamma(1.0 + p) / gamma(0.5 + p))


@njit(cache=True)
def impact_step(
    x, p, ip, fstate, fparams, ftables, fk, s_world, v_world, reflected, free_acc, force, acc
):  # pragma: no cover - compiled
    """:meth:`ImpactSubsystem.step_reference` in one compiled call (the same arithmetic, bit for bit).

    Args:
        x: the state vector (``ImpactSubsystem.state.x``, see ``_STATE_FIELDS``), updated in place.
        p: the constants (``ImpactSubsystem.constants``, see the ``_P_`` indices).
        ip: (14,) scratch: :func:`_integrate`'s parameter vector.
        fstate, fparams, ftables, fk: the foam layer's arrays (placeholders without foam).
        s_world, v_world: the world's arm position (m) and velocity (m/s) on the axis.
        reflected: the robot's reflected mass along the axis at the tool, kg.
        free_acc: the robot's acceleration along the axis without contact, m/s^2.
        force, acc: (bins,) the mean contact force (N) and tool acceleration (m/s^2) per bin.

    Returns:
        The contact impulse on the tool over the step, N s.
    """
    n_bins = force.size
    bin_dt = p[_P_BIN_S]
    dt_step = n_bins * bin_dt
    # The mount's constants for this reflected mass (ImpactSubsystem._mount_constants).
    m_t = p[_P_TOOL_KG]
    if math.isnan(p[_P_MOUNT_HZ]):
        m_t, m_a, k_w, c_w = reflected, _INF, 0.0, 0.0
    else:
        m_a = max(reflected - m_t, 0.1 * m_t)
        mu = m_t * m_a / (m_t + m_a)
        w = 2.0 * math.pi * p[_P_MOUNT_HZ]
        k_w = mu * w * w
        c_w = 2.0 * p[_P_MOUNT_ZETA] * math.sqrt(k_w * mu)
    rigid_tool = math.isinf(m_a)
    share = 0.0 if rigid_tool else m_t / (m_t + m_a)
    x[_X_TOOL_SHARE] = share
    was_in = x[_X_IN_CONTACT] > 0.5
    if not was_in:
        x[0] = s_world - share * x[2]
        x[1] = v_world - share * x[3]
    m_f = p[_P_FACE_KG]
    fixed = math.isinf(m_f)
    has_foam = p[_P_HAS_FOAM] > 0.5
    gap = x[4] - (x[0] + x[2])
    closing = max(x[1] + x[3] - x[5], 0.0)
    reach = 2.0 * closing * dt_step + abs(free_acc) * dt_step**2 + 1e-5
    if has_foam and not was_in and gap > reach:
        for i in range(fstate.size):
            fstate[i] = 0.0
    quiescent = (
        abs(x[2]) < 1e-10
        and abs(x[3]) < 1e-7
        and abs(x[4]) < 1e-9
        and abs(x[5]) < 1e-7
        and abs(x[6]) < 1e-9
        and abs(x[7]) < 1e-7
    )
    if not was_in and gap > reach and quiescent:
        x[0] += x[1] * dt_step + 0.5 * free_acc * dt_step**2
        x[1] += free_acc * dt_step
        for i in range(n_bins):
            force[i] = 0.0
            acc[i] = free_acc
        return 0.0
    dt_sub = p[_P_FASTEST_S]
    if not rigid_tool:
        dt_sub = min(dt_sub, 2.0 * math.pi * math.sqrt(m_t * m_a / ((m_t + m_a) * k_w)))
    dt_sub = dt_sub / 60.0
    k, n_exp = p[_P_K], p[_P_N]
    m_c = m_t if fixed else 1.0 / (1.0 / m_t + 1.0 / m_f)
    onset_possible = not was_in and gap <= reach
    if has_foam:
        dt_sub = min(dt_sub, p[_P_FOAM_DT_S])
    elif (onset_possible and closing > _SLOW_CONTACT_MPS) or (was_in and x[_X_AGE] < 2.0 * x[_X_IMPACT_TIME]):
        # power_law_contact_time(m_c, k, n, speed), its integral I(n) precomputed.
        speed = max(closing, _SLOW_CONTACT_MPS)
        d_max = ((n_exp + 1.0) * m_c * speed**2 / (2.0 * k)) ** (1.0 / (n_exp + 1.0))
        t_c = 2.0 * d_max / speed * p[_P_TC_INTEGRAL]
        if onset_possible:
            x[_X_IMPACT_TIME] = t_c
        dt_sub = min(dt_sub, t_c / p[_P_SUBSTEPS])
    elif (was_in or onset_possible) and not fixed:
        delta = max(-gap, 0.0) * 1.5 + 1e-7
        k_lin = n_exp * k * delta ** (n_exp - 1.0)
        dt_sub = min(dt_sub, 2.0 * math.pi * math.sqrt(m_f / k_lin) / 20.0)
    n_sub = max(1, math.ceil(bin_dt / dt_sub))
    h = bin_dt / n_sub
    ip[0], ip[1], ip[2], ip[3], ip[4], ip[5], ip[6] = k, n_exp, p[_P_C], m_t, m_a, k_w, c_w
    ip[7], ip[8], ip[9], ip[10] = m_f, p[_P_LINK_K], p[_P_LINK_C], p[_P_BODY_KG]
    ip[11], ip[12], ip[13] = p[_P_SUPPORT_K], p[_P_SUPPORT_C], free_acc
    if has_foam:
        impulse = _integrate_foam(x, ip, n_sub, h, bin_dt, force, acc, fstate, fparams, ftables, fk)
    else:
        impulse = _integrate(x, ip, n_sub, h, bin_dt, force, acc)
    now_in = x[_X_IN_CONTACT] > 0.5
    x[_X_AGE] = x[_X_AGE] + dt_step if now_in and was_in else 0.0
    return impulse


@njit(cache=True)
def _integrate(
    x: NDArray[np.float64],
    p: NDArray[np.float64],
    n_sub: int,
    h: float,
    bin_dt: float,
    force: NDArray[np.float64],
    acc: NDArray[np.float64],
) -> float:  # pragma: no cover - compiled
    """The sub-stepped chain over ``force.size`` bins (symplectic Euler; see the module docstring).

    ``x`` = [s_arm, v_arm, u, du, w_face, v_face, w_body, v_body, in_contact, alpha] is updated in
    place; ``p`` = [k, n, c, m_tool, m_arm, k_mount, c_mount, m_face, k_link, c_link, m_body,
    k_support, c_support, a_free]; an infinite mass is a rigid tool / fixed face / grounded body.
    Writes the mean force and mean tool acceleration per bin and returns the impulse, N s.
    """
    k, n_exp, c_hc, m_t, m_a, k_w, c_w = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    m_f, k_l, c_l, m_b, k_s, c_s, a0 = p[7], p[8], p[9], p[10], p[11], p[12], p[13]
    rigid_tool = math.isinf(m_a)
    fixed = math.isinf(m_f)
    body_ground = math.isinf(m_b)
    s_a, v_a, u, du, w_f, v_f, w_b, v_b = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
    in_c = x[8] > 0.5
    alpha = x[9]
    impulse = 0.0
    for i in range(force.size):
        v_tool_start = v_a + du
        f_bin = 0.0
        for _ in range(n_sub):
            delta = s_a + u - w_f
            f = 0.0
            implicit = 1.0
            if delta > 0.0:
                d_delta = v_a + du - v_f
                if not in_c:
                    in_c = True
                    alpha = c_hc / max(d_delta, _MIN_DAMPING_SPEED)
                spring = k * delta**n_exp
                f = spring * (1.0 + alpha * d_delta)
                if f > 0.0:
                    # Linearly implicit in the contact: the tool's velocity change sees the force's
                    # growth over the sub-step, so a stiff resting contact is stable at any h.
                    k_lin = n_exp * spring / delta
                    implicit = 1.0 / (1.0 + h * (k_lin * (1.0 + alpha * d_delta) * h + alpha * spring) / m_t)
                else:
                    f = 0.0
            else:
                in_c = False
            if rigid_tool:
                a_a = (a0 - f / m_t) * implicit
                v_a += a_a * h
                s_a += v_a * h
            else:
                f_w = k_w * u + c_w * du
                a_a = a0 + f_w / m_a
                a_t = a_a + (a0 - (f + f_w) / m_t - a_a) * implicit
                v_a += a_a * h
                du += (a_t - a_a) * h
                s_a += v_a * h
                u += du * h
            if not fixed:
                if body_ground:
                    f_l = k_l * w_f + c_l * v_f
                else:
                    f_l = k_l * (w_f - w_b) + c_l * (v_f - v_b)
                    v_b += (f_l - k_s * w_b - c_s * v_b) / m_b * h
                    w_b += v_b * h
                v_f += (f - f_l) / m_f * h
                w_f += v_f * h
            f_bin += f
        f_mean = f_bin / n_sub
        force[i] = f_mean
        impulse += f_mean * bin_dt
        acc[i] = (v_a + du - v_tool_start) / bin_dt
    x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7] = s_a, v_a, u, du, w_f, v_f, w_b, v_b
    x[8] = 1.0 if in_c else 0.0
    x[9] = alpha
    return impulse


@njit(cache=True)
def _integrate_foam(x, p, n_sub, h, bin_dt, force, acc, fstate, fparams, ftables, fk):  # pragma: no cover - compiled
    """:func:`_integrate` for a foam layer on a fixed base (``envs.physics.foam.foam_substep`` as the contact).

    Same ``x``, ``p`` (the power-law and target entries unused) and outputs; ``fstate`` is the
    layer's state (updated in place), ``fparams``, ``ftables``, ``fk`` the layer's tables. The tool's
    update is linearly implicit in the layer's tangent stiffness and damping, as
    :func:`~envs.physics.foam.foam_substep` documents.
    """
    m_t, m_a, k_w, c_w, a0 = p[3], p[4], p[5], p[6], p[13]
    rigid_tool = math.isinf(m_a)
    s_a, v_a, u, du = x[0], x[1], x[2], x[3]
    in_c = x[8] > 0.5
    impulse = 0.0
    for i in range(force.size):
        v_tool_start = v_a + du
        f_bin = 0.0
        for _ in range(n_sub):
            delta = s_a + u
            f, k_lin, c_lin = foam_substep(fstate, delta, v_a + du, h, fparams, ftables, fk)
            in_c = delta > 0.0
            implicit = 1.0
            if f > 0.0:
                implicit = 1.0 / (1.0 + h * (k_lin * h + c_lin) / m_t)
            if rigid_tool:
                a_a = (a0 - f / m_t) * implicit
                v_a += a_a * h
                s_a += v_a * h
            else:
                f_w = k_w * u + c_w * du
                a_a = a0 + f_w / m_a
                a_t = a_a + (a0 - (f + f_w) / m_t - a_a) * implicit
                v_a += a_a * h
                du += (a_t - a_a) * h
                s_a += v_a * h
                u += du * h
            f_bin += f
        f_mean = f_bin / n_sub
        force[i] = f_mean
        impulse += f_mean * bin_dt
        acc[i] = (v_a + du - v_tool_start) / bin_dt
    x[0], x[1], x[2], x[3] = s_a, v_a, u, du
    x[8] = 1.0 if in_c else 0.0
    return impulse

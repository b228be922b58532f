"""Structure: the arm's elastic-joint modes and the flange's local modes, as the sensors feel them.

A contact starts the elastic-joint modes of the configuration it meets (``envs.world.modes``: the
generalised eigenproblem of the joint stiffness and Pinocchio's ``M(q)``), driven by the contact
force through the sphere's Jacobian and felt by the IMU through its own; the link-side torque
sensors feel the transmission's ringing (see "The joint readings" below). ``K`` follows the joint-torque load
at the contact's start: the strain-wave gears' three-segment stiffness in series with the rest of the
joint (``envs.physics.transmission.TRANSMISSIONS[robot].stiffness_at(tau_J)``, docs/physics.md section 7.3),
so a lightly loaded joint rings lower than a pressing one; a robot without a transmission model keeps
its constant ``joint_elasticity_nm_per_rad``.

**The gears' kinematic error drives the same modes** (``StructureSpec.gear_error``; by default on for
a robot with a transmission model, the Panda and the iiwa; docs/physics.md section 7.3). Each joint's
strain-wave gear has a transmission error ``e_j(q_j) = a_j sin(2 N q_j + phase_j)`` (amplitude and
phase drawn per episode, ``JointTransmission.draw_mesh``), a displacement source in series with the
gear (Tuttle & Seering 1996): with the motor held by its loop the joint's deflection ``x`` obeys
``M x'' + D x' + K (x - e) = J^T F``, so the modes feel the modal force ``Phi^T K e(q)`` on top of the
contact's. Its response is integrated in a second state of the same modes (linear: it superposes on
the contact's ringing, which keeps its own stop rule), felt by the IMU through its Jacobian like the
contact's, and the link-side torque sensors read its transmitted torque less its static share
too (see "The joint readings" below), so a link at rest reads none, a free link moving well below
its joint resonance (it follows ``e``) reads little, and the tone approaches ``K e`` near and above the
resonance; its frequency is ``2 N |dq| / 2 pi`` and its amplitude follows the load through ``K(tau)``.
The mesh runs from the episode's start (the modes of the start configuration under its gravity load,
when :meth:`Structure.reset` is given them) and, from a contact's start, in that contact's modes; its
physical state (``Phi eta``) carries over when the modes are rebuilt. The flange's local modes
(several 100 Hz to kHz, docs/physics.md section 3) are driven by the normal force along fixed
directions of the sensor frame, drawn per episode. A bank starts with a contact and stops once no
force drives it and what it adds to the sensor is below 1e-4 m/s^2 (about 1/300 of the
accelerometer's noise). Every structural frequency carries a per-episode spread.

**The joint readings** (docs/physics.md section 7.6). By default (``StructureSpec.link_side_readings``)
they are a link-side instrumented joint's: ``q + Phi eta``, ``dq + Phi eta'`` and
``tau - K' Phi (eta - eta_static) - D Phi eta' = tau + M Phi eta''`` (:func:`link_readings`), which balance
the link's momentum, so the momentum observer sees the external torque and none of the modes. With
``link_side_readings=False`` they are the earlier model's, kept bit for bit: the rigid arm's ``q``, ``dq``
and ``tau + K Phi (eta - eta_static)``, the ringing with the opposite sign of the transmission's torque.

:class:`Structure` owns that state; :class:`StructureState` is the layout of what
:func:`structure_step` takes (``Structure.args``, plain tuples).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from envs.model.robots import RobotSpec
from envs.physics.transmission import TRANSMISSIONS, JointTransmission
from envs.validate import check_bool, check_kwargs, check_number, check_positive
from envs.world.modes import ModalBank, ModalKernel, elastic_joint_modes, modal_sensor_block
from envs.world.timing import BIN_DT_S

__all__ = [
    "RING_FLOOR_MPS2",
    "Structure",
    "StructureSpec",
    "StructureState",
    "link_readings",
    "mesh_block",
    "structure_spec",
    "structure_step",
]

RING_FLOOR_MPS2 = 1e-4  # a bank below this (and undriven) stops: about 1/300 of the accelerometer noise


@dataclass(frozen=True, kw_only=True)
class StructureSpec:
    """Structural dynamics seen by the sensors.

    Attributes:
        joint_damping_ratio: damping ratio of the elastic-joint modes [R].
        joint_modes_max_hz: elastic-joint modes above this are dropped (beyond the joint model) [R].
        mount_freq_hz: the tool's mount mode against the arm (the tool's mass comes from the URDF) [R].
        mount_damping_ratio: damping ratio of that mode [R].
        local_freqs_hz: flange/tool local modes felt by the IMU (docs/physics.md section 3: several 100 Hz-kHz) [R].
        local_modal_mass_kg: modal mass of each local mode (larger: weaker) [R].
        local_damping_ratio: damping ratio of the local modes [R].
        frequency_spread: per-episode relative spread of every structural frequency.
        gear_error: drive the gears' kinematic error through the joint modes (docs/physics.md section 7.3).
            None (default): on for a robot with a transmission model (``TRANSMISSIONS``: the Panda, the
            iiwa), off for the others; True on a robot without one is refused. Off, the drive prior's
            meshing tone (``envs.physics.drive_vibration``) stands in for it at the flange. With the old
            joint readings (``link_side_readings=False``) the momentum observer takes the mesh ripple,
            which the rigid links do not answer, for an external torque (2.2 Nm on the Panda's joint 2 in
            free motion, docs/physics.md section 7.3): a known artefact, kept to reproduce it.
        link_side_readings: the joint readings of a link-side instrumented joint (docs/physics.md section
            7.6; default): the encoders read ``q + Phi eta`` and ``dq + Phi eta'`` (the modes' deflection
            and rate on the rigid arm's state) and the torque sensors the transmission's torque on the link,
            ``tau - K' Phi (eta - eta_static) - D Phi eta' = tau + M Phi eta''`` (``K' Phi = M Phi Omega^2``, the
            frequency spread taken as a spread of the joint stiffness), so the link's momentum balances
            and the observer sees no mode. False: the earlier model's readings, bit for bit (determinism
            baseline 7220f475 with ``gear_error=False``): the rigid arm's ``q``, ``dq`` and the ringing torque
            ``+K Phi (eta - eta_static)``, whose sign is the opposite of the transmission's.
        instance_seed: which robot instance the arm is. None (default): each episode draws, from its own
            stream, the relative scale of the structural frequencies (``frequency_spread``) and the gears'
            kinematic error (amplitude and phase per gear, ``JointTransmission.draw_mesh``): a new robot each
            episode. An int >= 0: one physical robot, whose structure and gear assembly are what they are:
            its frequency scale and its gears are drawn once, from ``np.random.default_rng(instance_seed)``
            (the scale first, then the gears), and every episode has them. The episode's stream still makes
            its own draws and discards them, so everything else an episode draws (sensor noise, touches,
            local-mode directions) is what it is with ``instance_seed=None``.
    """

    joint_damping_ratio: float = 0.05
    joint_modes_max_hz: float = 400.0
    mount_freq_hz: float = 500.0
    mount_damping_ratio: float = 0.04
    local_freqs_hz: tuple[float, ...] = (1150.0, 2350.0)
    local_modal_mass_kg: tuple[float, ...] = (2.0, 4.0)
    local_damping_ratio: float = 0.02
    frequency_spread: float = 0.05
    gear_error: bool | None = None
    link_side_readings: bool = True
    instance_seed: int | None = None

    def __post_init__(self) -> None:
        put = object.__setattr__  # frozen: store the checked values (floats, tuples of floats)
        for name in ("joint_damping_ratio", "mount_damping_ratio", "local_damping_ratio"):
            put(self, name, check_number(name, getattr(self, name), lo=0.0, hi=1.0, lo_open=True, hi_open=True))
        for name in ("joint_modes_max_hz", "mount_freq_hz"):
            put(self, name, check_positive(name, getattr(self, name), unit="Hz"))
        put(self, "frequency_spread", check_number("frequency_spread", self.frequency_spread, lo=0.0, hi=0.5))
        for name, unit in (("local_freqs_hz", "Hz"), ("local_modal_mass_kg", "kg")):
            value = getattr(self, name)
            if isinstance(value, (str, bytes)) or not isinstance(value, (tuple, list)) or not value:
                raise ValueError(f"{name} must be a non-empty sequence of positive numbers ({unit}), got {value!r}")
            put(self, name, tuple(check_positive(f"{name}[{i}]", v, unit=unit) for i, v in enumerate(value)))
        if len(self.local_freqs_hz) != len(self.local_modal_mass_kg):
            raise ValueError(
                f"local_freqs_hz and local_modal_mass_kg must have one entry per local mode, got "
                f"{len(self.local_freqs_hz)} and {len(self.local_modal_mass_kg)}"
            )
        if self.gear_error is not None:
            check_bool("gear_error", self.gear_error)
        check_bool("link_side_readings", self.link_side_readings)
        seed = self.instance_seed
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ValueError(f"instance_seed must be None or an int >= 0 (one robot instance), got {seed!r}")
        if seed is not None:
            put(self, "instance_seed", int(seed))

    def gear_error_for(self, has_transmission: bool) -> bool:
        """``gear_error`` for a robot with (or without) a transmission model (None: on where it has one)."""
        return has_transmission if self.gear_error is None else self.gear_error


def structure_spec(value: StructureSpec | Mapping[str, Any] | None, *, where: str = "structure") -> StructureSpec:
    """A :class:`StructureSpec` from an env's ``structure`` make kwarg (JSON-simple: a mapping of its fields).

    Args:
        value: None (the defaults), a :class:`StructureSpec`, or a mapping of some of its fields, e.g.
            ``{"gear_error": False, "link_side_readings": False}`` (the first version's readings).
        where: who takes it, for the messages.

    Raises:
        ValueError: another type, a field it does not have (naming the closest), or a bad value.
    """
    if value is None:
        return StructureSpec()
    if isinstance(value, StructureSpec):
        return value
    if not isinstance(value, Mapping):
        raise ValueError(
            f"{where} must be a mapping of StructureSpec fields or a StructureSpec, "
            f"got {type(value).__name__} {value!r}"
        )
    check_kwargs(value, tuple(f.name for f in fields(StructureSpec)), where)
    return StructureSpec(**value)


class StructureState(NamedTuple):
    """The two banks with their input and output maps, as :func:`structure_step` takes them.

    Attributes:
        joint: the elastic-joint bank (a one-mode placeholder while it is idle).
        joint_gain: (m,) modal force per newton of normal contact force.
        joint_lin: (3, m) the IMU's linear acceleration per unit modal acceleration, world frame.
        joint_ang: (3, m) the IMU's angular velocity per unit modal velocity, world frame.
        joint_tau: (dof, m) the first version's ringing torque per unit modal displacement (``K Phi``; the link
            side's readings use ``link_tau``), Nm.
        joint_omega2: (m,) squared natural frequencies, (rad/s)^2.
        local: the local bank.
        local_gain: (l,) modal force per newton (the inverse modal masses).
        local_dirs: (3, l) each local mode's direction in the sensor frame.
        local_rate: (3, l) zeros: the local modes turn nothing.
        eye: (3, 3) identity (the local modes act in the sensor frame).
        active: (3,) bool: whether the joint bank rings from a contact, the local bank rings, and the
            gears' kinematic error drives the joint modes (updated in place).
        ring: (dof,) the transmission's ringing torque of the latest step, Nm (updated in place).
        mesh_state: (m, 2) the joint modes' response to the kinematic error (displacement, velocity).
        mesh_gain: (m, dof) modal force per unit of each joint's ``sin(2 N q + phase)``: ``Phi^T K diag(a)``
            (with ``link_side``: ``Omega^2 Phi^T M diag(a)``, the spread taken as the stiffness's), Nm.
        mesh_phase: (dof,) each gear's phase, rad.
        mesh_ratio: the gear ratio ``N``.
        mesh_scratch: (4, dof) the sine and cosine of each gear's angle and of its increment per bin.
        mesh_force: (m,) scratch: the kinematic error's modal force at the latest step's end.
        joint_phi: (dof, m) the joint modes' shapes ``Phi`` (mass-normalised), rad per unit modal displacement.
        link_tau: (dof, m) ``M Phi Omega^2``: the link-side torque per unit modal displacement from its static
            share, Nm (read with ``link_side``).
        link_damp: (dof, m) ``M Phi 2 zeta Omega``: the link-side torque per unit modal velocity, Nm s.
        link_read: (2, dof) the link side's joint position and velocity of the latest step (written with
            ``link_side``), rad and rad/s.
        link_side: whether the joint readings are the link side's (``StructureSpec.link_side_readings``).
    """

    joint: ModalKernel
    joint_gain: NDArray[np.float64]
    joint_lin: NDArray[np.float64]
    joint_ang: NDArray[np.float64]
    joint_tau: NDArray[np.float64]
    joint_omega2: NDArray[np.float64]
    local: ModalKernel
    local_gain: NDArray[np.float64]
    local_dirs: NDArray[np.float64]
    local_rate: NDArray[np.float64]
    eye: NDArray[np.float64]
    active: NDArray[np.bool_]
    ring: NDArray[np.float64]
    mesh_state: NDArray[np.float64]
    mesh_gain: NDArray[np.float64]
    mesh_phase: NDArray[np.float64]
    mesh_ratio: float
    mesh_scratch: NDArray[np.float64]
    mesh_force: NDArray[np.float64]
    joint_phi: NDArray[np.float64]
    link_tau: NDArray[np.float64]
    link_damp: NDArray[np.float64]
    link_read: NDArray[np.float64]
    link_side: bool


class Structure:
    """The structural modes of one arm, started by contacts and rung down in free motion.

    Args:
        spec: the structural dynamics.
        robot: the robot (its joint elasticity and joint count).
        transmission: the joints' transmissions (load-dependent stiffness, kinematic error); default the
            robot's entry of ``TRANSMISSIONS`` (None there: the constant elasticity and no kinematic error).
    """

    def __init__(self, spec: StructureSpec, robot: RobotSpec, *, transmission: JointTransmission | None = None) -> None:
        self.spec = spec
        self.dof = robot.dof
        self.joint_elasticity = np.asarray(robot.joint_elasticity_nm_per_rad, dtype=float)
        # Load-dependent joint stiffness and kinematic error (docs/physics.md section 7.3); None: neither.
        self.transmission = transmission if transmission is not None else TRANSMISSIONS.get(robot.name)
        if self.transmission is not None and self.transmission.dof != robot.dof:
            raise ValueError(f"the transmission has {self.transmission.dof} joints, the robot {robot.dof}")
        if spec.gear_error is True and self.transmission is None:
            raise ValueError(
                f"gear_error=True needs a transmission model; robot {robot.name!r} has none "
                f"(robots with one: {', '.join(TRANSMISSIONS)})"
            )
        self.contact_stiffness = self.joint_elasticity  # the stiffness of the latest contact's modes, Nm/rad
        self.freq_scale = 1.0
        self.mount_freq_hz = spec.mount_freq_hz
        # One robot instance (StructureSpec.instance_seed): its frequency scale and gears, drawn once.
        self._instance: tuple[float, tuple[NDArray[np.float64], NDArray[np.float64]] | None] | None = None
        if spec.instance_seed is not None:
            unit = np.random.default_rng(spec.instance_seed)
            scale = float(np.exp(unit.uniform(-spec.frequency_spread, spec.frequency_spread)))
            self._instance = (scale, self.transmission.draw_mesh(unit) if self.transmission is not None else None)
        self.joint_modes: ModalBank | None = None
        dof, n_local = robot.dof, len(spec.local_freqs_hz)
        self._active = np.zeros(3, dtype=np.bool_)
        self._ring = np.zeros(dof)
        self.mesh_amplitude_rad = np.zeros(dof)  # this episode's kinematic error per gear
        self.mesh_phase_rad = np.zeros(dof)
        self._mesh_ratio = float(self.transmission.gear_ratio) if self.transmission is not None else 1.0
        self._mesh_scratch = np.zeros((4, dof))
        # The kinematic error on (docs/physics.md section 7.3), and the joint readings carrying the modes (7.6).
        self.gear_error = spec.gear_error_for(self.transmission is not None)
        self.link_side = spec.link_side_readings
        self._link_read = np.zeros((2, dof))
        self._phi: NDArray[np.float64] | None = None  # the joint modes' shapes (None: idle placeholder)
        self._idle_joint = (
            tuple(ModalKernel(np.zeros((1, 2, 2)), np.zeros((1, 2)), np.zeros((1, 2)), BIN_DT_S)),
            np.zeros(1),
            np.zeros((3, 1)),
            np.zeros((3, 1)),
            np.zeros((dof, 1)),
            np.ones(1),
        )
        self._local_gain = 1.0 / np.array(spec.local_modal_mass_kg, dtype=float)
        self._local_rate = np.zeros((3, n_local))
        self.local_modes = ModalBank(np.array(spec.local_freqs_hz), spec.local_damping_ratio, bin_dt_s=BIN_DT_S)
        self.local_dirs = np.zeros((n_local, 3))
        self._set(self._build(np.zeros((3, n_local))))

    def _build(self, local_dirs_t: NDArray[np.float64]) -> StructureState:
        return StructureState(
            *self._idle_joint,
            self.local_modes.args,
            self._local_gain,
            local_dirs_t,
            self._local_rate,
            np.eye(3),
            self._active,
            self._ring,
            np.zeros((1, 2)),
            np.zeros((1, self.dof)),
            self.mesh_phase_rad,
            self._mesh_ratio,
            self._mesh_scratch,
            np.zeros(1),
            np.zeros((self.dof, 1)),
            np.zeros((self.dof, 1)),
            np.zeros((self.dof, 1)),
            self._link_read,
            self.link_side,
        )

    def draw_spread(self, rng: np.random.Generator) -> None:
        """Draw this episode's relative frequency scale (every structural frequency, the mount's too)."""
        spread = self.spec.frequency_spread
        self.freq_scale = float(np.exp(rng.uniform(-spread, spread)))  # the episode's stream advances as ever
        if self._instance is not None:  # one robot instance: its own scale every episode
            self.freq_scale = self._instance[0]
        self.mount_freq_hz = self.spec.mount_freq_hz * self.freq_scale

    def reset(
        self,
        rng: np.random.Generator,
        joint_position_rad: NDArray[np.float64] | None = None,
        mass_matrix: NDArray[np.float64] | None = None,
        jac_imu: NDArray[np.float64] | None = None,
        joint_torque_nm: NDArray[np.float64] | None = None,
    ) -> None:
        """Every mode at rest, the joint bank idle; draw this episode's local-mode directions, then its gears' errors.

        Given the start state (``joint_position_rad``, ``M(q)``, the IMU's (6, n) Jacobian and the joint
        torques ``tau_J``, all at the start), the gears' kinematic error drives the joint modes of that
        configuration from the first step, starting from its static response there (at rest, nothing
        rings). Without it (or without a transmission model) the joint modes stay idle until a contact.
        """
        spec = self.spec
        d = rng.standard_normal((len(spec.local_freqs_hz), 3))
        self.local_dirs = d / np.linalg.norm(d, axis=1, keepdims=True)
        self.local_modes = ModalBank(
            np.array(spec.local_freqs_hz) * self.freq_scale, spec.local_damping_ratio, bin_dt_s=BIN_DT_S
        )
        driven = self.transmission is not None and self.gear_error
        if driven:
            drawn = self.transmission.draw_mesh(rng)  # the episode's stream advances as ever (instance or not)
            if self._instance is not None:  # one robot instance: the same gears every episode
                drawn = self._instance[1]
            self.mesh_amplitude_rad[:], self.mesh_phase_rad[:] = drawn
        self.joint_modes = None
        self._phi = None
        self._active[:] = False
        self._ring[:] = 0.0
        self._set(self._build(np.ascontiguousarray(self.local_dirs.T)))
        if not driven or mass_matrix is None:
            return
        if joint_position_rad is None or jac_imu is None or joint_torque_nm is None:
            raise ValueError("a start state needs joint_position_rad, mass_matrix, jac_imu and joint_torque_nm")
        self._joint_modes(mass_matrix, np.zeros((3, self.dof)), np.zeros(3), jac_imu, joint_torque_nm)
        # The static response to the error at the start (the arm at rest: no velocity).
        q = np.asarray(joint_position_rad, dtype=float)
        drive = np.sin(2.0 * self._mesh_ratio * q + self.mesh_phase_rad)
        st = self.state
        st.mesh_state[:, 0] = st.mesh_gain @ drive / st.joint_omega2
        st.mesh_state[:, 1] = 0.0
        self._active[2] = True

    def _set(self, state: StructureState) -> None:
        self.state = state  # the banks with their maps (its banks as plain tuples)
        self.args = tuple(state)  # what structure_step takes

    @property
    def active(self) -> NDArray[np.bool_]:
        """(3,) the kernel's flags: a contact rings the joint bank, the local bank rings, the gears' error drives."""
        return self._active

    @property
    def mesh_driven(self) -> bool:
        """Whether the gears' kinematic error drives the joint modes (from a reset given the start state)."""
        return bool(self._active[2])

    @property
    def joint_ringing(self) -> bool:
        """Whether the elastic-joint modes of a contact still ring."""
        return bool(self._active[0])

    def joint_readings(
        self, q: NDArray[np.float64], dq: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The joint position and velocity the encoders read, given the rigid arm's ``q``, ``dq`` (rad, rad/s).

        With :attr:`link_side` the link side's ``q + Phi eta``, ``dq + Phi eta'`` of the modes' present state
        (the contact's while it rings, the kinematic error's while it drives; docs/physics.md section 7.6), as
        :func:`structure_step` writes them into ``link_read`` for the compiled read; else ``q`` and ``dq``.
        For a read outside the compiled step (pair it with :attr:`ring_torque`).
        """
        if not self.link_side:
            return q, dq
        st = self.state
        eta = np.zeros((st.joint_phi.shape[1], 2))
        if self._active[0]:
            eta += st.joint[2]
        if self._active[2]:
            eta += st.mesh_state
        x = st.joint_phi @ eta
        return np.asarray(q, dtype=float) + x[:, 0], np.asarray(dq, dtype=float) + x[:, 1]

    @property
    def ring_torque(self) -> NDArray[np.float64]:
        """(dof,) the link-side ringing torque of the latest step, Nm (zeros while the joint bank is idle)."""
        return self._ring

    def start_contact(
        self,
        mass_matrix: NDArray[np.float64],
        jac_tool: NDArray[np.float64],
        normal: NDArray[np.float64],
        jac_imu: NDArray[np.float64],
        joint_torque_nm: NDArray[np.float64] | None = None,
    ) -> None:
        """A contact starts: the elastic-joint modes of this configuration (modal paper, eqs. 5-7).

        Args:
            mass_matrix: ``M(q)`` at the contact, kg m^2.
            jac_tool: (3, n) the sphere centre's linear Jacobian.
            normal: (3,) the surface normal (the contact force acts along it).
            jac_imu: (6, n) the IMU's Jacobian.
            joint_torque_nm: (n,) the link-side joint torques ``tau_J`` at the contact's start, Nm: the load
                that sets each joint's stiffness (``JointTransmission.stiffness_at``). None, or a robot
                without a transmission model: the constant ``joint_elasticity_nm_per_rad``.
        """
        mesh = self._active[2]
        old_phi, old_mesh = self._phi, self.state.mesh_state
        self._joint_modes(mass_matrix, jac_tool, normal, jac_imu, joint_torque_nm)
        if mesh and old_phi is not None:
            # The kinematic error's response carries over in physical coordinates: eta = Phi^T M (Phi_old eta_old).
            self.state.mesh_state[:] = self._phi.T @ (mass_matrix @ (old_phi @ old_mesh))
        self._active[0] = True

    def _joint_modes(
        self,
        mass_matrix: NDArray[np.float64],
        jac_tool: NDArray[np.float64],
        normal: NDArray[np.float64],
        jac_imu: NDArray[np.float64],
        joint_torque_nm: NDArray[np.float64] | None,
    ) -> None:
        """The elastic-joint modes of ``M(q)`` under the stiffness at the load, with their input and output maps."""
        if self.transmission is not None and joint_torque_nm is not None:
            stiffness = self.transmission.stiffness_at(joint_torque_nm)
        else:
            stiffness = self.joint_elasticity
        self.contact_stiffness = stiffness
        freqs, phi = elastic_joint_modes(mass_matrix, stiffness)
        keep = freqs < self.spec.joint_modes_max_hz
        phi = self._phi = np.ascontiguousarray(phi[:, keep])  # C order: one compiled signature for the kernels
        bank = self.joint_modes = ModalBank(
            freqs[keep] * self.freq_scale, self.spec.joint_damping_ratio, bin_dt_s=BIN_DT_S
        )
        m = phi.shape[1]
        # Modal force of the error: Phi^T K e, with e_j = a_j sin(2 N q_j + phase_j).
        mesh_gain = phi.T * (stiffness * self.mesh_amplitude_rad)[None, :]
        m_phi = mass_matrix @ phi
        if self.link_side:
            # The banks' frequencies carry the episode's spread: taken as the joint stiffness's, K' Phi = M Phi
            # Omega^2 (= K Phi without a spread), so that the error's static deflection is e and the link's
            # momentum balances (docs/physics.md section 7.6).
            mesh_gain = bank.omega2[:, None] * m_phi.T * self.mesh_amplitude_rad[None, :]
        self._set(
            self.state._replace(
                joint=bank.args,
                joint_gain=phi.T @ (jac_tool.T @ normal),  # modal force per newton of contact
                joint_lin=np.ascontiguousarray(jac_imu[:3] @ phi),
                joint_ang=np.ascontiguousarray(jac_imu[3:] @ phi),
                joint_tau=np.ascontiguousarray(stiffness[:, None] * phi),
                joint_omega2=bank.omega2,
                mesh_state=np.zeros((m, 2)),
                mesh_gain=np.ascontiguousarray(mesh_gain),
                mesh_force=np.zeros(m),
                joint_phi=phi,
                link_tau=np.ascontiguousarray(m_phi * bank.omega2[None, :]),
                link_damp=np.ascontiguousarray(m_phi * (2.0 * self.spec.joint_damping_ratio * np.sqrt(bank.omega2))),
            )
        )


@njit(cache=True)
def structure_step(structure, force, hit, rot, keep_release_ring, q, dq, out):  # pragma: no cover - compiled
    """Add the ringing banks' motion to the IMU input ``out`` (n, 6) for one world step.

    Args:
        structure: the :class:`StructureState`, as a plain tuple (states, flags and ring torque
            updated in place).
        force: (n,) the normal contact force on the bins, N (zeros without a contact).
        hit: whether a force acted in this step (it keeps the banks going, and starts the local one).
        rot: (3, 3) world-from-sensor rotation of the IMU at the step's end.
        keep_release_ring: whether the step a silent joint bank stops still reads its contact ringing
            torque (the free-motion read does; a step with the contact subsystem running reads none).
        q, dq: (dof,) the joint state at the step's end, rad and rad/s (the gears' kinematic error
            follows ``q``, linear in time over the step).
        out: (n, 6) the IMU input on the bins, added to in place.

    Returns:
        The ring torque array (the state's, updated in place): the contact's ringing plus the kinematic
        error's transmitted torque, less their static shares. With ``link_side`` (``StructureSpec.link_side_readings``)
        it is the transmission's torque on the link less the drive torque, ``-K' Phi (eta - eta_static) - D Phi
        eta'`` of both, and ``link_read`` holds the link side's ``q + Phi eta``, ``dq + Phi eta'``
        (:func:`link_readings`); without it, ``+K Phi (eta - eta_static)`` (the first version's readings).
    """
    (joint, j_gain, j_lin, j_ang, j_tau, j_omega2, local, l_gain, l_dirs, l_rate, eye, active, ring) = structure[:13]
    mesh_state, mesh_gain, mesh_phase, mesh_ratio, mesh_scratch, mesh_force = structure[13:19]
    phi, link_tau, link_damp, link_read, link_side = structure[19:]
    contact = False  # whether the contact's modes are read this step (the link side's readings)
    if active[0]:
        added = modal_sensor_block(joint, force, j_gain, j_lin, j_ang, rot, out)
        contact = True
        if not link_side:
            # The first version's torque sensors: the transmission's ringing, not its static share.
            x = joint[2][:, 0] - j_gain * force[-1] / j_omega2  # joint[2]: the bank's state
            ring[:] = j_tau @ x
        if not hit and added < RING_FLOOR_MPS2:
            active[0] = False
            contact = keep_release_ring
            if not link_side and not keep_release_ring:
                ring[:] = 0.0
    elif not link_side:
        ring[:] = 0.0
    if active[2]:
        mesh_block(
            joint[0],
            joint[1],
            joint[3],
            mesh_state,
            mesh_gain,
            mesh_phase,
            mesh_ratio,
            q,
            dq,
            j_lin,
            j_ang,
            rot,
            mesh_scratch,
            mesh_force,
            out,
        )
        if not link_side:
            for r in range(ring.size):
                s = 0.0
                for i in range(mesh_force.size):
                    s += j_tau[r, i] * (mesh_state[i, 0] - mesh_force[i] / j_omega2[i])
                ring[r] += s
    if link_side:
        link_readings(
            joint[2],
            j_gain,
            force[-1],
            contact,
            mesh_state,
            mesh_force,
            active[2],
            j_omega2,
            phi,
            link_tau,
            link_damp,
            q,
            dq,
            ring,
            link_read,
        )
    if hit or active[1]:
        # Local modes act along fixed directions of the sensor frame: identity rotation.
        added = modal_sensor_block(local, force, l_gain, l_dirs, l_rate, eye, out)
        active[1] = hit or added >= RING_FLOOR_MPS2
    return ring


@njit(cache=True)
def mesh_block(
    ad, bd, h, state, gain, phase, ratio, q, dq, lin, ang, rot, scratch, force, out
):  # pragma: no cover - compiled
    """The joint modes' response to the gears' kinematic error over one step's bins, added to ``out``.

    Exact ZOH recursion (the bank's ``ad``, ``bd`` on bins of ``h`` s) of ``eta'' + 2 z w eta' + w^2 eta
    = gain @ sin(2 N q(t) + phase)``, the joint angle ``q(t)`` linear over the step and ending at ``q``,
    each bin's force taken at its midpoint (the sines advanced by rotation: two sines a joint a step).
    The IMU gets ``R^T (lin eta'', ang eta')`` as in ``modal_sensor_block``; no allocation.

    Args:
        ad, bd, h: the joint bank's transition, input response and bin width.
        state: (m, 2) the response's state, updated in place.
        gain: (m, dof) modal force per unit sine (``Phi^T K diag(a)``, or ``Omega^2 Phi^T M diag(a)`` with the
            link side's readings); phase: (dof,); ratio: ``N``.
        q, dq: (dof,) the joint state at the step's end.
        lin, ang: (3, m) the IMU's world linear acceleration and angular velocity per unit modal motion.
        rot: (3, 3) world-from-sensor rotation.
        scratch: (4, dof) for the sines; force: (m,) left holding the modal force at the step's end.
        out: (n, 6) the IMU input on the bins, added to in place.
    """
    n = out.shape[0]
    m = ad.shape[0]
    dof = q.size
    two_n = 2.0 * ratio
    for j in range(dof):
        theta = two_n * (q[j] - dq[j] * h * (n - 0.5)) + phase[j]  # the first bin's midpoint
        step = two_n * dq[j] * h
        scratch[0, j] = np.sin(theta)
        scratch[1, j] = np.cos(theta)
        scratch[2, j] = np.sin(step)
        scratch[3, j] = np.cos(step)
    for k in range(n):
        a0 = a1 = a2 = 0.0
        w0 = w1 = w2 = 0.0
        for i in range(m):
            u = 0.0
            for j in range(dof):
                u += gain[i, j] * scratch[0, j]
            force[i] = u
            x, v = state[i, 0], state[i, 1]
            x_new = ad[i, 0, 0] * x + ad[i, 0, 1] * v + bd[i, 0] * u
            v_new = ad[i, 1, 0] * x + ad[i, 1, 1] * v + bd[i, 1] * u
            acc = (v_new - v) / h
            state[i, 0], state[i, 1] = x_new, v_new
            a0 += lin[0, i] * acc
            a1 += lin[1, i] * acc
            a2 += lin[2, i] * acc
            w0 += ang[0, i] * v_new
            w1 += ang[1, i] * v_new
            w2 += ang[2, i] * v_new
        for c in range(3):
            out[k, c] += rot[0, c] * a0 + rot[1, c] * a1 + rot[2, c] * a2
            out[k, 3 + c] += rot[0, c] * w0 + rot[1, c] * w1 + rot[2, c] * w2
        for j in range(dof):
            s, co = scratch[0, j], scratch[1, j]
            scratch[0, j] = s * scratch[3, j] + co * scratch[2, j]
            scratch[1, j] = co * scratch[3, j] - s * scratch[2, j]
    # The static share's force at the step's end (not the last bin's midpoint).
    for j in range(dof):
        scratch[0, j] = np.sin(two_n * q[j] + phase[j])
    for i in range(m):
        u = 0.0
        for j in range(dof):
            u += gain[i, j] * scratch[0, j]
        force[i] = u


@njit(cache=True)
def link_readings(
    contact_state,
    contact_gain,
    contact_force,
    contact,
    mesh_state,
    mesh_force,
    mesh,
    omega2,
    phi,
    tau_map,
    damp_map,
    q,
    dq,
    ring,
    link,
):  # pragma: no cover - compiled
    """The link side's joint readings of the modes at the step's end (docs/physics.md section 7.6); no allocation.

    With ``eta`` the modal displacement (the contact's bank where ``contact``, plus the kinematic error's
    response where ``mesh``), ``eta_static`` its static share under the present force (``contact_gain F /
    omega^2``, ``mesh_force / omega^2``): ``ring = -tau_map (eta - eta_static) - damp_map eta'`` (the
    transmission's torque on the link less the drive torque: ``M Phi eta''``), ``link[0] = q + Phi eta`` and
    ``link[1] = dq + Phi eta'``.

    Args:
        contact_state: (m, 2) the contact bank's state; contact_gain: (m,) its modal force per newton;
            contact_force: the latest bin's normal force, N; contact: whether the contact's modes are read.
        mesh_state: (m, 2) the kinematic error's response; mesh_force: (m,) its modal force at the step's end;
            mesh: whether it is read.
        omega2: (m,) the modes' squared frequencies; phi, tau_map, damp_map: (dof, m) ``Phi``, ``M Phi Omega^2``,
            ``M Phi 2 zeta Omega``.
        q, dq: the rigid arm's joint state at the step's end.
        ring: (dof,) the torque, written; link: (2, dof) the link side's position and velocity, written.
    """
    m = omega2.size
    for r in range(q.size):
        x = 0.0
        v = 0.0
        t = 0.0
        if contact:
            for i in range(m):
                eta, rate = contact_state[i, 0], contact_state[i, 1]
                x += phi[r, i] * eta
                v += phi[r, i] * rate
                t -= tau_map[r, i] * (eta - contact_gain[i] * contact_force / omega2[i]) + damp_map[r, i] * rate
        if mesh:
            for i in range(m):
                eta, rate = mesh_state[i, 0], mesh_state[i, 1]
                x += phi[r, i] * eta
                v += phi[r, i] * rate
                t -= tau_map[r, i] * (eta - mesh_force[i] / omega2[i]) + damp_map[r, i] * rate
        ring[r] = t
        link[0, r] = q[r] + x
        link[1, r] = dq[r] + v

"""Structure: the arm's elastic-joint modes and the flange's local modes, as the sensors feel them.

A contact starts the elastic-joint modes of the configuration it meets (``envs.world.modes``: the
generalised eigenproblem of the joint stiffness and Pinocchio's ``M(q)``), driven by the contact
force through the sphere's Jacobian and felt by the IMU through its own; the link-side torque
sensors feel the transmission's ringing ``K Phi (eta - eta_static)``. ``K`` follows the joint-torque load
at the contact's start: the strain-wave gears' three-segment stiffness in series with the rest of the
joint (``envs.physics.transmission.TRANSMISSIONS[robot].stiffness_at(tau_J)``, docs/physics.md section 7.3),
so a lightly loaded joint rings lower than a pressing one; a robot without a transmission model keeps
its constant ``joint_elasticity_nm_per_rad``. The flange's local modes
(several 100 Hz to kHz, docs/physics.md section 3) are driven by the normal force along fixed
directions of the sensor frame, drawn per episode. A bank starts with a contact and stops once no
force drives it and what it adds to the sensor is below 1e-4 m/s^2 (about 1/300 of the
accelerometer's noise). Every structural frequency carries a per-episode spread.

:class:`Structure` owns that state; :class:`StructureState` is the layout of what
:func:`structure_step` takes (``Structure.args``, plain tuples).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from envs.model.robots import RobotSpec
from envs.physics.transmission import TRANSMISSIONS
from envs.world.modes import ModalBank, ModalKernel, elastic_joint_modes, modal_sensor_block
from envs.world.timing import BIN_DT_S

__all__ = ["RING_FLOOR_MPS2", "Structure", "StructureSpec", "StructureState", "structure_step"]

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
    """

    joint_damping_ratio: float = 0.05
    joint_modes_max_hz: float = 400.0
    mount_freq_hz: float = 500.0
    mount_damping_ratio: float = 0.04
    local_freqs_hz: tuple[float, ...] = (1150.0, 2350.0)
    local_modal_mass_kg: tuple[float, ...] = (2.0, 4.0)
    local_damping_ratio: float = 0.02
    frequency_spread: float = 0.05


class StructureState(NamedTuple):
    """The two banks with their input and output maps, as :func:`structure_step` takes them.

    Attributes:
        joint: the elastic-joint bank (a one-mode placeholder while it is idle).
        joint_gain: (m,) modal force per newton of normal contact force.
        joint_lin: (3, m) the IMU's linear acceleration per unit modal acceleration, world frame.
        joint_ang: (3, m) the IMU's angular velocity per unit modal velocity, world frame.
        joint_tau: (dof, m) link-side torque per unit modal displacement (``K Phi``), Nm.
        joint_omega2: (m,) squared natural frequencies, (rad/s)^2.
        local: the local bank.
        local_gain: (l,) modal force per newton (the inverse modal masses).
        local_dirs: (3, l) each local mode's direction in the sensor frame.
        local_rate: (3, l) zeros: the local modes turn nothing.
        eye: (3, 3) identity (the local modes act in the sensor frame).
        active: (2,) bool: whether the joint bank and the local bank ring (updated in place).
        ring: (dof,) the transmission's ringing torque of the latest step, Nm (updated in place).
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


class Structure:
    """The structural modes of one arm, started by contacts and rung down in free motion.

    Args:
        spec: the structural dynamics.
        robot: the robot (its joint elasticity and joint count).
    """

    def __init__(self, spec: StructureSpec, robot: RobotSpec) -> None:
        self.spec = spec
        self.dof = robot.dof
        self.joint_elasticity = np.asarray(robot.joint_elasticity_nm_per_rad, dtype=float)
        # Load-dependent joint stiffness (docs/physics.md section 7.3); None: the constant elasticity.
        self.transmission = TRANSMISSIONS.get(robot.name)
        self.contact_stiffness = self.joint_elasticity  # the stiffness of the latest contact's modes, Nm/rad
        self.freq_scale = 1.0
        self.mount_freq_hz = spec.mount_freq_hz
        self.joint_modes: ModalBank | None = None
        dof, n_local = robot.dof, len(spec.local_freqs_hz)
        self._active = np.zeros(2, dtype=np.bool_)
        self._ring = np.zeros(dof)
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
        )

    def draw_spread(self, rng: np.random.Generator) -> None:
        """Draw this episode's relative frequency scale (every structural frequency, the mount's too)."""
        spread = self.spec.frequency_spread
        self.freq_scale = float(np.exp(rng.uniform(-spread, spread)))
        self.mount_freq_hz = self.spec.mount_freq_hz * self.freq_scale

    def reset(self, rng: np.random.Generator) -> None:
        """Every mode at rest, the joint bank idle; draw this episode's local-mode directions."""
        spec = self.spec
        d = rng.standard_normal((len(spec.local_freqs_hz), 3))
        self.local_dirs = d / np.linalg.norm(d, axis=1, keepdims=True)
        self.local_modes = ModalBank(
            np.array(spec.local_freqs_hz) * self.freq_scale, spec.local_damping_ratio, bin_dt_s=BIN_DT_S
        )
        self.joint_modes = None
        self._active[:] = False
        self._ring[:] = 0.0
        self._set(self._build(np.ascontiguousarray(self.local_dirs.T)))

    def _set(self, state: StructureState) -> None:
        self.state = state  # the banks with their maps (its banks as plain tuples)
        self.args = tuple(state)  # what structure_step takes

    @property
    def active(self) -> NDArray[np.bool_]:
        """(2,) whether the joint bank and the local bank ring (the kernel's flags)."""
        return self._active

    @property
    def joint_ringing(self) -> bool:
        """Whether the elastic-joint modes of a contact still ring."""
        return bool(self._active[0])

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
        if self.transmission is not None and joint_torque_nm is not None:
            stiffness = self.transmission.stiffness_at(joint_torque_nm)
        else:
            stiffness = self.joint_elasticity
        self.contact_stiffness = stiffness
        freqs, phi = elastic_joint_modes(mass_matrix, stiffness)
        keep = freqs < self.spec.joint_modes_max_hz
        phi = np.ascontiguousarray(phi[:, keep])  # C order: one compiled signature for the kernels
        bank = self.joint_modes = ModalBank(
            freqs[keep] * self.freq_scale, self.spec.joint_damping_ratio, bin_dt_s=BIN_DT_S
        )
        self._set(
            self.state._replace(
                joint=bank.args,
                joint_gain=phi.T @ (jac_tool.T @ normal),  # modal force per newton of contact
                joint_lin=jac_imu[:3] @ phi,
                joint_ang=jac_imu[3:] @ phi,
                joint_tau=np.ascontiguousarray(stiffness[:, None] * phi),
                joint_omega2=bank.omega2,
            )
        )
        self._active[0] = True


@njit(cache=True)
def structure_step(structure, force, hit, rot, keep_release_ring, out):  # pragma: no cover - compiled
    """Add the ringing banks' motion to the IMU input ``out`` (n, 6) for one world step.

    Args:
        structure: the :class:`StructureState`, as a plain tuple (states, flags and ring torque
            updated in place).
        force: (n,) the normal contact force on the bins, N (zeros without a contact).
        hit: whether a force acted in this step (it keeps the banks going, and starts the local one).
        rot: (3, 3) world-from-sensor rotation of the IMU at the step's end.
        keep_release_ring: whether the step a silent joint bank stops still reads its ringing torque
            (the free-motion read does; a step with the contact subsystem running reads none).
        out: (n, 6) the IMU input on the bins, added to in place.

    Returns:
        The ring torque array (the state's, updated in place).
    """
    joint, j_gain, j_lin, j_ang, j_tau, j_omega2, local, l_gain, l_dirs, l_rate, eye, active, ring = structure
    if active[0]:
        added = modal_sensor_block(joint, force, j_gain, j_lin, j_ang, rot, out)
        # Link-side torque sensors feel the transmission's ringing, not its static share.
        x = joint[2][:, 0] - j_gain * force[-1] / j_omega2  # joint[2]: the bank's state
        ring[:] = j_tau @ x
        if not hit and added < RING_FLOOR_MPS2:
            active[0] = False
            if not keep_release_ring:
                ring[:] = 0.0
    else:
        ring[:] = 0.0
    if hit or active[1]:
        # Local modes act along fixed directions of the sensor frame: identity rotation.
        added = modal_sensor_block(local, force, l_gain, l_dirs, l_rate, eye, out)
        active[1] = hit or added >= RING_FLOOR_MPS2
    return ring

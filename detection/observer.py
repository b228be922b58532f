"""The model-based momentum observer of the joint streams, with link-side friction and model mismatch.

The generalised-momentum observer (De Luca et al. 2006, docs/physics.md section 5; the fuzzy/time-series
paper's baseline) estimates the external joint torque from the measured joint positions, velocities and link-side
torques and the arm's model (Pinocchio, on the same instrumented URDF the simulator loads)::

    p = M(q) dq,   r(t) = K_O (p(t) - p(0) - integral_0^t (tau + C(q, dq)^T dq - g(q) + r) ds)

so that ``dr/dt = K_O (tau_ext - r)``: the residual ``r`` follows the external torque through a
first-order filter of bandwidth ``K_O``, without joint accelerations. A collision is declared while
any joint's ``|r|`` exceeds its threshold. With a link-side joint friction model ``tau_f(dq)``
(:class:`JointFriction`) the integrand loses ``tau_f``.

A model is never exact (the fuzzy/time-series paper, section 2): :class:`ModelMismatch` runs the
observer on link masses, inertias and friction that differ from the simulated robot's by stated
percentages, so that ``r`` shows the false external torque ``-dM ddq - dC dq - dg - dtau_f``
while the arm accelerates (the paper's 1.2 Nm, section 4).

The observer answers *whether* the arm touches something; a classifier answers *with what*.
:class:`detection.contact.ContactDetector` combines them: the observer's residual marks each
contact's start and end, and the classifier's evidence is added up per contact
(docs/contact_detection.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from detection import observer_kernels as kernels
from detection.base import COLLISION, Detection
from envs.model.rigid_body import RigidBodyChain
from envs.model.robots import check_robot, urdf_path
from envs.physics.friction import GazFriction

__all__ = ["JointFriction", "ModelMismatch", "MomentumObserver", "default_observer"]


def _floats(raw: Any) -> NDArray[np.float64]:
    """``raw`` as a float array; NaN where it is not finite numbers (so a range check refuses it)."""
    try:
        v = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        return np.asarray(np.nan)
    return np.asarray(np.nan) if isinstance(raw, bool) or not np.all(np.isfinite(v)) else v


@dataclass(frozen=True, kw_only=True)
class JointFriction:
    """Coulomb and viscous joint friction, ``tau_f = coulomb * tanh(dq / v_s) + viscous * dq`` per joint.

    The friction the *link side* of the torque sensor sees (``M ddq + C dq + g + tau_f = tau + tau_ext``
    with ``tau`` the measured link-side torque); a simulation that applies its friction on the motor
    side of the sensor needs none in the observer. The values are the caller's (docs/physics.md section 7.2 names
    the identifications); there are no defaults.

    Attributes:
        coulomb_nm: Coulomb friction per joint, Nm (>= 0).
        viscous_nm_s_per_rad: viscous coefficient per joint, Nm s/rad (>= 0).
        smoothing_rad_per_s: the tanh's velocity scale ``v_s`` (a smooth sign), rad/s (> 0).
    """

    coulomb_nm: tuple[float, ...]
    viscous_nm_s_per_rad: tuple[float, ...]
    smoothing_rad_per_s: float = 0.01

    def __post_init__(self) -> None:
        for name in ("coulomb_nm", "viscous_nm_s_per_rad"):
            v = _floats(getattr(self, name))
            if v.ndim != 1 or v.size == 0 or not np.all(v >= 0.0):
                raw = getattr(self, name)
                raise ValueError(f"{name} must be a non-empty sequence of non-negative numbers, got {raw!r}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        if len(self.coulomb_nm) != len(self.viscous_nm_s_per_rad):
            raise ValueError(
                f"coulomb_nm and viscous_nm_s_per_rad must have one value per joint, got {len(self.coulomb_nm)} "
                f"and {len(self.viscous_nm_s_per_rad)}"
            )
        s = self.smoothing_rad_per_s
        if isinstance(s, bool) or not isinstance(s, int | float) or not (math.isfinite(s) and s > 0.0):
            raise ValueError(f"smoothing_rad_per_s must be a positive number, got {s!r}")

    def __call__(self, dq: NDArray[np.floating]) -> NDArray[np.float64]:
        """The friction torque at joint velocities ``dq`` (rad/s, shape (dof,) or (K, dof)), Nm."""
        dq = np.asarray(dq, dtype=np.float64)
        return (
            np.asarray(self.coulomb_nm) * np.tanh(dq / self.smoothing_rad_per_s)
            + np.asarray(self.viscous_nm_s_per_rad) * dq
        )


@dataclass(frozen=True, kw_only=True)
class ModelMismatch:
    """How far the observer's model is from the simulated robot: the fuzzy/time-series paper's inexact model.

    The paper (section 2) names link masses, inertias and joint friction as the parameters a
    dynamic model gets wrong; its model-based observer shows a false external torque of 1.2 Nm
    while the link accelerates (section 4, Fig. 8). Each percentage scales the model's value:
    ``+10`` makes the observer's link 10 % heavier than the simulated one.

    Attributes:
        mass_pct: change of each moving body's mass (one number, or one per joint body, base to
            flange), %; the centre of mass stays, > -100.
        inertia_pct: change of each body's rotational inertia about its centre of mass, %, > -100.
        friction_pct: change of the observer's friction model (``friction`` of
            :class:`MomentumObserver`), %, > -100.
    """

    mass_pct: float | tuple[float, ...] = 0.0
    inertia_pct: float | tuple[float, ...] = 0.0
    friction_pct: float = 0.0

    def __post_init__(self) -> None:
        for name in ("mass_pct", "inertia_pct", "friction_pct"):
            raw = getattr(self, name)
            v = _floats(raw)
            if v.ndim > (0 if name == "friction_pct" else 1) or v.size == 0 or not np.all(v > -100.0):
                kind = "a number" if name == "friction_pct" else "a number or a sequence of numbers"
                raise ValueError(f"{name} must be {kind} above -100 (percent), got {raw!r}")
            object.__setattr__(self, name, float(v) if v.ndim == 0 else tuple(float(x) for x in v))

    def apply(self, model: pin.Model) -> None:
        """Scale the masses and inertias of ``model``'s moving bodies in place."""
        n = model.njoints - 1
        scales = []
        for name in ("mass_pct", "inertia_pct"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.ndim == 1 and v.size != n:
                raise ValueError(f"{name} must have one value or {n} (one per joint body), got {v.size}")
            scales.append(1.0 + np.broadcast_to(v, (n,)) / 100.0)
        for i in range(1, model.njoints):
            body = model.inertias[i]
            model.inertias[i] = pin.Inertia(
                body.mass * scales[0][i - 1], body.lever.copy(), body.inertia.copy() * scales[1][i - 1]
            )


class MomentumObserver:
    """Generalised-momentum observer on the measured joint streams (a :class:`Detector`).

    Args:
        robot: robot name (``envs.model.robots.ROBOTS``).
        gain_per_s: observer gain ``K_O`` (the residual's bandwidth), 1/s.
        threshold_nm: per-joint detection threshold on ``|r|``, Nm (one number or one per joint).
        friction: the link-side joint friction torque the model subtracts (a :class:`JointFriction`,
            or any callable from joint velocities in rad/s to torques in Nm); None: none.
        model_error: run on a model that differs from the simulated robot (a :class:`ModelMismatch`);
            None: the exact model (the URDF the simulator loads, and ``friction`` as given).
        joints: the joints whose residual is watched (indices, base 0); None: all. A single-joint
            test bed watches its moving joint only (the held joints' residuals carry the model's
            static errors, gravity among them).
        sample_rate_hz: the joint streams' sample rate, Hz, needed only for observations that carry
            a block of K samples per step (arrays of shape (K, dof), the newest last, ending at
            ``info["time_s"]``); None: one sample per step, timed by ``info["time_s"]``.
        backend: ``"compiled"`` (default): the model terms and the residual's update in one compiled
            call per step over the step's samples (:mod:`detection.observer_kernels`, on the constants of
            the same Pinocchio model); ``"pinocchio"``: Pinocchio's ``crba``, ``computeCoriolisMatrix``
            and ``computeGeneralizedGravity`` per sample from Python, the reference (the two agree to
            1e-9 of the residual's range, ``tests/detection/test_observer_compiled.py``).

    Observation keys: ``joint_pos`` (rad), ``joint_vel`` (rad/s), ``joint_torque`` (link-side, Nm);
    info: ``time_s``.

    ``update`` returns ``Detection(label="collision", confidence=...)`` while any joint's residual
    exceeds its threshold (the confidence grows from 0.5 at the threshold towards 1 at twice it), else
    None; ``residual`` holds the latest ``r`` (Nm, all joints) and ``level`` the latest
    ``max |r| / threshold`` over the watched joints (a detection above 1; over a block, its largest
    sample). ``first_exceed_s`` is the time of the
    sample at which the current run above the threshold began (None below it), which resolves a
    detection inside a block.

    Raises:
        ValueError: a bad gain, threshold, friction, model error, sample rate or backend, or joint
            streams of the wrong size or not finite.
    """

    BACKENDS = ("compiled", "pinocchio")

    def __init__(
        self,
        robot: str = "panda",
        *,
        gain_per_s: float = 50.0,
        threshold_nm: float | Any = 2.0,
        friction: Callable[[NDArray[np.floating]], NDArray[np.floating]] | None = None,
        model_error: ModelMismatch | None = None,
        joints: Collection[int] | None = None,
        sample_rate_hz: float | None = None,
        backend: str = "compiled",
    ) -> None:
        spec = check_robot(robot)
        if backend not in self.BACKENDS:
            raise ValueError(f"backend must be one of {self.BACKENDS}, got {backend!r}")
        if not (isinstance(gain_per_s, int | float) and math.isfinite(gain_per_s) and gain_per_s > 0.0):
            raise ValueError(f"gain_per_s must be a positive number, got {gain_per_s!r}")
        thr = np.broadcast_to(np.asarray(threshold_nm, dtype=np.float64), (spec.dof,)).copy()
        if not np.all(np.isfinite(thr) & (thr > 0.0)):
            raise ValueError(f"threshold_nm must be positive, one value or {spec.dof}, got {threshold_nm!r}")
        if friction is not None and not callable(friction):
            raise ValueError(f"friction must be None or a callable of the joint velocities, got {friction!r}")
        if model_error is not None and not isinstance(model_error, ModelMismatch):
            raise ValueError(f"model_error must be None or a ModelMismatch, got {model_error!r}")
        if model_error is not None and model_error.friction_pct != 0.0 and friction is None:
            raise ValueError(
                f"model_error.friction_pct={model_error.friction_pct} needs a friction model; friction is None"
            )
        watched = list(range(spec.dof)) if joints is None else joints
        if isinstance(watched, str) or not all(isinstance(j, int | np.integer) and 0 <= j < spec.dof for j in watched):
            raise ValueError(f"joints must be None or joint indices in [0, {spec.dof}), got {joints!r}")
        if len(watched) == 0:
            raise ValueError("joints must name at least one joint")
        fs = sample_rate_hz
        if fs is not None and not (_floats(fs).ndim == 0 and float(_floats(fs)) > 0.0):
            raise ValueError(f"sample_rate_hz must be None or a positive number of Hz, got {fs!r}")
        text, _ = urdf_path(spec)
        self.robot = spec.name
        self.dof = spec.dof
        self.gain_per_s = float(gain_per_s)
        self.threshold_nm = thr
        self.joints = tuple(sorted({int(j) for j in watched}))
        self._watched = np.asarray(self.joints)
        self.friction = friction
        self.model_error = model_error
        self.sample_rate_hz = None if fs is None else float(fs)
        self.model = pin.buildModelFromXML(text)
        if self.model.nv != self.dof:
            raise ValueError(f"the {robot} model has {self.model.nv} joints, the robot spec {self.dof}")
        self._friction_scale = 1.0
        if model_error is not None:
            model_error.apply(self.model)
            self._friction_scale = 1.0 + model_error.friction_pct / 100.0
        self.data = self.model.createData()
        self.backend = backend
        if backend == "compiled":  # the constants of the (possibly perturbed) model, once
            self._friction_kind, params = self._compiled_friction(friction)
            self._consts = kernels.pack_constants(RigidBodyChain(self.model).args, thr, self._watched, params)
            self._no_values = np.zeros((1, self.dof))
        self.reset()

    def reset(self) -> None:
        """Forget the episode: the next update starts the integral."""
        self.level = 0.0
        self.first_exceed_s: float | None = None
        self._p0: NDArray[np.float64] | None = None
        self._last_t: float | None = None
        # The compiled path's state: [p0, integral, last rate, residual, p, C^T dq, g, tau_f], [has p0, last t,
        # first exceed].
        self._work = kernels.work_buffer(self.dof)
        self._vectors = kernels.vectors(self._work, self.dof)
        fs = 1.0 if self.sample_rate_hz is None else self.sample_rate_hz
        kind = float(getattr(self, "_friction_kind", 0))
        self._state = np.array([0.0, np.nan, np.nan, 0.0, fs, self.gain_per_s, self._friction_scale, kind])
        self.residual = self._vectors[3].copy()
        self._integral = self._vectors[1]
        self._last_rate = self._vectors[2]

    def _momentum_and_rate(
        self, q: NDArray[np.float64], dq: NDArray[np.float64], tau: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``p = M dq`` and the integrand without ``r``: ``tau + C^T dq - g - tau_f``."""
        model, data = self.model, self.data
        m = pin.crba(model, data, q)
        m = np.triu(m) + np.triu(m, 1).T  # Pinocchio fills the upper triangle
        c = pin.computeCoriolisMatrix(model, data, q, dq)
        g = pin.computeGeneralizedGravity(model, data, q)
        rate = tau + c.T @ dq - g
        if self.friction is not None:
            rate = rate - self._friction_scale * np.asarray(self.friction(dq), dtype=np.float64)
        return m @ dq, rate

    def _samples(
        self, obs: Mapping[str, NDArray[np.floating]], info: Mapping[str, Any]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The step's joint samples as one (K, 3, dof) array, and their times (K,)."""
        q, dq, tau, times = self._streams(obs, info)
        return np.stack((q, dq, tau), axis=1), times

    def _streams(
        self, obs: Mapping[str, NDArray[np.floating]], info: Mapping[str, Any]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The step's joint positions, velocities and torques as contiguous (K, dof) arrays, and their times (K,)."""
        arrays = []
        for name in ("joint_pos", "joint_vel", "joint_torque"):
            if name not in obs:
                raise ValueError(f"observation lacks {name!r}; it needs joint_pos, joint_vel and joint_torque")
            try:
                x = np.asarray(obs[name], dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be an array of numbers, got {obs[name]!r:.80}") from None
            block = x.ndim == 2 and self.sample_rate_hz is not None
            if not (x.shape == (self.dof,) or (block and x.shape[1] == self.dof and x.shape[0] > 0)):
                allowed = f"({self.dof},)" + ("" if self.sample_rate_hz is None else f" or (K, {self.dof})")
                raise ValueError(f"{name} must have shape {allowed} for {self.robot}, got {x.shape}")
            if not np.isfinite(x).all():
                raise ValueError(f"{name} must be finite, got {x.tolist()}")
            arrays.append(np.ascontiguousarray(x.reshape(-1, self.dof)))
        if not arrays[0].shape[0] == arrays[1].shape[0] == arrays[2].shape[0]:
            raise ValueError(f"the joint streams must have equal lengths, got {[a.shape[0] for a in arrays]}")
        if "time_s" not in info:
            raise ValueError(f"the observer needs info['time_s'] (s), got info keys {sorted(info)}")
        t = float(info["time_s"])
        k = arrays[0].shape[0]
        times = t - (k - 1 - np.arange(k)) / self.sample_rate_hz if k > 1 else np.array([t])
        return arrays[0], arrays[1], arrays[2], times

    def update(self, obs: Mapping[str, NDArray[np.floating]], info: Mapping[str, Any]) -> Detection | None:
        """Advance the residual to this step's measurements; a Detection while it exceeds the threshold."""
        level = self.advance(obs, info)
        if level <= 1.0:
            return None
        return Detection(time_s=float(info["time_s"]), label=COLLISION, confidence=min(1.0, 0.5 * level))

    def advance(self, obs: Mapping[str, NDArray[np.floating]], info: Mapping[str, Any]) -> float:
        """:meth:`update` without its Detection: advance :attr:`residual` and return (and set) :attr:`level`.

        For a caller that reads the residual only (:class:`detection.contact.ContactDetector`).
        """
        if self.backend == "pinocchio":
            level = self._update_pinocchio(obs, info)
        else:
            level = self._update_compiled(obs, info)
        self.level = level
        return level

    def _compiled_friction(self, friction: Any) -> tuple[int, NDArray[np.float64]]:
        """The kernel's friction kind and parameters: the known models inside it, any other callable per block."""
        params = np.zeros((3, self.dof))
        if friction is None:
            return kernels.FRICTION_NONE, params
        gaz = getattr(friction, "__self__", None)
        if (
            type(gaz) is GazFriction
            and getattr(friction, "__func__", None) is GazFriction.torque
            and gaz.dof == self.dof
        ):
            params[:] = gaz.arrays
            return kernels.FRICTION_GAZ, params
        if type(friction) is JointFriction and len(friction.coulomb_nm) == self.dof:
            params[0], params[1], params[2] = (
                friction.coulomb_nm,
                friction.viscous_nm_s_per_rad,
                friction.smoothing_rad_per_s,
            )
            return kernels.FRICTION_COULOMB_VISCOUS, params
        return kernels.FRICTION_GIVEN, params

    def _update_compiled(self, obs: Mapping[str, NDArray[np.floating]], info: Mapping[str, Any]) -> float:
        """The step's samples through :func:`detection.observer_kernels.observe_block`; the block's level.

        The common step (three float arrays of shape (dof,) or, with a sample rate, (K, dof), and a
        known friction model) goes to the kernel as it is; anything else through :meth:`_streams`'s checks.
        """
        kind, values = self._friction_kind, self._no_values
        streams = _plain_streams(obs, self.dof, self.sample_rate_hz is not None)
        t = info.get("time_s") if isinstance(info, Mapping) else None
        if streams is None or kind == kernels.FRICTION_GIVEN or not isinstance(t, float | int | np.floating):
            q, dq, tau, times = self._streams(obs, info)  # raises on bad input
            streams, t = (q, dq, tau), float(times[-1])
            if kind == kernels.FRICTION_GIVEN:
                values = self._block_friction(dq)
        q, dq, tau = streams
        v, st = self._vectors, self._state
        st[3] = t
        level, code = kernels.observe_block(q, dq, tau, self._consts, self._work, st, values)
        if code == -2:
            self._streams(obs, info)  # raises: a stream that is not finite
        self.residual = v[3].copy()
        self.first_exceed_s = None if math.isnan(st[2]) else float(st[2])
        if code >= 0:
            k = q.shape[0]
            bad = float(t) - (k - 1 - code) / st[4] if k > 1 else float(t)
            last = None if math.isnan(st[1]) else float(st[1])
            raise ValueError(f"time_s must increase between updates, got {last} then {bad}")
        return float(level)

    def _block_friction(self, dq: NDArray[np.float64]) -> NDArray[np.float64]:
        """A friction callable at each sample of ``dq`` (K, dof), Nm: one vectorised call, else one per sample."""
        f = self.friction
        try:
            out = np.asarray(f(dq), dtype=np.float64)
        except (TypeError, ValueError):
            out = None
        if out is None or out.shape != dq.shape:
            out = np.stack([np.broadcast_to(np.asarray(f(row), dtype=np.float64), (self.dof,)) for row in dq])
        if not np.all(np.isfinite(out)):
            raise ValueError(f"the friction model returned torques that are not finite: {out.tolist()}")
        return np.ascontiguousarray(out)

    def _update_pinocchio(self, obs: Mapping[str, NDArray[np.floating]], info: Mapping[str, Any]) -> float:
        """The reference: Pinocchio's terms one sample at a time; the block's level."""
        samples, times = self._samples(obs, info)
        level = 0.0
        for (q, dq, tau), t in zip(samples, times, strict=True):  # Pinocchio works one configuration at a time
            p, rate = self._momentum_and_rate(q, dq, tau)
            if self._p0 is None or self._last_t is None:
                self._p0 = p
            else:
                dt = t - self._last_t
                if not dt > 0.0:
                    raise ValueError(f"time_s must increase between updates, got {self._last_t} then {t}")
                # Trapezoidal integral of the model part; r enters at its last value (explicit, stable for K dt < 2).
                self._integral += 0.5 * (rate + self._last_rate) * dt + self.residual * dt
                self.residual = self.gain_per_s * (p - self._p0 - self._integral)
            self._last_t, self._last_rate = float(t), rate
            w = self._watched
            sample_level = float(np.max(np.abs(self.residual[w]) / self.threshold_nm[w]))
            if sample_level > 1.0 and self.first_exceed_s is None:
                self.first_exceed_s = float(t)
            elif sample_level <= 1.0:
                self.first_exceed_s = None
            level = max(level, sample_level)
        return level

    def check_env(self, env: Any) -> None:
        """Refuse an env with another robot (its joint streams would not fit the model).

        The robot's name (``env.unwrapped.robot_name``) is compared where the env has one; else the
        number of joints in its ``joint_pos`` observation.
        """
        base = getattr(env, "unwrapped", env)
        name = getattr(base, "robot_name", None)
        if name is not None:
            if name != self.robot:
                raise ValueError(f"the observer models the {self.robot}; this env simulates the {name!r}")
            return
        space = getattr(base, "observation_space", None)
        if space is not None and "joint_pos" in getattr(space, "spaces", {}):
            n = int(space["joint_pos"].shape[-1]) if space["joint_pos"].shape else 1
            if n != self.dof:
                raise ValueError(f"the observer models the {self.robot} ({self.dof} joints); this env has {n}")


def _plain_streams(
    obs: Mapping[str, Any], dof: int, blocks: bool
) -> tuple[NDArray[np.floating], NDArray[np.floating], NDArray[np.floating]] | None:
    """The joint streams as (K, dof) float views where they are float arrays of one shape that fits; else None."""
    try:
        q, dq, tau = obs["joint_pos"], obs["joint_vel"], obs["joint_torque"]
    except (KeyError, TypeError):
        return None
    if type(q) is not np.ndarray or type(dq) is not np.ndarray or type(tau) is not np.ndarray:
        return None
    shape = q.shape
    if dq.shape != shape or tau.shape != shape:
        return None
    # The dtype's scalar type, not the dtype object: equal dtypes need not be one object (an env's
    # float32 arrays carry their own), and an identity test would send every such step the slow way.
    for x in (q, dq, tau):
        if x.dtype.type not in _FLOATS or not x.dtype.isnative:
            return None
    if shape == (dof,):
        return q.reshape(1, dof), dq.reshape(1, dof), tau.reshape(1, dof)
    if blocks and len(shape) == 2 and shape[1] == dof and shape[0] > 0:
        return q, dq, tau
    return None


_FLOATS = (np.float64, np.float32)  # the scalar types the kernel takes as they are


def default_observer(robot: str, *, gain_per_s: float = 50.0) -> MomentumObserver:
    """The default detector stack's observer: the simulated robot's model with its link-side joint friction.

    The simulated Panda and iiwa carry link-side friction (docs/physics.md section 7.2); an observer
    without it sees ``r = -tau_f(dq)`` in free motion, up to 1.9 Nm on the iiwa's joint 2 at the
    protocol's 0.25 m/s, next to the contact events' 2 Nm start. A robot without a friction model
    (the xArm6) gets none.
    """
    from envs.physics.friction import FRICTION

    friction = FRICTION.get(check_robot(robot).name)
    return MomentumObserver(robot, gain_per_s=gain_per_s, friction=None if friction is None else friction.torque)

"""The contract between the envs, the detectors and the reaction layer: one home for each shared name.

* **Action**: every ImpactGym env takes a Cartesian twist of the tool ``[vx, vy, vz, wx, wy, wz]``
  (base frame) in ``[-1, 1]``: 1.0 is :data:`MAX_LINEAR_SPEED_MPS` on a linear axis and
  :data:`MAX_ANGULAR_SPEED_RADPS` on an angular one (:func:`action_space`, :func:`twist_of`,
  :func:`action_of_velocity`).
* **Acceleration limit**: :func:`limit_acceleration`, the one smoothing of a commanded velocity that
  scripted agents and the reaction wrapper apply (a velocity step rings the flange IMU at about
  10 m/s^2, which a detector can take for a contact).
* **Observation and info keys**: :data:`SENSOR_KEYS` (every env's observation) and
  :data:`INFO_KEYS` (every env's info), with :data:`ISO_LIMIT_KEY` for body surrogates; the
  wrappers' keys :data:`DETECTION_KEY` and :data:`REACTION_KEY`.
* **Names**: :data:`MATERIAL_NAMES` (the materials and body surrogates, Tab. I of the IMU paper),
  :data:`BODY_REGION_NAMES`, the classifier's :data:`CLASSES` (:data:`NO_COLLISION` first, Fig. 7's
  order) and :data:`COLLISION`, a detector's label for a contact it cannot name.
* **Detections**: :class:`Detection`, a detector's decision (re-exported by ``detection``).

It imports no PyBullet, so ``detection`` (which must not load PyBullet) and ``reaction`` import it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces
from numba import njit
from numpy.typing import ArrayLike, NDArray

from envs.validate import check_positive, is_number

__all__ = [
    "BODY_REGION_NAMES",
    "CLASSES",
    "COLLISION",
    "DETECTION_KEY",
    "INFO_KEYS",
    "ISO_LIMIT_KEY",
    "MATERIAL_NAMES",
    "MAX_ANGULAR_SPEED_RADPS",
    "MAX_LINEAR_SPEED_MPS",
    "NO_COLLISION",
    "REACTION_KEY",
    "SENSOR_KEYS",
    "TWIST_SCALE",
    "Detection",
    "action_of_velocity",
    "action_space",
    "check_speed",
    "limit_acceleration",
    "twist_of",
]

# ------------------------------------------------------------------------------------------ action
MAX_LINEAR_SPEED_MPS = 0.5  # action 1.0 on a linear axis (docs/design.md section 5, the action contract)
MAX_ANGULAR_SPEED_RADPS = 1.0  # action 1.0 on an angular axis
TWIST_SCALE = np.array([MAX_LINEAR_SPEED_MPS] * 3 + [MAX_ANGULAR_SPEED_RADPS] * 3)
TWIST_SCALE.setflags(write=False)

# ------------------------------------------------------------------------------------------ keys
SENSOR_KEYS: tuple[str, ...] = ("imu_acc", "imu_gyro", "joint_pos", "joint_vel", "joint_torque", "ee_pos", "ee_vel")
"""Every env's observation keys (float32, SI units): the flange IMU's K samples per control step
(specific force, m/s^2, and angular rate, rad/s, sensor frame), the joints' positions (rad),
velocities (rad/s) and link-side torques (Nm), the tool sphere centre's position (m) and velocity
(m/s), base frame. A task may add its own keys (``goal_pos`` of PackItem)."""

INFO_KEYS: tuple[str, ...] = ("time_s", "material", "contact_force_n", "in_contact", "onset_time_s", "peak_force_n")
"""Every env's info keys: the time after the step (s); the struck material ("none": nothing); the
instrumented contact's normal force at the K IMU sample times (N); whether the tool touches it at
the step's end; when the episode's first contact began (s, ``inf`` until then); the episode's peak
contact force so far (N). Ground truth, for labels and scores: detectors never read it to decide."""

ISO_LIMIT_KEY = "iso_limit_n"  # info key of a body surrogate's ISO/TS 15066 transient force limit, N
DETECTION_KEY = "detection"  # info key of detection.DetectionWrapper's Detection (or None)
REACTION_KEY = "reaction"  # info key of reaction.ReactionWrapper's report

# ------------------------------------------------------------------------------------------ names
MATERIAL_NAMES: tuple[str, ...] = (
    "foam",
    "cardboard",
    "wood",
    "metal",
    "plastic",
    "hand",
    "lower_arm",
    "upper_arm",
)  # IMU paper Tab. I, in Fig. 7's order; envs.physics.materials.MATERIALS holds their parameters
BODY_REGION_NAMES: tuple[str, ...] = ("hand", "lower_arm", "upper_arm")  # the PRMS-like body surrogates
NO_COLLISION = "no_collision"  # the spectrum classifier's class for "nothing is touching"
COLLISION = "collision"  # a detector's label for a contact it cannot name (docs/design.md section 5)
CLASSES: tuple[str, ...] = (NO_COLLISION, *MATERIAL_NAMES)  # the classifier's classes, Fig. 7's order


def action_space() -> spaces.Box:
    """``Box(-1, 1, (6,), float32)``: the tool twist ``[v, w]``, base frame."""
    return spaces.Box(-1.0, 1.0, shape=(6,), dtype=np.float32)


def twist_of(action: ArrayLike) -> NDArray[np.float64]:
    """The clipped, scaled twist (m/s, rad/s) of an action.

    Raises:
        ValueError: the action is not real numbers (strings, complex, objects), does not have
            shape (6,), or is not finite.

    >>> twist_of([2.0, 0.0, -0.5, 0.0, 0.0, 1.0]).tolist()
    [0.5, 0.0, -0.25, 0.0, 0.0, 1.0]
    """
    try:
        a = np.asarray(action)
    except (TypeError, ValueError) as exc:  # a ragged sequence
        raise ValueError(f"action must be 6 real numbers, got {action!r} ({exc})") from None
    if a.dtype.kind not in "biuf":
        raise ValueError(f"action must be 6 real numbers, got {a.dtype} values: {action!r}")
    a = a.astype(np.float64, copy=False)
    if a.shape != (6,):
        raise ValueError(f"action must have shape (6,), got {a.shape}")
    twist = _twist(a, TWIST_SCALE)
    if twist is None:
        raise ValueError(f"action must be finite, got {a.tolist()}")
    return twist


@njit(cache=True)
def _twist(action, scale):  # pragma: no cover - compiled
    """The clipped, scaled command, or None when the action is not finite."""
    out = np.empty(6)
    for i in range(6):
        x = action[i]
        if not np.isfinite(x):
            return None
        out[i] = min(max(x, -1.0), 1.0) * scale[i]
    return out


def action_of_velocity(v_mps: ArrayLike, *, clip: bool = True) -> NDArray[np.float32]:
    """The action for a linear tool velocity (zero angular part), m/s, clipped to [-1, 1] by default.

    >>> action_of_velocity([0.1, 0.0, -1.0]).tolist()
    [0.20000000298023224, 0.0, -1.0, 0.0, 0.0, 0.0]
    """
    a = np.asarray(v_mps, dtype=np.float64) / MAX_LINEAR_SPEED_MPS
    out = np.zeros(6, dtype=np.float32)
    out[:3] = np.clip(a, -1.0, 1.0) if clip else a
    return out


def check_speed(name: str, value: object) -> float:
    """``value`` as a float: a positive linear speed no faster than the action's full scale, m/s.

    Raises:
        ValueError: not a positive number, or above :data:`MAX_LINEAR_SPEED_MPS`.
    """
    v = check_positive(name, value, unit="m/s")
    if v > MAX_LINEAR_SPEED_MPS:
        raise ValueError(f"{name} must be at most the action's full scale {MAX_LINEAR_SPEED_MPS} m/s, got {value!r}")
    return v


def limit_acceleration(
    action: ArrayLike, ee_vel_mps: ArrayLike, max_dv_mps: float, *, free_braking: bool = False
) -> NDArray[np.float32]:
    """An action whose linear command stays within ``max_dv_mps`` of the measured tool velocity.

    The commanded linear velocity ``v = action[:3] * MAX_LINEAR_SPEED_MPS`` may differ from the
    measured ``ee_vel_mps`` by at most ``max_dv_mps`` (a maximum acceleration times its look-ahead,
    m/s): a larger step is shortened along its own direction. The angular part is kept.

    With ``free_braking``, the axes where the command asks for less speed in the same direction
    (braking, or holding still against a drift) are not limited and keep their command: a limit
    there keeps the command next to a velocity the arm is pushed into (a tool pressed into an insert
    drifts sideways, and a limited command follows the drift).

    Args:
        action: the (6,) action, ``[-1, 1]`` per axis (any float dtype).
        ee_vel_mps: the measured tool velocity, (3,) m/s, base frame.
        max_dv_mps: the largest velocity step, m/s.
        free_braking: do not limit the braking axes.

    Returns:
        A new (6,) float32 action; ``action`` itself where no limit applies.

    >>> limit_acceleration([1.0, 0, 0, 0, 0, 0], [0.0, 0.0, 0.0], 0.06).tolist()[:3]
    [0.11999999731779099, 0.0, 0.0]
    """
    a = np.array(action, dtype=np.float64)
    want = a[:3] * MAX_LINEAR_SPEED_MPS
    cur = np.asarray(ee_vel_mps, dtype=np.float64)[:3]
    if free_braking:
        braking = (want * cur >= 0.0) & (np.abs(want) <= np.abs(cur))
        step = np.where(braking, 0.0, want - cur)
    else:
        step = want - cur
    norm = float(np.linalg.norm(step))
    if norm > max_dv_mps:
        v = cur + step * (max_dv_mps / norm)
        a[:3] = (np.where(braking, want, v) if free_braking else v) / MAX_LINEAR_SPEED_MPS
    return a.astype(np.float32)


# ------------------------------------------------------------------------------------- detection
@dataclass(frozen=True)
class Detection:
    """One decision of a detector.

    Attributes:
        time_s: when the detector decided (the env's ``info["time_s"]`` of that step), s.
        label: "collision", or a material name (:data:`MATERIAL_NAMES`).
        confidence: the detector's confidence in ``label``, in [0, 1].
        link: the link the contact is on, where the detector isolates it.
        direction: the contact direction, where the detector identifies it.
        onset_s: when the contact this detection is about began, where the detector knows it (a
            :class:`detection.ContactDetector` reports its contact event's start), s; None: unknown
            (about ``time_s``).
    """

    time_s: float
    label: str
    confidence: float
    link: str | None = None
    direction: str | None = None
    onset_s: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.label, str) or not self.label:
            raise ValueError(f"label must be a non-empty string, got {self.label!r}")
        if not (is_number(self.time_s) and math.isfinite(self.time_s)):
            raise ValueError(f"time_s must be a finite number of seconds, got {self.time_s!r}")
        if not (is_number(self.confidence) and 0.0 <= self.confidence <= 1.0):
            raise ValueError(f"confidence must be in [0, 1], got {self.confidence!r}")
        o = self.onset_s
        if o is not None and not (is_number(o) and math.isfinite(o) and o <= self.time_s):
            raise ValueError(f"onset_s must be None or a finite time no later than time_s, got {o!r}")

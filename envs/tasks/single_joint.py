"""``ImpactGym/SingleJointSine-v0``: the fuzzy/time-series paper's single-joint collision test bed.

Dimeas et al., RAAD 2013 (docs/proprioceptive_detection.md), sections 3 and 4, on the project's
iiwa: joint 1 (about the vertical axis) moves under joint position control while joints 2-7 are
held at the start posture, so the rest of the arm turns as one lever (the tool sphere 0.55 m from
the axis, about 1 m/s at 2 rad/s). A human hand touches the arm at sudden, random moments and
places; a force sensor reports the true contact force and its torque on the joint in ``info``.

Motions (``motion``):

* ``"sine"`` (training, section 3): ``q1 = q1_0 + A sin(phi(t))`` with the frequency rising
  linearly from 0.05 to 0.3 Hz over the episode and ``A = 2 / (2 pi 0.3)`` = 1.06 rad, so the
  velocity reaches 2 rad/s at the end (faded in over the first second by a septic smoothstep, so
  the jerk stays continuous);
* ``"constant"`` (evaluation, section 4): back-and-forth passes over ``travel_rad`` (+-1 rad, inside
  the sine's +-1.06) at constant ``speed_radps`` (0.5 or 1.0 rad/s in the paper), each with its
  acceleration and braking phases of ``ramp_s`` (a jerk-limited quintic smoothstep of the velocity);
  the first pass is half of the travel, from the start posture out.

Each motion starts with ``rest_s`` at rest (the sensors' tare). With ``collisions=True`` the hand
touches the arm: in ``"sine"`` every ``touch_gap_s`` (uniform), in ``"constant"`` once, at a random
moment of the first pass's constant-velocity phase (the paper's one collision per speed). With
``collisions=False`` the motion is contact-free.

The hand (:class:`HandContact`) is the project's ISO/TS 15066 hand surrogate
(:data:`envs.physics.materials.MATERIALS` ``"hand"``: effective mass 0.6 kg, spring 75 kN/m,
Annex A Tables A.2/A.3). It touches in one of two ways (``touch``):

* ``"push"``, the paper's touches (sections 3-4, Figs. 5 and 8: a person presses the moving link
  with the hand, the collision torque rising to about 7 Nm and falling again within about half a
  second): the hand is pressed on one of :data:`CONTACT_SITES` from the side the arm moves towards
  and moves with the link's surface, its force along the normal a half-sine of a peak drawn from
  ``push_force_n`` (uniform, at most the hand's 140 N quasi-static limit of ISO/TS 15066 Table A.2)
  and a duration drawn from ``push_duration_s``; the tissue spring only sets the indentation.
* ``"impact"`` (the default), a transient contact: the hand is placed against a site on the side
  the arm moves towards, closing at ``hand_speed_mps`` (uniform), and meets the arm through the
linear spring: the two-body contact of Annex A, with the arm's reflected mass along the contact
normal at that point (``1 / (n^T J M^-1 J^T n)``), resolved in closed form within each 1 ms world
step and handed to PyBullet as the step's mean force at the point, through the sim facade. So the
peak force is ``v sqrt(mu k)`` and the contact lasts ``pi sqrt(mu / k)`` (``mu`` the reduced mass,
``v`` the closing speed), up to what the drive and the held joints add; the hand then leaves.
  (about 8 ms and, with the arm's own speed, 30-130 Nm on joint 1).

Joint friction: the iiwa model of :data:`envs.physics.friction.IIWA_FRICTION` (Gaz et al.'s
Panda model scaled by the torque limits, docs/physics.md section 7.2) acts on the **link side** of
the torque sensors: PyBullet drives each link with ``tau_J - tau_f(dq)``, the sensors read
``tau_J``. The observation's ``joint_torque`` is therefore the drive torque the link-side sensor
measures (with the sensor model of docs/physics.md section 3: 0.03 Nm noise, a per-episode bias
of up to 0.2 Nm), not the torque that accelerates the link.

The position controller (:class:`PositionDrive`) is the arm's joint impedance with the robot's
stiffness ladder and a damping designed on ``M(q0)``, with Coriolis and gravity compensation (as
:class:`envs.model.controller.CartesianVelocityController`), tracking joint references: no
acceleration feed-forward and no friction compensation, so ``q_cmd - q`` carries the link's inertia
and friction (the paper's Fig. 1: position errors of a few mrad under the sine). It closes its loop
on the sensed state (the encoder's quantised position, the velocity estimate with its noise: the
joint sensor model's, :class:`envs.world.sensors.JointSensorSpec`), as a real joint controller does.
Joint 1's stiffness stays the robot's 800 Nm/rad: the paper gives no figure for its KUKA LWR IV's
position controller (section 3: "position control mode"; section 4: the built-in state feedback of
Albu-Schaeffer et al. 2007), and its Fig. 1's position errors of a few mrad beside torques of a few
Nm are of that order.
``feedforward=True`` adds the reference acceleration through the model, ``M(q) ddq_ref`` (a
computed-torque position controller), so ``q_cmd - q`` carries the friction and the external torque
but not the link's inertia.

Observation (float32): ``joint_pos`` (7,) rad, ``joint_vel`` (7,) rad/s, ``joint_torque`` (7,) Nm
(link-side), ``joint_pos_cmd`` and ``joint_vel_cmd`` (7,): the position controller's reference at
the step's end (the held joints' constant). At the default 2 ms control step these are the 500 Hz
streams. Action: ``Box(-1, 1, (1,))``, a velocity added to joint 1's profile, times
``action_scale_radps`` (zero keeps the profile). Reward: 0 (a measurement env).

Info: the contract's keys (``material`` "hand" once touched, else "none"; ``contact_force_n`` the
hand force magnitude of each 1 ms world step of the control step, N; ``in_contact``;
``onset_time_s`` the first touch, inf before; ``peak_force_n`` the episode's peak, N), and the force
sensor's: ``tau_ext_nm`` the hand's torque on joint 1 about its axis, the control step's mean, Nm
(the sign of the observer's residual: ``M ddq + C dq + g + tau_f = tau_J + tau_ext``);
``tau_ext_joints_nm`` (7,) ``J^T F`` on every joint; ``hand_force_n`` (3,) the mean force on the
arm, base frame; ``contact_point_m`` (3,); ``lever_m`` the contact point's distance from joint 1's
axis; ``contact_site`` (a name of :data:`CONTACT_SITES`, "none" before a touch); ``touch_time_s``
the latest touch (inf before); ``touches`` the count so far; ``touch_speed_mps`` and
``touch_reduced_mass_kg`` of the latest touch (0 before).

* :class:`MotionProfile`: the reference motions (vectorised).
* :class:`HandContact`: the hand's two-body contact.
* :class:`PositionDrive`: the joint position controller, friction and hand (an ``envs.world.drive.JointDrive``).
* :class:`SingleJointTask`, :class:`SingleJointEnv`: the task and the registered env.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from envs.core import EpisodeSetup, GroundTruth, ImpactGymEnv, Target, Task
from envs.model.dynamics import RobotDynamics
from envs.model.robots import RobotSpec, check_robot, tool_down_rotation, urdf_path
from envs.observations import box
from envs.physics.friction import IIWA_FRICTION, GazFriction, gaz_friction_torque
from envs.physics.materials import MATERIALS
from envs.tasks.scenario import ProtocolPlan
from envs.validate import check_bool, check_choice, check_number, check_vector
from envs.world.drive import JointDrive
from envs.world.impact_world import WORLD_DT_S, WorldStep
from envs.world.sensors import ImuSpec, JointSensorSpec
from envs.world.sim import Simulation
from envs.world.structure import structure_spec

__all__ = [
    "CONTACT_SITES",
    "MOTIONS",
    "TOUCHES",
    "HandContact",
    "MotionProfile",
    "PositionDrive",
    "SingleJointEnv",
    "SingleJointTask",
]

MOTIONS = ("sine", "constant")
TOUCHES = ("impact", "push")
# Where the hand may touch: frames of the instrumented iiwa URDF along the arm beyond joint 2 (their
# distances from joint 1's axis at the start posture: 0.05-0.55 m; the tool sphere is the "link's end").
CONTACT_SITES = ("lbr_iiwa_link_4", "lbr_iiwa_link_5", "lbr_iiwa_link_6", "lbr_iiwa_link_7", "imu_link", "tool_sphere")
START_M = (0.55, 0.0, 0.3)  # the tool sphere's start, base frame: 0.55 m from joint 1's axis [D]
SINE_F0_HZ, SINE_F1_HZ = 0.05, 0.3  # the paper's training chirp (section 3)
SINE_PEAK_RADPS = 2.0  # the paper's peak joint velocity (section 3)
_RESET_OPTIONS = ("motion", "collisions", "speed_radps", "seed")
_HAND = MATERIALS["hand"].body  # ISO/TS 15066 Table A.2/A.3: k = 75 kN/m, m = 0.6 kg


def _smoothstep7(x: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The septic ``35x^4 - 84x^5 + 70x^6 - 20x^7`` on [0, 1] (0 below, 1 above) and its two derivatives in x.

    Its first three derivatives vanish at both ends (the degree-7 polynomial with zero boundary
    velocity, acceleration and jerk: Biagiotti & Melchiorri, Trajectory Planning for Automatic
    Machines and Robots, Springer 2008, ch. 2), so an envelope ``e(t) s(t)`` made with it keeps the
    jerk of ``s`` continuous where the envelope starts and where it reaches 1.
    """
    x = np.clip(x, 0.0, 1.0)
    return (
        x**4 * (35.0 - 84.0 * x + 70.0 * x * x - 20.0 * x**3),
        140.0 * x**3 * (1.0 - x) ** 3,
        420.0 * x * x * (1.0 - x) ** 2 * (1.0 - 2.0 * x),
    )


def _smoothstep(x: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The quintic ``10x^3 - 15x^4 + 6x^5`` on [0, 1] (0 below, 1 above) and its two derivatives in x."""
    x = np.clip(x, 0.0, 1.0)
    return (
        x**3 * (10.0 - 15.0 * x + 6.0 * x * x),
        30.0 * x * x * (1.0 - x) ** 2,
        60.0 * x * (1.0 - x) * (1.0 - 2.0 * x),
    )


@dataclass(frozen=True, kw_only=True)
class MotionProfile:
    """Joint 1's reference motion relative to its start angle (a sine chirp or constant-velocity passes).

    Attributes:
        motion: "sine" or "constant".
        rest_s: time at rest before the motion, s.
        duration_s: the episode's length, s (the profile holds its last segment's pattern to the end).
        speed_radps: the constant-velocity passes' speed, rad/s.
        ramp_s: their speed-up and braking time, s.
        travel_rad: their travel (the first pass goes half of it, from the start outwards), rad.
        pause_s: the rest between passes, s (0: a continuous back-and-forth).
        fade_s: the sine's amplitude fade-in (a septic smoothstep: jerk-continuous), s.
    """

    motion: str = "sine"
    rest_s: float = 0.5
    duration_s: float = 70.0
    speed_radps: float = 0.5
    ramp_s: float = 0.8
    travel_rad: float = 2.0
    pause_s: float = 0.0
    fade_s: float = 1.0

    def __post_init__(self) -> None:
        check_choice("motion", self.motion, MOTIONS)
        check_number("rest_s", self.rest_s, lo=0.0, hi=10.0, unit="s")
        check_number("duration_s", self.duration_s, lo=0.0, hi=3600.0, lo_open=True, unit="s")
        check_number("speed_radps", self.speed_radps, lo=0.0, hi=2.0, lo_open=True, unit="rad/s")
        check_number("ramp_s", self.ramp_s, lo=0.05, hi=10.0, unit="s")
        check_number("travel_rad", self.travel_rad, lo=0.1, hi=4.0, unit="rad")
        check_number("pause_s", self.pause_s, lo=0.0, hi=10.0, unit="s")
        check_number("fade_s", self.fade_s, lo=0.01, hi=10.0, unit="s")

    @property
    def amplitude_rad(self) -> float:
        """The sine's amplitude: its velocity peaks at 2 rad/s at 0.3 Hz, rad."""
        return SINE_PEAK_RADPS / (2.0 * math.pi * SINE_F1_HZ)

    def at(self, t_s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(q, dq, ddq)`` of joint 1 relative to its start at times ``t_s`` (rad, rad/s, rad/s^2)."""
        t = np.asarray(t_s, dtype=np.float64)
        return self._sine(t) if self.motion == "sine" else self._passes(t)

    def _sine(self, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        tau = np.maximum(t - self.rest_s, 0.0)
        span = max(self.duration_s - self.rest_s, 1e-9)
        df = SINE_F1_HZ - SINE_F0_HZ
        phi = 2.0 * math.pi * (SINE_F0_HZ * tau + 0.5 * df * tau * tau / span)
        dphi = 2.0 * math.pi * (SINE_F0_HZ + df * tau / span)
        ddphi = 2.0 * math.pi * df / span
        a = self.amplitude_rad
        s, ds, dds = a * np.sin(phi), a * np.cos(phi) * dphi, -a * np.sin(phi) * dphi**2 + a * np.cos(phi) * ddphi
        # The fade-in: the paper's chirp has a constant amplitude (section 3) and starts from rest, which a
        # robot's jerk-limited interpolator reaches through an envelope. A quintic one (10x^3 - 15x^4 + 6x^5)
        # has a jerk step of 60 s(t) / fade_s^3 where it reaches 1 (about 20 rad/s^3 here), an excitation no
        # other part of the motion has; the septic one keeps the jerk continuous.
        e, de, dde = _smoothstep7(tau / self.fade_s)
        de, dde = de / self.fade_s, dde / self.fade_s**2
        moving = t > self.rest_s
        return e * s, np.where(moving, de * s + e * ds, 0.0), np.where(moving, dde * s + 2 * de * ds + e * dds, 0.0)

    def pass_times(self) -> NDArray[np.float64]:
        """``(n, 4)`` each pass's start, end of its speed-up, start of its braking and end, s ("constant").

        Each pass speeds up and brakes over ``ramp_s`` along a quintic smoothstep of its velocity
        (jerk-limited, as a robot's motion planner does; peak acceleration ``1.875 v / ramp_s``); a
        pass too short for ``speed_radps`` peaks lower.
        """
        rows, t, length = [], self.rest_s, 0.5 * self.travel_rad
        while not rows or t < self.duration_s:  # at least the first pass
            v = min(self.speed_radps, length / self.ramp_s)  # the two ramps cover v * ramp_s
            cruise = (length - v * self.ramp_s) / v
            rows.append((t, t + self.ramp_s, t + self.ramp_s + cruise, t + 2 * self.ramp_s + cruise))
            t = rows[-1][3] + self.pause_s
            length = self.travel_rad
        return np.asarray(rows, dtype=np.float64).reshape(-1, 4)

    def _passes(self, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        rows = self.pass_times()
        half = 0.5 * self.travel_rad
        starts = np.concatenate([[0.0], half * (-1.0) ** np.arange(len(rows) - 1)])  # 0, +h, -h, +h, ...
        signs = (-1.0) ** np.arange(len(rows))  # out along +, then back and forth
        i = np.clip(np.searchsorted(rows[:, 0], t, side="right") - 1, 0, len(rows) - 1)
        t0, t1, t2, _t3 = (rows[i, j] for j in range(4))
        ramp = t1 - t0
        v = np.minimum(self.speed_radps, np.where(i == 0, 0.5, 1.0) * self.travel_rad / self.ramp_s)
        # Velocity v * S((t - t0) / ramp) up, v * (1 - S((t - t2) / ramp)) down; S the quintic smoothstep,
        # whose integral is ramp * (2.5 x^4 - 3 x^5 + x^6).
        x_up = np.clip((t - t0) / ramp, 0.0, 1.0)
        x_dn = np.clip((t - t2) / ramp, 0.0, 1.0)
        s_up, ds_up, _dds_up = _smoothstep(x_up)
        s_dn, ds_dn, _dds_dn = _smoothstep(x_dn)
        area = lambda x: x**4 * (2.5 - 3.0 * x + x * x)
        dist = v * ramp * area(x_up) + v * np.clip(t - t1, 0.0, t2 - t1) + v * ramp * (x_dn - area(x_dn))
        dist = np.where(t < t0, 0.0, dist)
        vel = np.where(t < t0, 0.0, v * (s_up - s_dn))
        accel = np.where(t < t0, 0.0, v / ramp * (ds_up - ds_dn))
        return starts[i] + signs[i] * dist, signs[i] * vel, signs[i] * accel


def _closed_contact(d0: float, v0: float, w: float, h: float) -> tuple[float, float, float, float, bool]:
    """A linear spring contact ``d'' = -w^2 d`` (while ``d > 0``, free flight otherwise) over ``h`` s.

    Args:
        d0, v0: the compression (m, > 0 in contact) and its rate at the start.
        w: the contact's angular frequency ``sqrt(k / mu)``, rad/s.
        h: the step, s.

    Returns:
        ``(integral of max(d, 0) over the step (m s), d(h), d'(h), peak compression in the step, whether
        the contact ended in the step)``.
    """
    t, integral, peak = 0.0, 0.0, max(d0, 0.0)
    d, v = d0, v0
    if d <= 0.0:  # free flight until touch (the hand closing), or apart for good
        if v <= 0.0:
            return 0.0, d + v * h, v, 0.0, True
        t_touch = -d / v
        if t_touch >= h:
            return 0.0, d + v * h, v, 0.0, False
        t, d = t_touch, 0.0
    rest = h - t
    amp = math.hypot(d, v / w)
    theta = math.atan2(d, v / w)  # d(s) = amp sin(w s + theta), theta in [0, pi] while d >= 0
    s_end = (math.pi - theta) / w  # when d returns to 0
    span = min(rest, s_end)
    integral = amp / w * (math.cos(theta) - math.cos(w * span + theta))
    if theta <= 0.5 * math.pi <= w * span + theta:
        peak = max(peak, amp)
    else:
        peak = max(peak, amp * math.sin(w * span + theta))
    if s_end <= rest:  # apart: free flight for the remainder
        v_end = -amp * w
        return integral, v_end * (rest - s_end), v_end, peak, True
    return integral, amp * math.sin(w * rest + theta), amp * w * math.cos(w * rest + theta), peak, False


class HandContact:
    """The ISO/TS 15066 hand surrogate touching the arm: a free mass on a linear spring (Annex A).

    Args:
        dyn: the arm's Pinocchio model, with the frames of :data:`CONTACT_SITES`.
        stiffness_n_per_m: the hand's effective spring (ISO/TS 15066 Table A.2: 75 kN/m).
        mass_kg: the hand's effective mass (Table A.3: 0.6 kg).

    One touch at a time: :meth:`start` places the hand against a site, :meth:`step` resolves one
    world step and answers the mean force on the arm (base frame, N) at the contact point.
    Attributes after a touch: ``site``, ``point_m``, ``normal`` (into the hand), ``speed_mps`` (the
    closing speed at the touch), ``reflected_mass_kg`` (the arm's, along the normal),
    ``reduced_mass_kg``, ``peak_force_n`` (the touch's peak, continuous in time), ``active``.
    """

    def __init__(self, dyn: RobotDynamics, *, stiffness_n_per_m: float, mass_kg: float) -> None:
        self.dyn = dyn
        self.k = float(stiffness_n_per_m)
        self.m_hand = float(mass_kg)
        self.active = False
        self.site = "none"
        self.point_m = np.zeros(3)
        self.normal = np.zeros(3)
        self.speed_mps = 0.0
        self.reflected_mass_kg = 0.0
        self.reduced_mass_kg = 0.0
        self.peak_force_n = 0.0
        self._s_hand = self._v_hand = 0.0
        self._push: tuple[float, float] | None = None  # (peak force N, duration s) of a push; None: an impact
        self._push_s = 0.0

    def _site_state(
        self, q: NDArray[np.float64], dq: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The site's position and velocity (base frame) and its linear Jacobian (3, n)."""
        pos, _ = self.dyn.placement(q, self.site)
        jac = self.dyn.jacobian(q, self.site)[:3].copy()
        return pos, jac @ dq, jac

    def start(
        self, site: str, direction_sign: float, hand_speed_mps: float, q: NDArray[np.float64], dq: NDArray[np.float64]
    ) -> None:
        """Place the hand against ``site`` on the side joint 1 moves to (``direction_sign``), closing in."""
        self.site = site
        pos, vel, jac = self._site_state(q, dq)
        radial = np.array([pos[0], pos[1], 0.0])
        tangent = np.cross([0.0, 0.0, 1.0], radial)
        self.normal = direction_sign * tangent / np.linalg.norm(tangent)  # the arm's motion, into the hand
        jn = self.normal @ jac
        self.reflected_mass_kg = 1.0 / float(jn @ self.dyn.solve_mass(q, jn))
        self.reduced_mass_kg = self.m_hand * self.reflected_mass_kg / (self.m_hand + self.reflected_mass_kg)
        self._origin = pos.copy()
        self._s_hand, self._v_hand = 0.0, -float(hand_speed_mps)
        self.speed_mps = float(self.normal @ vel) - self._v_hand
        self.point_m = pos
        self.peak_force_n = 0.0
        self._push = None
        self.active = True

    def start_push(
        self,
        site: str,
        direction_sign: float,
        peak_force_n: float,
        duration_s: float,
        q: NDArray[np.float64],
        dq: NDArray[np.float64],
    ) -> None:
        """Press the hand against ``site`` from the side joint 1 moves to: a half-sine push (the paper's touches).

        The hand moves with the link's surface while the person presses it on: the force along the
        normal is ``peak_force_n sin(pi s / duration_s)`` for ``s`` in ``[0, duration_s]``, then the hand
        leaves. The hand's tissue spring (75 kN/m) only sets the indentation (``F / k``, 0.4 mm at
        30 N), not the force: a quasi-static contact in ISO/TS 15066's sense.
        """
        self.start(site, direction_sign, 0.0, q, dq)
        self.speed_mps = 0.0
        self._push = (float(peak_force_n), float(duration_s))
        self._push_s = 0.0

    def step(self, q: NDArray[np.float64], dq: NDArray[np.float64], h_s: float) -> tuple[NDArray[np.float64], float]:
        """Resolve one world step from the arm's state; ``(mean force on the arm (3,), peak force in the step)``.

        The two-body contact in closed form: the relative motion ``d = s_arm - s_hand`` is a spring
        oscillation of the reduced mass, the pair's centre of mass moves on (the arm's own drive
        acceleration within the step, a few m/s^2, is neglected against the contact's). The arm's
        ``s`` comes from PyBullet at each step; the hand's is the model's.
        """
        pos, vel, _ = self._site_state(q, dq)
        self.point_m = pos
        n = self.normal
        if self._push is not None:
            return self._push_step(n, h_s)
        s_arm, v_arm = float(n @ (pos - self._origin)), float(n @ vel)
        d0, v0 = s_arm - self._s_hand, v_arm - self._v_hand
        w = math.sqrt(self.k / self.reduced_mass_kg)
        integral, d1, v1, peak, ended = _closed_contact(d0, v0, w, h_s)
        m_a, m_h = self.reflected_mass_kg, self.m_hand
        share = m_a / (m_a + m_h)
        com, v_com = share * s_arm + (1 - share) * self._s_hand, share * v_arm + (1 - share) * self._v_hand
        self._s_hand = com + v_com * h_s - share * d1
        self._v_hand = v_com - share * v1
        peak_n = self.k * peak
        self.peak_force_n = max(self.peak_force_n, peak_n)
        if ended:
            self.active = False
        return -self.k * integral / h_s * n, peak_n

    def _push_step(self, n: NDArray[np.float64], h_s: float) -> tuple[NDArray[np.float64], float]:
        """The push's mean force over ``[s, s + h]`` (the half-sine's integral, closed form) and its peak."""
        peak_n, span = self._push
        s0, s1 = self._push_s, min(self._push_s + h_s, span)
        mean = peak_n * span / (math.pi * h_s) * (math.cos(math.pi * s0 / span) - math.cos(math.pi * s1 / span))
        top = (
            peak_n
            if s0 <= 0.5 * span <= s1
            else peak_n * max(math.sin(math.pi * s0 / span), math.sin(math.pi * s1 / span))
        )
        self._push_s += h_s
        self.peak_force_n = max(self.peak_force_n, top)
        if self._push_s >= span - 1e-12:
            self.active = False
        return -mean * n, top


class PositionDrive(JointDrive):
    """Joint position control of joint 1 (the others held), link-side friction, and the hand's force.

    The controller closes its loop on what the joint sensors measure, not on the link's true state:
    the encoder's quantised position and the velocity estimate with its noise (``sensors``, the
    sensor model of docs/physics.md section 3), drawn afresh at each 1 ms world step (the servo
    rate) from the episode's own generator. So ``tau_J`` carries ``D`` times the velocity noise, as
    a real joint controller's output does (the paper's LWR closes its loop on the measured ``q``,
    ``dq``, ``tau``, ``dtau``: section 4, Albu-Schaeffer et al. 2007).

    Args:
        dyn: the arm's Pinocchio model.
        robot: the robot spec (stiffness ladder, effort limits).
        friction: the link-side joint friction.
        sim: the sim facade of this world (the hand's force goes through it).
        hand: the hand contact.
        sensors: the joint sensors the controller reads (encoder resolution, velocity noise and range).
    """

    def __init__(
        self,
        dyn: RobotDynamics,
        robot: RobotSpec,
        friction: GazFriction,
        sim: Simulation,
        hand: HandContact,
        sensors: JointSensorSpec | None = None,
    ) -> None:
        self.dyn, self.robot, self.friction, self.sim, self.hand = dyn, robot, friction, sim, hand
        self.sensors = sensors or JointSensorSpec()
        self._rng = np.random.default_rng(0)
        self._noise = np.zeros((0, robot.dof))
        self._noise_left = 0
        self.k = np.asarray(robot.stiffness_nm_per_rad, dtype=np.float64)
        self.effort = np.asarray(robot.effort_limits_nm, dtype=np.float64)
        self._phi = friction.arrays
        self._tau_f = np.zeros(robot.dof)
        self.d = np.zeros((robot.dof, robot.dof))
        self.q_ref = np.zeros(robot.dof)
        self.dq_ref = np.zeros(robot.dof)
        self._ddq = np.zeros(robot.dof)
        self.feedforward = False  # the reference acceleration through the model's M(q) (the task sets it)
        self.profile = np.zeros((3, 1))
        # (time, site, direction sign, hand speed, push (peak force, duration) or None for an impact)
        self.touches: list[tuple[float, str, float, float, tuple[float, float] | None]] = []
        self.events: list[dict[str, Any]] = []
        self._reset_step()

    def _reset_step(self) -> None:
        self.step_force = np.zeros(3)
        self.step_tau = np.zeros(self.robot.dof)
        self.step_forces: list[float] = []
        self.step_peak_n = 0.0

    def reset(
        self,
        q0: NDArray[np.float64],
        profile: NDArray[np.float64],
        touches: Sequence[tuple[float, str, float, float, tuple[float, float] | None]],
        damping_ratio: float = 0.8,
        rng: np.random.Generator | None = None,
    ) -> None:
        """A new episode from rest at ``q0``; ``profile`` (3, n) is joint 1's (q, dq, ddq) per world step.

        ``rng`` draws the velocity noise the controller sees (None: a generator seeded 0).
        """
        self.q0 = np.asarray(q0, dtype=np.float64).copy()
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._noise_left = 0
        w_m, v_m = np.linalg.eigh(self.dyn.mass_matrix(self.q0))
        m_half = (v_m * np.sqrt(w_m)) @ v_m.T
        m_half_inv = (v_m / np.sqrt(w_m)) @ v_m.T
        w_a, v_a = np.linalg.eigh(m_half_inv @ np.diag(self.k) @ m_half_inv)
        # The factorisation design of envs.model.controller: every coupled mode gets damping_ratio.
        self.d = 2.0 * damping_ratio * m_half @ ((v_a * np.sqrt(np.maximum(w_a, 0.0))) @ v_a.T) @ m_half
        self.profile = profile
        self.offset_rad = 0.0
        self.offset_radps = 0.0
        self.clock_s = 0.0  # the world's time after the latest world step (the drive's clock)
        self.touches = list(touches)
        self.events = []
        self.q_ref[:] = self.q0
        self.dq_ref[:] = 0.0
        self.hand.active = False
        self._reset_step()

    def reference(self, time_s: float) -> None:
        """``q_ref`` and ``dq_ref`` (and the model's ``ddq``) at ``time_s`` (the profile plus the action's offset)."""
        i = min(round(time_s / WORLD_DT_S), self.profile.shape[1] - 1)
        self.q_ref[0] = self.q0[0] + self.profile[0, i] + self.offset_rad
        self.dq_ref[0] = self.profile[1, i] + self.offset_radps
        self._ddq[0] = self.profile[2, i]

    def measure(
        self, q: NDArray[np.float64], dq: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """What the controller reads of the true state: the encoder's quantised ``q`` and the noisy ``dq``.

        The same model as the observation's joint sensors (envs.world.sensors.joint_readings), with
        its own draws: rad, rad/s.
        """
        spec = self.sensors
        if self._noise_left == 0:  # unit normals in batches (one row a world step)
            self._noise = self._rng.standard_normal((1024, self.robot.dof))
            self._noise_left = 1024
        self._noise_left -= 1
        q_m = np.rint(q / spec.position_resolution_rad) * spec.position_resolution_rad
        dq_m = np.clip(
            dq + spec.velocity_noise_radps * self._noise[self._noise_left],
            -spec.velocity_range_radps,
            spec.velocity_range_radps,
        )
        return q_m, dq_m

    def torque(self, time_s: float, q: NDArray[np.float64], dq: NDArray[np.float64]) -> NDArray[np.float64]:
        """``K (q_ref - q_m) + D (dq_ref - dq_m) + C(q_m, dq_m) dq_m + g(q_m)``, within the effort limits.

        ``q_m``, ``dq_m``: the sensed state (:meth:`measure`), not the true ``q``, ``dq``.
        """
        self.offset_rad += self.offset_radps * WORLD_DT_S
        self.clock_s = time_s + WORLD_DT_S
        self.reference(time_s)
        q, dq = self.measure(q, dq)
        tau = self.k * (self.q_ref - q) + self.d @ (self.dq_ref - dq) + self.dyn.nonlinear_effects(q, dq)
        if self.feedforward:
            tau = tau + self.dyn.mass_matrix(q) @ self._ddq
        return np.minimum(np.maximum(tau, -self.effort), self.effort)

    def external(self, time_s: float, q: NDArray[np.float64], dq: NDArray[np.float64]) -> None:
        """The hand: a touch that is due starts; an active one pushes on the arm for this step."""
        hand = self.hand
        if not hand.active and self.touches and time_s >= self.touches[0][0] - 1e-12:
            _t, site, sign, speed, push = self.touches.pop(0)
            sign = sign if sign != 0.0 else 1.0
            if push is None:
                hand.start(site, sign, speed, q, dq)
            else:
                hand.start_push(site, sign, push[0], push[1], q, dq)
            self.events.append({"time_s": float(time_s), "site": site})
        if not hand.active:
            self.step_forces.append(0.0)
            return
        point = hand.point_m.copy()
        force, peak = hand.step(q, dq, WORLD_DT_S)
        jac = self.dyn.jacobian(q, hand.site)[:3]
        self.sim.apply_force("robot", self.sim.link_index("robot", hand.site), force, point)
        self.step_force += force
        self.step_tau += jac.T @ force
        self.step_forces.append(float(np.linalg.norm(force)))
        self.step_peak_n = max(self.step_peak_n, peak)
        self.last_point_m = point

    def link_torque(self, tau_nm: NDArray[np.float64], dq: NDArray[np.float64]) -> NDArray[np.float64]:
        """``tau_J - tau_f(dq)``: the link-side friction (docs/physics.md section 7.2), compiled."""
        gaz_friction_torque(dq, *self._phi, self._tau_f)
        return tau_nm - self._tau_f


def _check_range(name: str, value: Any, lo: float, hi: float, unit: str) -> tuple[float, float]:
    v = check_vector(name, value, 2, unit=unit)
    if not (lo <= v[0] <= v[1] <= hi):
        raise ValueError(f"{name} must be (low, high) with {lo} <= low <= high <= {hi} {unit}, got {value!r}")
    return float(v[0]), float(v[1])


class SingleJointTask(Task):
    """The single-joint collision test bed (module docstring).

    Args: as :class:`SingleJointEnv` (but ``render_mode``, the base env's).

    Attributes:
        drive: the position controller with friction and hand (the world's input).
        hand: the hand contact.
        profile: the episode's :class:`MotionProfile`.
    """

    reset_options = _RESET_OPTIONS
    fixed_options = ("control_dt_s",)

    def __init__(
        self,
        *,
        motion: str = "sine",
        collisions: bool = True,
        speed_radps: float = 0.5,
        episode_s: float | None = None,
        ramp_s: float = 0.8,
        travel_rad: float = 2.0,
        pause_s: float = 0.5,
        touch_gap_s: Sequence[float] = (1.0, 3.0),
        hand_speed_mps: Sequence[float] = (0.05, 0.3),
        touch: str = "impact",
        push_force_n: Sequence[float] = (10.0, 30.0),
        push_duration_s: Sequence[float] = (0.3, 0.6),
        feedforward: bool = False,
        action_scale_radps: float = 0.2,
        control_dt_s: float = 0.002,
    ) -> None:
        self.robot = check_robot("iiwa")
        self.motion = check_choice("motion", motion, MOTIONS)
        self.collisions = check_bool("collisions", collisions)
        self.speed_radps = check_number("speed_radps", speed_radps, lo=0.0, hi=2.0, lo_open=True, unit="rad/s")
        self.episode_s = (
            None if episode_s is None else check_number("episode_s", episode_s, lo=0.1, hi=3600.0, unit="s")
        )
        self.ramp_s = check_number("ramp_s", ramp_s, lo=0.05, hi=10.0, unit="s")
        self.travel_rad = check_number("travel_rad", travel_rad, lo=0.1, hi=4.0, unit="rad")
        self.pause_s = check_number("pause_s", pause_s, lo=0.0, hi=10.0, unit="s")
        self.touch_gap_s = _check_range("touch_gap_s", touch_gap_s, 0.05, 60.0, "s")
        self.hand_speed_mps = _check_range("hand_speed_mps", hand_speed_mps, 0.0, 1.0, "m/s")
        self.touch = check_choice("touch", touch, TOUCHES)
        self.feedforward = check_bool("feedforward", feedforward)
        # ISO/TS 15066 Table A.2: 140 N, the hand's (palm's) quasi-static limit, bounds a push.
        self.push_force_n = _check_range("push_force_n", push_force_n, 0.1, 140.0, "N")
        self.push_duration_s = _check_range("push_duration_s", push_duration_s, 0.01, 5.0, "s")
        self.action_scale_radps = check_number("action_scale_radps", action_scale_radps, lo=0.0, hi=1.0, unit="rad/s")
        dt = check_number("control_dt_s", control_dt_s, lo=0.001, hi=0.1, unit="s")
        if abs(dt * 1000 - round(dt * 1000)) > 1e-9:
            raise ValueError(f"control_dt_s must be a whole number of ms, got {control_dt_s!r}")
        self.control_dt_s = dt
        self.imu_spec = ImuSpec(sample_rate_hz=1000.0, aaf_cutoff_hz=258.0)  # not observed: the cheapest rate
        self.joint_sensor_spec = JointSensorSpec()  # the observation's joint sensors, and what the controller reads
        self.sensor_keys = ("joint_pos", "joint_vel", "joint_torque")
        text, _ = urdf_path(self.robot)
        self.dyn = RobotDynamics(text, self.robot.joint_names, CONTACT_SITES)
        self.friction = IIWA_FRICTION
        self.hand = HandContact(self.dyn, stiffness_n_per_m=_HAND.stiffness_n_per_m, mass_kg=_HAND.mass_kg)
        self.q0, err = self.dyn.inverse_kinematics(
            "tool_sphere", np.asarray(START_M), tool_down_rotation(self.robot.tool_yaw_rad), np.array(self.robot.seed_q)
        )
        if err > 1e-4:  # pragma: no cover - the start pose is fixed and in reach
            raise ValueError(f"start pose {START_M} out of reach (residual {err:.2e})")
        self.drive: PositionDrive | None = None
        self._drive_seed = np.random.SeedSequence(0, spawn_key=(16,))
        self.profile = self._profile(self.motion, self.speed_radps)
        self._episode = {"motion": self.motion, "collisions": self.collisions, "speed_radps": self.speed_radps}
        self._steps_per_control = round(dt / WORLD_DT_S)
        self._plan = ProtocolPlan(  # the world reads only the surface's plane: 1 m under the floor, never reached
            start_m=np.asarray(START_M),
            touch_m=np.array([0.5, 0.0, -0.975]),
            direction=np.array([0.0, 0.0, -1.0]),
            normal=np.array([0.0, 0.0, 1.0]),
            surface_point_m=np.array([0.5, 0.0, -1.0]),
            speed_mps=0.1,
        )
        self._peak = 0.0
        self._onset = math.inf

    def _profile(self, motion: str, speed: float) -> MotionProfile:
        if self.episode_s is not None:
            duration = self.episode_s
        elif motion == "sine":
            duration = 70.0  # 35 000 samples at 500 Hz: the paper's 70 000 are two such runs (section 3.1)
        else:
            first = MotionProfile(
                motion="constant",
                speed_radps=speed,
                ramp_s=self.ramp_s,
                travel_rad=self.travel_rad,
                pause_s=self.pause_s,
                duration_s=1.0,
            ).pass_times()[0]
            duration = float(first[3]) + 0.3
        return MotionProfile(
            motion=motion,
            duration_s=duration,
            speed_radps=speed,
            ramp_s=self.ramp_s,
            travel_rad=self.travel_rad,
            pause_s=self.pause_s,
        )

    # ---------------------------------------------------------------------------------- the task
    def observation_spaces(self) -> dict[str, spaces.Space]:
        """The position controller's reference: ``joint_pos_cmd`` (rad) and ``joint_vel_cmd`` (rad/s), (7,)."""
        dof = self.robot.dof
        return {"joint_pos_cmd": box(-2 * math.pi, 2 * math.pi, (dof,)), "joint_vel_cmd": box(-10.0, 10.0, (dof,))}

    def action_space(self) -> spaces.Box:
        """``Box(-1, 1, (1,))``: a velocity added to joint 1's profile, times ``action_scale_radps``."""
        return spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def command(self, action: NDArray[np.floating]) -> PositionDrive:
        """The world's input: the position drive, with the action's velocity offset.

        Raises:
            ValueError: an action that is not one finite number.
        """
        try:
            a = np.asarray(action, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            a = np.array([np.nan])
        if a.size != 1 or not np.isfinite(a).all():
            raise ValueError(f"the action must be one finite number in [-1, 1], got {action!r}")
        self.drive.offset_radps = float(np.clip(a[0], -1.0, 1.0)) * self.action_scale_radps
        self.drive._reset_step()
        return self.drive

    def reset(self, options: Mapping[str, Any], *, seed: int, rng: np.random.Generator) -> EpisodeSetup:
        """Draw the episode's touches (times, sites, sides, hand speeds) for its motion."""
        motion = check_choice("motion", options.get("motion", self.motion), MOTIONS)
        collisions = check_bool("collisions", options.get("collisions", self.collisions))
        speed = check_number(
            "speed_radps", options.get("speed_radps", self.speed_radps), lo=0.0, hi=2.0, lo_open=True, unit="rad/s"
        )
        self._episode = {"motion": motion, "collisions": collisions, "speed_radps": speed}
        self.profile = self._profile(motion, speed)
        n = round(self.profile.duration_s / WORLD_DT_S) + self._steps_per_control + 1
        t = np.arange(n) * WORLD_DT_S
        ref = np.stack(self.profile.at(t))
        touches: list[tuple[float, str, float, float, tuple[float, float] | None]] = []
        if collisions:
            if motion == "constant":
                _, t1, t2, _ = self.profile.pass_times()[0]
                times = [float(rng.uniform(t1 + 0.05, max(t2 - 0.05, t1 + 0.06)))]
            else:
                times, tt = [], self.profile.rest_s + float(rng.uniform(*self.touch_gap_s))
                while tt < self.profile.duration_s - 0.1:
                    times.append(tt)
                    tt += float(rng.uniform(*self.touch_gap_s))
            for tt in times:
                i = min(round(tt / WORLD_DT_S), n - 1)
                v = ref[1, i]
                sign = float(np.sign(v)) if abs(v) > 0.05 else float(rng.choice((-1.0, 1.0)))
                site = CONTACT_SITES[int(rng.integers(len(CONTACT_SITES)))]
                speed_mps = float(rng.uniform(*self.hand_speed_mps))
                push = None
                if self.touch == "push":
                    push = (float(rng.uniform(*self.push_force_n)), float(rng.uniform(*self.push_duration_s)))
                touches.append((tt, site, sign, speed_mps, push))
        self._touches = touches
        self._ref = ref
        # The controller's sensor noise: its own stream of the episode seed (the episode's rng is left as it was).
        self._drive_seed = np.random.SeedSequence(seed, spawn_key=(16,))
        self._peak, self._onset = 0.0, math.inf
        self._last_touch = None
        return EpisodeSetup(
            robot=self.robot,
            start_m=np.asarray(START_M),
            duration_s=self.profile.duration_s,
            material="none",
            specimen=None,
        )

    def build_scene(self, sim: Simulation) -> Target:
        """No bodies: the hand is a force model; the drive is made for this world's sim facade."""
        if self.drive is None or self.drive.sim is not sim:
            self.drive = PositionDrive(self.dyn, self.robot, self.friction, sim, self.hand, self.joint_sensor_spec)
        self.drive.feedforward = self.feedforward
        self.drive.reset(self.q0, self._ref, self._touches, rng=np.random.default_rng(self._drive_seed))
        return Target(specimen=None, plan=self._plan)

    def observe(self, reading: WorldStep) -> dict[str, NDArray[np.float32]]:
        """The controller's reference at the step's end."""
        drive = self.drive
        drive.reference(drive.clock_s)
        return {"joint_pos_cmd": drive.q_ref.astype(np.float32), "joint_vel_cmd": drive.dq_ref.astype(np.float32)}

    def reward(self, reading: WorldStep, truth: GroundTruth, success: bool) -> float:
        """0: a measurement env."""
        return 0.0

    def info(self, reading: WorldStep, truth: GroundTruth, success: bool) -> dict[str, Any]:
        """The hand's ground truth: the force sensor's torque on joint 1 and the contact (module docstring)."""
        drive, hand = self.drive, self.hand
        steps = self._steps_per_control
        forces = np.asarray(drive.step_forces[-steps:] or [0.0] * steps, dtype=np.float32)
        if forces.size < steps:
            forces = np.concatenate([np.zeros(steps - forces.size, np.float32), forces])
        touched = bool(drive.events)
        if touched and math.isinf(self._onset):
            self._onset = drive.events[0]["time_s"]
        self._peak = max(self._peak, drive.step_peak_n)
        force = drive.step_force / steps
        tau = drive.step_tau / steps
        point = hand.point_m if touched else np.zeros(3)
        return {
            "material": "hand" if touched else "none",
            "contact_force_n": forces,
            "in_contact": bool(hand.active),
            "onset_time_s": float(self._onset),
            "peak_force_n": float(self._peak),
            "tau_ext_nm": float(tau[0]),
            "tau_ext_joints_nm": tau.astype(np.float32),
            "hand_force_n": force.astype(np.float32),
            "contact_point_m": np.asarray(point, dtype=np.float32),
            "lever_m": float(math.hypot(point[0], point[1])),
            "contact_site": hand.site if touched else "none",
            "touch_time_s": float(drive.events[-1]["time_s"]) if touched else math.inf,
            "touches": len(drive.events),
            "touch_speed_mps": float(hand.speed_mps) if touched else 0.0,
            "touch_reduced_mass_kg": float(hand.reduced_mass_kg) if touched else 0.0,
            "touch_peak_force_n": float(hand.peak_force_n) if touched else 0.0,
        }


class SingleJointEnv(ImpactGymEnv):
    """``ImpactGym/SingleJointSine-v0``: joint 1 of the iiwa under position control, touched by a hand.

    Args:
        motion: "sine" (training: 0.05-0.3 Hz chirp, up to 2 rad/s) or "constant" (evaluation:
            constant-velocity passes with their acceleration phases).
        collisions: whether the hand touches the arm (False: contact-free motion).
        speed_radps: the constant-velocity passes' speed, rad/s (the paper: 0.5 and 1.0).
        episode_s: the episode's length, s; None: 70 s for "sine", one pass for "constant".
        ramp_s: the passes' speed-up and braking time, s (jerk-limited: a quintic smoothstep of the velocity).
        travel_rad: the passes' travel, rad (the first is half of it).
        pause_s: the rest between passes, s.
        touch_gap_s: (low, high) of the uniform time between touches in "sine", s.
        hand_speed_mps: (low, high) of the hand's own closing speed, m/s ("impact").
        touch: "impact" (the ISO/TS 15066 hand surrogate's transient contact: an 8 ms bounce) or
            "push" (the paper's touches: the hand pressed on the moving link, a half-sine force).
        push_force_n: (low, high) of a push's uniform peak force, N (at most ISO/TS 15066's 140 N).
        push_duration_s: (low, high) of a push's uniform duration, s.
        action_scale_radps: the action's full scale (a velocity added to joint 1's profile), rad/s.
        control_dt_s: the control period and the joint streams' sample period (0.002: 500 Hz), s.
        structure: fields of :class:`envs.world.structure.StructureSpec` (None: the defaults, the iiwa's
            gears' kinematic error on), e.g. ``{"gear_error": False}``.
        render_mode: None, "human" or "rgb_array".

    Reset options: ``motion``, ``collisions``, ``speed_radps``, ``seed``.

    Raises:
        ValueError: a bad value (naming it and the allowed ones), or an unknown kwarg.
    """

    def __init__(
        self,
        *,
        motion: str = "sine",
        collisions: bool = True,
        speed_radps: float = 0.5,
        episode_s: float | None = None,
        ramp_s: float = 0.8,
        travel_rad: float = 2.0,
        pause_s: float = 0.5,
        touch_gap_s: Sequence[float] = (1.0, 3.0),
        hand_speed_mps: Sequence[float] = (0.05, 0.3),
        touch: str = "impact",
        push_force_n: Sequence[float] = (10.0, 30.0),
        push_duration_s: Sequence[float] = (0.3, 0.6),
        feedforward: bool = False,
        action_scale_radps: float = 0.2,
        control_dt_s: float = 0.002,
        structure: Mapping[str, Any] | None = None,
        render_mode: str | None = None,
    ) -> None:
        spec = structure_spec(structure, where="SingleJointSine-v0's structure")
        task = SingleJointTask(
            motion=motion,
            collisions=collisions,
            speed_radps=speed_radps,
            episode_s=episode_s,
            ramp_s=ramp_s,
            travel_rad=travel_rad,
            pause_s=pause_s,
            touch_gap_s=touch_gap_s,
            hand_speed_mps=hand_speed_mps,
            touch=touch,
            push_force_n=push_force_n,
            push_duration_s=push_duration_s,
            feedforward=feedforward,
            action_scale_radps=action_scale_radps,
            control_dt_s=control_dt_s,
        )
        task.structure_spec = spec
        super().__init__(task, render_mode=render_mode)

    @property
    def sample_rate_hz(self) -> float:
        """The joint streams' rate, Hz."""
        return 1.0 / self.control_dt_s

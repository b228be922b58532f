"""The impact scenario: what an ImpactProtocol episode replays, and the straight-line plan.

A scenario is the IMU paper's experiment (Sec. III-A, Table I): robot, material, impact location,
direction (angle between the path and the surface) and speed, plus the seed that draws the
specimen and the noise. The plan is the paper's protocol: static pose, accelerate to constant
speed, straight Cartesian line into the surface, collide, return to the start.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from envs.model.robots import check_robot
from envs.physics.materials import check_material
from envs.validate import check_choice, check_number, check_seed

__all__ = ["DIRECTION_RANGE_DEG", "LOCATIONS", "SPEED_RANGE_MPS", "ImpactScenario", "ProtocolPlan"]

LOCATIONS: tuple[str, ...] = ("C2", "C3")
DIRECTION_RANGE_DEG = (30.0, 90.0)  # IMU paper Table I
SPEED_RANGE_MPS = (0.05, 0.45)  # IMU paper Table I and Fig. 12 (extrapolation)


@dataclass(frozen=True, kw_only=True)
class ImpactScenario:
    """One impact experiment.

    Attributes:
        robot: "panda" or "iiwa".
        material: "none" or a name of :data:`envs.physics.materials.MATERIALS`.
        location: "C2" or "C3" (IMU paper, Sec. III-A; the iiwa has its own equivalents).
        direction_deg: angle between the path and the surface, 30-90 deg (90: perpendicular).
        speed_mps: constant path speed, 0.05-0.45 m/s.
        azimuth_deg: heading of the path's horizontal part in the base frame (0: +x, 90: +y), for
            the paper's direction extrapolation (Fig. 11).
        location_offset_m: shift of the impact point from the location, base frame, m.
        seed: seed of the episode (specimen, noise), or None.
    """

    robot: str = "panda"
    material: str = "foam"
    location: str = "C2"
    direction_deg: float = 90.0
    speed_mps: float = 0.25
    azimuth_deg: float = 0.0
    location_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    seed: int | None = None

    def __post_init__(self) -> None:
        check_robot(self.robot)
        check_material(self.material)
        check_choice("location", self.location, LOCATIONS)
        lo, hi = DIRECTION_RANGE_DEG
        object.__setattr__(
            self, "direction_deg", check_number("direction_deg", self.direction_deg, lo=lo, hi=hi, unit="deg")
        )
        lo, hi = SPEED_RANGE_MPS
        object.__setattr__(self, "speed_mps", check_number("speed_mps", self.speed_mps, lo=lo, hi=hi, unit="m/s"))
        object.__setattr__(
            self, "azimuth_deg", check_number("azimuth_deg", self.azimuth_deg, lo=-180.0, hi=180.0, unit="deg")
        )
        offset = tuple(check_number("location_offset_m", v, lo=-0.2, hi=0.2, unit="m") for v in self.location_offset_m)
        if len(offset) != 3:
            raise ValueError(f"location_offset_m must have 3 entries, got {self.location_offset_m!r}")
        object.__setattr__(self, "location_offset_m", offset)
        if self.seed is not None:
            object.__setattr__(self, "seed", check_seed(self.seed))

    def replace(self, **changes: Any) -> ImpactScenario:
        """A copy with ``changes`` applied (and validated); unknown names raise ValueError."""
        fields = asdict(self)
        unknown = sorted(set(changes) - set(fields))
        if unknown:
            raise ValueError(f"unknown scenario options {unknown}; allowed: {', '.join(fields)}")
        fields.update(changes)
        return ImpactScenario(**fields)

    def to_dict(self) -> dict[str, Any]:
        """JSON-simple dict of the scenario."""
        d = asdict(self)
        d["location_offset_m"] = list(self.location_offset_m)
        return d


@dataclass(frozen=True, kw_only=True)
class ProtocolPlan:
    """Geometry and timing of the protocol for one scenario (positions of the sphere centre, m).

    Attributes:
        start_m: static pose, where the line starts and ends.
        touch_m: sphere centre when it first touches the undeformed surface.
        direction: unit vector of the path, into the surface.
        normal: unit surface normal (out of the surface).
        surface_point_m: the impact location on the surface.
        speed_mps: path speed.
        acceleration_mps2: acceleration to and from the path speed. 1 m/s^2, a moderate motion as in
            the IMU paper's protocol (Sec. III-A): the paper's unsupervised labelling takes the
            cluster of highest acceleration magnitude for the collision, which holds only while the
            robot's own accelerations stay below those its softest impacts cause. At 3 m/s^2 the
            motion's own phases out-shook a foam contact (the tool pressed into foam and released
            from it reads 3-4 m/s^2, the 3 m/s^2 ramps 2.8-4.6 m/s^2, 20 ms means), and the foam
            labels landed on them.
        static_s: time at rest before the motion.
        overtravel_m: how far past the touching point the reference keeps the path speed; it brakes
            only after that, so the impact always happens at the nominal speed.
        dwell_s: time at the end of the line before returning.
    """

    start_m: NDArray[np.float64]
    touch_m: NDArray[np.float64]
    direction: NDArray[np.float64]
    normal: NDArray[np.float64]
    surface_point_m: NDArray[np.float64]
    speed_mps: float
    acceleration_mps2: float = 1.0
    static_s: float = 0.3
    overtravel_m: float = 0.015
    dwell_s: float = 0.2
    return_speed_mps: float = 0.1

    @classmethod
    def for_scenario(
        cls,
        scenario: ImpactScenario,
        *,
        location_m: NDArray[np.float64],
        sphere_radius_m: float,
        standoff_m: float | None = None,
    ) -> ProtocolPlan:
        """The plan for ``scenario`` at ``location_m`` (the robot's location table entry).

        ``standoff_m`` is the start's distance from the touching point along the path; by default 80 mm,
        or the acceleration distance plus 50 mm where that is longer (above 0.245 m/s), so the speed
        has settled on the nominal one by the impact.
        """
        if standoff_m is None:
            accel = cls.__dataclass_fields__["acceleration_mps2"].default
            standoff_m = max(0.08, scenario.speed_mps**2 / (2.0 * accel) + 0.05)
        theta = math.radians(scenario.direction_deg)
        psi = math.radians(scenario.azimuth_deg)
        direction = np.array([math.cos(theta) * math.cos(psi), math.cos(theta) * math.sin(psi), -math.sin(theta)])
        normal = np.array([0.0, 0.0, 1.0])  # surfaces parallel to the base x-y plane (Sec. III-A)
        surface = np.asarray(location_m, dtype=float) + np.asarray(scenario.location_offset_m)
        touch = surface + sphere_radius_m * normal
        return cls(
            start_m=touch - standoff_m * direction,
            touch_m=touch,
            direction=direction,
            normal=normal,
            surface_point_m=surface,
            speed_mps=scenario.speed_mps,
            return_speed_mps=max(scenario.speed_mps, 0.1),
        )

    @cached_property
    def line_length_m(self) -> float:
        """Length of the line: standoff, overtravel at full speed, then the braking distance."""
        brake = self.speed_mps**2 / (2.0 * self.acceleration_mps2)
        return float(np.linalg.norm(self.touch_m - self.start_m)) + self.overtravel_m + brake

    def _leg_duration(self, speed: float) -> float:
        cached = self.__dict__.setdefault("_durations", {})
        if speed not in cached:
            cached[speed] = self._compute_leg_duration(speed)
        return cached[speed]

    def _compute_leg_duration(self, speed: float) -> float:
        t_acc = speed / self.acceleration_mps2
        d_acc = speed * t_acc  # accelerating and braking together
        length = self.line_length_m
        if d_acc >= length:
            return 2.0 * math.sqrt(length / self.acceleration_mps2)
        return 2.0 * t_acc + (length - d_acc) / speed

    @cached_property
    def duration_s(self) -> float:
        """Time from the episode start until the tool is back at rest at the start."""
        return (
            self.static_s
            + self._leg_duration(self.speed_mps)
            + self.dwell_s
            + self._leg_duration(self.return_speed_mps)
        )

    def _profile(self, speed: float) -> tuple[float, float, float, float, float]:
        """``(a, length, t_acc, speed, total)`` of a leg at ``speed``: a triangular profile where the
        line is too short to reach it (then ``speed`` is the peak reached)."""
        a, length = self.acceleration_mps2, self.line_length_m
        t_acc = speed / a
        if speed * t_acc >= length:  # triangular profile
            t_acc = math.sqrt(length / a)
            speed = a * t_acc
        return a, length, t_acc, speed, self._leg_duration(speed)

    def _leg(self, t: float, speed: float) -> tuple[float, float]:
        """Distance and speed along a trapezoidal leg, ``t`` seconds into it."""
        a, length, t_acc, speed, total = self._profile(speed)
        t = min(max(t, 0.0), total)
        if t < t_acc:
            return 0.5 * a * t * t, a * t
        if t > total - t_acc:
            r = total - t
            return length - 0.5 * a * r * r, a * r
        return 0.5 * a * t_acc**2 + speed * (t - t_acc), speed

    def _leg_table(self, t: NDArray[np.float64], speed: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`_leg` at every time of ``t``, element by element with the same operations (bit-identical)."""
        a, length, t_acc, speed, total = self._profile(speed)
        t = np.where(0.0 > t, 0.0, t)  # Python's min(max(t, 0.0), total), argument order included
        t = np.where(total < t, total, t)
        r = total - t
        cruise = 0.5 * a * t_acc**2 + speed * (t - t_acc)
        s = np.where(t < t_acc, 0.5 * a * t * t, np.where(t > total - t_acc, length - 0.5 * a * r * r, cruise))
        v = np.where(t < t_acc, a * t, np.where(t > total - t_acc, a * r, speed))
        return s, v

    def table(self, dt_s: float, duration_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Reference positions and velocities, (n, 3) each, at ``t = 0, dt, 2 dt, ...`` up to ``duration_s``.

        Row ``k`` is :meth:`reference` at ``k * dt_s``, bit for bit: the same operations, vectorised.
        """
        t1 = np.arange(round(duration_s / dt_s) + 2, dtype=float) * dt_s - self.static_s
        leg1 = self._leg_duration(self.speed_mps)
        s_out, v_out = self._leg_table(t1, self.speed_mps)
        t2 = t1 - leg1 - self.dwell_s
        s_back, v_back = self._leg_table(t2, self.return_speed_mps)
        first, dwell = t1 <= leg1, t2 <= 0.0
        s = np.where(first, s_out, np.where(dwell, self.line_length_m, self.line_length_m - s_back))
        v = np.where(first, v_out, np.where(dwell, 0.0, -v_back))
        start, d = np.array(self.start_m, dtype=float), np.array(self.direction, dtype=float)
        return start[None, :] + s[:, None] * d[None, :], v[:, None] * d[None, :]

    def reference(self, t: float) -> tuple[list[float], list[float]]:
        """Reference position (m) and velocity (m/s) of the sphere centre at time ``t`` (s), as lists."""
        start, d = self.__dict__.get("_start_list"), self.__dict__.get("_dir_list")
        if start is None:
            start, d = self.__dict__["_start_list"], self.__dict__["_dir_list"] = (
                self.start_m.tolist(),
                self.direction.tolist(),
            )
        t1 = t - self.static_s
        leg1 = self._leg_duration(self.speed_mps)
        if t1 <= leg1:
            s, v = self._leg(t1, self.speed_mps)
        else:
            t2 = t1 - leg1 - self.dwell_s
            if t2 <= 0.0:
                s, v = self.line_length_m, 0.0
            else:
                s, v = self._leg(t2, self.return_speed_mps)
                s, v = self.line_length_m - s, -v
        return [start[i] + s * d[i] for i in range(3)], [v * d[i] for i in range(3)]

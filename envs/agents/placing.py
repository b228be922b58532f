"""The scripted placing agent of ``ImpactGym/PackItem-v0``.

:class:`PlacingPolicy`: align above the box, descend vertically at 0.2 m/s, stop at the place depth;
a function of the observation (``ee_pos``, ``ee_vel``, ``goal_pos``) that reads no ground truth.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from envs.contract import MAX_LINEAR_SPEED_MPS, check_speed, limit_acceleration
from envs.validate import check_positive

__all__ = ["PlacingPolicy"]

_HOLD_ABOVE_M = 0.005  # it aligns this far above its approach height


class PlacingPolicy:
    """The scripted placing agent of ``ImpactGym/PackItem-v0``: a function of the observation.

    Above the approach height (``goal_pos`` z + ``approach_above_goal_m``) it aligns x-y with
    ``goal_pos`` (P control) 5 mm above the approach height; once aligned it descends vertically at
    ``descent_speed_mps``. Below the approach height it never moves sideways: it goes straight
    down to ``goal_pos``'s depth and stops there (P control on z), so that after a retry has shifted
    the tool past the insert it just goes on down. Below the approach height and more than
    ``realign_radius_m`` away from ``goal_pos`` in x-y (control handed back beside the box, e.g.
    after opening the lid) it rises vertically to the approach height, aligns and descends again.

    Args:
        descent_speed_mps: the vertical descent, within the classifier's training range 0.1-0.25 m/s.
        approach_above_goal_m: the approach height above the place depth (0.21 m: sphere centre
            at 0.37 m, 93 mm above the touching point; a retry must back off less than that).
        realign_radius_m: x-y distance from ``goal_pos`` beyond which it re-approaches (above any
            retry shift, below the distance to the lid's handle).
        gain_per_s: the P gain on position errors, 1/s.
        align_tolerance_m: the x-y error below which it starts descending.
        max_accel_mps2: the commanded velocity stays within ``max_accel_mps2`` x ``accel_horizon_s``
            of the measured one (``ee_vel``) on every axis where it would speed the tool up (braking
            is not limited), so the arm accelerates smoothly (the IMU paper's protocol
            and a real arm's motion generator do; a velocity step rings the IMU at 10 m/s^2, which the
            classifier has never seen without a contact).
        accel_horizon_s: the look-ahead of that limit.
    """

    def __init__(
        self,
        *,
        descent_speed_mps: float = 0.2,
        approach_above_goal_m: float = 0.21,
        realign_radius_m: float = 0.06,
        gain_per_s: float = 8.0,
        align_tolerance_m: float = 0.002,
        max_accel_mps2: float = 3.0,
        accel_horizon_s: float = 0.02,
    ) -> None:
        self.descent_speed_mps = check_speed("descent_speed_mps", descent_speed_mps)
        self.approach_above_goal_m = check_positive("approach_above_goal_m", approach_above_goal_m, unit="m")
        self.realign_radius_m = check_positive("realign_radius_m", realign_radius_m, unit="m")
        self.gain_per_s = check_positive("gain_per_s", gain_per_s, unit="1/s")
        self.align_tolerance_m = check_positive("align_tolerance_m", align_tolerance_m, unit="m")
        self._max_dv = check_positive("max_accel_mps2", max_accel_mps2, unit="m/s^2") * check_positive(
            "accel_horizon_s", accel_horizon_s, unit="s"
        )

    def act(self, obs: Mapping[str, NDArray[np.float32]]) -> NDArray[np.float32]:
        """The action for observation ``obs`` (only ``ee_pos``, ``ee_vel`` and ``goal_pos`` are read)."""
        px, py, pz = (float(v) for v in obs["ee_pos"])
        gx, gy, gz = (float(v) for v in obs["goal_pos"])
        k, speed = self.gain_per_s, self.descent_speed_mps
        ex, ey = gx - px, gy - py
        lateral = math.hypot(ex, ey)
        approach_z = gz + self.approach_above_goal_m
        vx = vy = 0.0
        if pz >= approach_z:
            scale = min(1.0, speed / (k * lateral)) if lateral > 0.0 else 1.0
            vx, vy = k * ex * scale, k * ey * scale
            # Aligned: down; else hold just above the approach height.
            hold = min(max(k * (approach_z + _HOLD_ABOVE_M - pz), -speed), speed)
            vz = -speed if lateral < self.align_tolerance_m else hold
        elif lateral > self.realign_radius_m:
            vz = speed
        else:
            vz = min(max(k * (gz - pz), -speed), speed)
        # Acceleration limit, braking free: where the command asks for less speed the same way (braking,
        # or holding still against a drift) it is not limited: a limit there keeps the command next to
        # a velocity the arm is pushed into (a tool pressed into an insert drifts sideways, and the
        # command followed the drift, 5 cm in a second).
        want = np.array([vx, vy, vz, 0.0, 0.0, 0.0]) / MAX_LINEAR_SPEED_MPS
        return limit_acceleration(want, obs["ee_vel"], self._max_dv, free_braking=True)

"""The motion of the modal paper's test (Sec. 4.1): random moves between five working poses, and rest.

:class:`PoseCycler` drives ``ImpactGym/ModalTest-v0`` (or any env with ``ee_pos`` in its
observation): it stands still at a pose for a drawn time, then moves the tool in a straight line
to another pose drawn at random, with a trapezoidal speed profile (the contract's
:func:`envs.contract.limit_acceleration` smooths the command), and so on. The tool's orientation
is left to the controller (zero angular twist).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from envs.contract import MAX_LINEAR_SPEED_MPS
from envs.validate import check_number

__all__ = ["PoseCycler"]


class PoseCycler:
    """Random moves between working poses, with stand-stills.

    Args:
        poses_m: ``(P, 3)`` the poses (tool sphere centre, base frame), m.
        rng: the draws (next pose, rest times).
        speed_mps: cruise speed (at most the action's full scale).
        acceleration_mps2: the ramps' acceleration.
        rest_s: (low, high) of the uniform rest at each pose, s.
        control_dt_s: the env's control period, s.

    Raises:
        ValueError: fewer than two poses, or a bad number.
    """

    def __init__(
        self,
        poses_m: NDArray[np.float64],
        rng: np.random.Generator,
        *,
        speed_mps: float = 0.15,
        acceleration_mps2: float = 0.5,
        rest_s: tuple[float, float] = (0.2, 1.0),
        control_dt_s: float = 0.005,
    ) -> None:
        p = np.asarray(poses_m, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 2 or not np.isfinite(p).all():
            raise ValueError(f"poses_m must be (P >= 2, 3) finite positions, got shape {p.shape}")
        self.poses_m = p
        self.rng = rng
        self.speed_mps = check_number("speed_mps", speed_mps, lo=0, hi=MAX_LINEAR_SPEED_MPS, lo_open=True, unit="m/s")
        self.acceleration_mps2 = check_number("acceleration_mps2", acceleration_mps2, lo=0, hi=5, lo_open=True)
        lo, hi = (check_number("rest_s", v, lo=0, hi=60, unit="s") for v in rest_s)
        if lo > hi:
            raise ValueError(f"rest_s must be (low, high) with low <= high, got {rest_s!r}")
        self.rest_s = (lo, hi)
        self.dt = check_number("control_dt_s", control_dt_s, lo=0, hi=0.1, lo_open=True, unit="s")
        self.reset()

    def reset(self) -> None:
        """Start resting (at whichever pose the arm is)."""
        self._target: NDArray[np.float64] | None = None
        self._rest_left = float(self.rng.uniform(*self.rest_s))
        self._speed = 0.0

    @property
    def moving(self) -> bool:
        """Whether the tool is on its way to a pose."""
        return self._target is not None

    def act(self, obs: Mapping[str, NDArray[np.floating]]) -> NDArray[np.float32]:
        """The action of one control step, from the observation's ``ee_pos``."""
        pos = np.asarray(obs["ee_pos"], dtype=np.float64)
        action = np.zeros(6, dtype=np.float32)
        if self._target is None:
            self._rest_left -= self.dt
            if self._rest_left > 0:
                return action
            here = int(np.argmin(np.linalg.norm(self.poses_m - pos, axis=1)))
            others = [i for i in range(len(self.poses_m)) if i != here]
            self._target = self.poses_m[others[int(self.rng.integers(len(others)))]]
        err = self._target - pos
        dist = float(np.linalg.norm(err))
        # trapezoid: accelerate to cruise, brake to reach the pose at rest (v^2 = 2 a d)
        v_brake = np.sqrt(2.0 * self.acceleration_mps2 * max(dist - 0.002, 0.0))
        self._speed = min(self._speed + self.acceleration_mps2 * self.dt, self.speed_mps, v_brake)
        if dist < 0.003:
            self._target = None
            self._speed = 0.0
            self._rest_left = float(self.rng.uniform(*self.rest_s))
            return action
        action[:3] = (err / dist * self._speed / MAX_LINEAR_SPEED_MPS).astype(np.float32)
        return action

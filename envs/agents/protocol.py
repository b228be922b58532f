"""The scripted controller of the IMU paper's protocol (Sec. III-A).

Static pose, accelerate to constant speed, straight Cartesian line into the surface, collide,
return to the start. It follows the env's :class:`envs.tasks.scenario.ProtocolPlan` with a feed-forward
velocity and a proportional correction on the measured ``ee_pos``; it reads no ground truth.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from numba import njit
from numpy.typing import NDArray

from envs.contract import MAX_LINEAR_SPEED_MPS
from envs.validate import check_positive

__all__ = ["ProtocolController"]


class ProtocolController:
    """Actions that drive ``ImpactGym/ImpactProtocol-v0`` through the protocol.

    Args:
        env: the env (wrapped or not); its plan is read at each call, so it follows resets.
        position_gain_per_s: proportional gain on the position error, 1/s.
    """

    def __init__(self, env: gym.Env, *, position_gain_per_s: float = 20.0) -> None:
        self.gain = check_positive("position_gain_per_s", position_gain_per_s, unit="1/s")
        self.env = env
        self._base = env.unwrapped
        self._plan = None

    def act(self, obs: Mapping[str, NDArray[np.float32]], info: Mapping[str, Any]) -> NDArray[np.float32]:
        """The action for the observation and info of the current step."""
        base = self._base
        plan = base.plan
        if plan is None:
            raise RuntimeError("reset the env before asking the controller for actions")
        if plan is not self._plan:  # a new episode: tabulate its reference once
            self._plan = plan
            self._dt = base.control_dt_s
            self._p_ref, self._v_ref = plan.table(self._dt, base.duration_s + 1.0)
        k = min(round(info["time_s"] / self._dt) + 1, len(self._p_ref) - 1)
        return _action(self._p_ref[k], self._v_ref[k], obs["ee_pos"], self.gain, 1.0 / MAX_LINEAR_SPEED_MPS)


@njit(cache=True)
def _action(p_ref, v_ref, ee_pos, gain, scale):  # pragma: no cover - compiled
    """Feed-forward velocity plus P correction, in units of the env's full-scale speed, clipped."""
    out = np.zeros(6, np.float32)
    for i in range(3):
        out[i] = min(max((v_ref[i] + gain * (p_ref[i] - ee_pos[i])) * scale, -1.0), 1.0)
    return out

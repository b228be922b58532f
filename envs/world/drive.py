"""A joint-space drive: the world input of a test bed whose arm is commanded in joint space.

:meth:`envs.world.impact_world.ImpactWorld.step` takes a tool twist, which its Cartesian velocity
controller turns into joint torques. A task whose arm moves under joint position control (the
single-joint bed of ``ImpactGym/SingleJointSine-v0``) hands the world a :class:`JointDrive` in
place of the twist (its :meth:`envs.core.Task.command` returns one); the world then asks the drive,
on each 1 ms world step,

1. :meth:`JointDrive.torque`: the drive torque ``tau_J`` at the step's start state; the link-side
   joint torque sensors read it (docs/physics.md section 3);
2. :meth:`JointDrive.external`: apply any external forces of the step through the sim facade
   (a hand pressing on a link);
3. :meth:`JointDrive.link_torque`: the torque that actually drives the link in PyBullet, ``tau_J``
   less the link-side joint friction (docs/physics.md section 7.2: the friction acts between the
   sensor and the link, so the sensor keeps reading ``tau_J``).

Everything else of the world step (PyBullet's step, the sensing, the instrumented tool contact if
the task has one) is the twist path's.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
from numpy.typing import NDArray

__all__ = ["JointDrive"]


class JointDrive(ABC):
    """What the world asks a joint-space command on each world step (module docstring)."""

    @abstractmethod
    def torque(self, time_s: float, q: NDArray[np.float64], dq: NDArray[np.float64]) -> NDArray[np.float64]:
        """The drive torques ``tau_J`` (Nm, one per joint) at the world step's start.

        Args:
            time_s: the world's time at the step's start, s.
            q, dq: the true joint state there, rad and rad/s.
        """

    def external(self, time_s: float, q: NDArray[np.float64], dq: NDArray[np.float64]) -> None:
        """Apply this step's external forces (through the sim facade the task holds); none by default."""
        return None

    def link_torque(self, tau_nm: NDArray[np.float64], dq: NDArray[np.float64]) -> NDArray[np.float64]:
        """The torque that drives the links in PyBullet: ``tau_J`` itself by default (no joint friction)."""
        return tau_nm

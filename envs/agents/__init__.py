"""Scripted agents that drive the tasks: :class:`ProtocolController` (the IMU paper's protocol, for
``ImpactGym/ImpactProtocol-v0``) and :class:`PlacingPolicy` (``ImpactGym/PackItem-v0``)."""

from __future__ import annotations

from envs.agents.placing import PlacingPolicy
from envs.agents.protocol import ProtocolController

__all__ = ["PlacingPolicy", "ProtocolController"]

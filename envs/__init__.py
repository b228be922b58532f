"""impactgym environments: robot arms that hit materials and human-body surrogates, and feel it.

Importing ``envs`` registers the ``ImpactGym`` ids and loads no PyBullet (entry points are
strings). ``gym.make("ImpactGym/ImpactProtocol-v0")`` after ``import envs``, or
``gym.make("envs:ImpactGym/ImpactProtocol-v0")`` without it.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

__all__ = ["ENV_IDS", "ProtocolController", "__version__"]

__version__ = "0.1.0"

ENV_IDS: tuple[str, ...] = ("ImpactGym/ImpactProtocol-v0", "ImpactGym/PackItem-v0")

if "ImpactGym/ImpactProtocol-v0" not in gym.registry:
    gym.register(id="ImpactGym/ImpactProtocol-v0", entry_point="envs.tasks.impact_protocol:ImpactProtocolEnv")
if "ImpactGym/PackItem-v0" not in gym.registry:
    gym.register(id="ImpactGym/PackItem-v0", entry_point="envs.tasks.pack_item:PackItemEnv")


def __getattr__(name: str) -> Any:
    if name == "ProtocolController":
        from envs.agents.protocol import ProtocolController

        return ProtocolController
    raise AttributeError(f"module 'envs' has no attribute {name!r}")

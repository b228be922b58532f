"""impactgym environments: robot arms that hit materials and human-body surrogates, and feel it.

Importing ``envs`` registers the ``ImpactGym`` ids and loads no PyBullet (entry points are
strings). ``gym.make("ImpactGym/ImpactProtocol-v0")`` after ``import envs``, or
``gym.make("envs:ImpactGym/ImpactProtocol-v0")`` without it.

Every env is :class:`envs.core.ImpactGymEnv` with a task (``envs/tasks/``); a new env is a task
file and one entry of the registry table below (``envs/core.py`` says how to write the task).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

__all__ = ["ENV_IDS", "PlacingPolicy", "ProtocolController", "__version__"]

__version__ = "0.1.0"

# id -> entry point (the task file's env class)
_ENVS: dict[str, str] = {
    "ImpactGym/ImpactProtocol-v0": "envs.tasks.impact_protocol:ImpactProtocolEnv",
    "ImpactGym/PackItem-v0": "envs.tasks.pack_item:PackItemEnv",
    "ImpactGym/ModalTest-v0": "envs.tasks.modal_test:ModalTestEnv",
    "ImpactGym/SingleJointSine-v0": "envs.tasks.single_joint:SingleJointEnv",
}
ENV_IDS: tuple[str, ...] = tuple(_ENVS)
# id -> vector entry point (``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")``)
_VECTOR_ENVS: dict[str, str] = {"ImpactGym/ImpactProtocol-v0": "envs.vector:ImpactProtocolVectorEnv"}

for _id, _entry_point in _ENVS.items():
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=_entry_point, vector_entry_point=_VECTOR_ENVS.get(_id))


def __getattr__(name: str) -> Any:
    if name in ("PlacingPolicy", "ProtocolController"):
        import envs.agents

        return getattr(envs.agents, name)
    raise AttributeError(f"module 'envs' has no attribute {name!r}")

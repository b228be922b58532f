"""A native vector env: N ImpactGym scenes stepped in one process.

``gym.make_vec("ImpactGym/ImpactProtocol-v0", num_envs=N, vectorization_mode="vector_entry_point")``
returns :class:`ImpactVectorEnv`. Each scene is one base env (:class:`envs.core.ImpactGymEnv`) with
its own PyBullet client, so scene ``i`` of a vector env reset with ``seed=s`` gives the observations
of the single env reset with ``seed=s + i``, step for step (tested). N arms in one PyBullet world
(filtered from each other) were not tried: they would share one constraint solver and broadphase,
and bit-for-bit equality with the single env would then have to be shown, not assumed.

What it saves against :class:`gymnasium.vector.SyncVectorEnv` over ``gym.make`` envs: the per-env
``PassiveEnvChecker`` and ``OrderEnforcing`` wrappers, the per-env deep copies and Gymnasium's
scene-by-scene info merge (the infos are batched a key at a time, to the same arrays); the scenes' worlds
still step one after another (see ``scripts/benchmark.py``'s ``vector_*`` figures for what that buys).
Autoreset is Gymnasium's default, ``AutoresetMode.NEXT_STEP``, as in ``SyncVectorEnv``.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import load_env_creator
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array
from numpy.typing import NDArray

from envs.core import ImpactGymEnv

__all__ = ["ImpactProtocolVectorEnv", "ImpactVectorEnv"]


class ImpactVectorEnv(VectorEnv):
    """``num_envs`` scenes of one registered ImpactGym env, each with its own PyBullet client.

    Args:
        env_id: a registered ImpactGym id (its ``entry_point`` builds each scene).
        num_envs: the number of scenes, >= 1.
        render_mode: None or "rgb_array" (``render`` gives one frame per scene).
        **kwargs: the env's keyword arguments (as for ``gym.make``), the same for every scene.

    Raises:
        ValueError: a bad ``num_envs``, an unknown ``env_id`` or a ``render_mode`` other than those.
    """

    metadata: ClassVar[dict[str, Any]] = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"]}

    def __init__(self, env_id: str, num_envs: int, *, render_mode: str | None = None, **kwargs: Any) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if env_id not in gym.registry:
            ids = sorted(k for k in gym.registry if k.startswith("ImpactGym/"))
            raise ValueError(f"unknown env id {env_id!r}; registered ImpactGym ids: {ids}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r}; allowed: None, rgb_array")
        creator = load_env_creator(gym.registry[env_id].entry_point)
        self.envs: list[ImpactGymEnv] = []
        try:
            for _ in range(int(num_envs)):
                self.envs.append(creator(render_mode=render_mode, **kwargs))
        except Exception:
            self.close_extras()
            raise
        first = self.envs[0]
        self.num_envs = int(num_envs)
        self.render_mode = render_mode
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = {**type(self).metadata, "render_fps": first.metadata.get("render_fps")}
        self._obs = create_empty_array(self.single_observation_space, n=self.num_envs, fn=np.zeros)
        space = self.single_observation_space
        self._flat_dict = isinstance(space, gym.spaces.Dict) and all(
            isinstance(sub, gym.spaces.Box) for sub in space.spaces.values()
        )
        self._rewards = np.zeros(self.num_envs, dtype=np.float64)
        self._terminations = np.zeros(self.num_envs, dtype=np.bool_)
        self._truncations = np.zeros(self.num_envs, dtype=np.bool_)
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)

    def reset(
        self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
        """Reset every scene: scene ``i`` with ``seed + i`` (an int), ``seed[i]`` (a list) or None.

        ``options`` go to every scene (its ``reset(options=...)``).

        Raises:
            ValueError: a seed list of the wrong length.
        """
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed must be an int, None or {self.num_envs} seeds, got {len(seeds)}: {seed!r}")
        if seed is not None:
            self._np_random, self._np_random_seed = gym.utils.seeding.np_random(seeds[0])
        self._terminations[:] = False
        self._truncations[:] = False
        self._autoreset[:] = False
        observations, infos = [], []
        for env, s in zip(self.envs, seeds, strict=True):
            obs, info = env.reset(seed=s, options=options)
            observations.append(obs)
            infos.append(info)
        return self._batch(observations), self._batch_infos(infos)

    def step(
        self, actions: NDArray[Any]
    ) -> tuple[dict[str, NDArray[Any]], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        """Step every scene with its row of ``actions``; a scene that ended last step is reset instead."""
        actions = np.asarray(actions)
        if actions.shape[:1] != (self.num_envs,):
            raise ValueError(f"actions must have {self.num_envs} rows (one per scene), got shape {actions.shape}")
        observations, infos = [], []
        for i, env in enumerate(self.envs):
            if self._autoreset[i]:
                obs, info = env.reset()
                self._rewards[i] = 0.0
                self._terminations[i] = False
                self._truncations[i] = False
            else:
                obs, reward, terminated, truncated, info = env.step(actions[i])
                self._rewards[i] = reward
                self._terminations[i] = terminated
                self._truncations[i] = truncated
            observations.append(obs)
            infos.append(info)
        np.logical_or(self._terminations, self._truncations, out=self._autoreset)
        return (
            self._batch(observations),
            self._rewards.copy(),
            self._terminations.copy(),
            self._truncations.copy(),
            self._batch_infos(infos),
        )

    def _batch_infos(self, infos: list[dict[str, Any]]) -> dict[str, Any]:
        """The scenes' infos as Gymnasium's ``VectorEnv._add_info`` batches them, one key at a time.

        Every scene's info has the same keys (the base env's and its task's): each key becomes one
        fresh array of the first scene's value's type (a scalar's type, an array's dtype and shape,
        else an object array), with an all-true ``_key`` mask. Anything else (keys that differ between
        scenes, nested dicts, ``final_obs``) goes through ``_add_info`` scene by scene.
        """
        first = infos[0]
        keys = first.keys()
        if "final_obs" in first or any(info.keys() != keys for info in infos):
            return self._add_slowly(infos)
        out: dict[str, Any] = {}
        n = self.num_envs
        for key, value in first.items():
            kind = type(value)
            values = [info[key] for info in infos]
            if kind in (int, float, bool) or issubclass(kind, np.number):
                array = np.array(values, dtype=kind)
            elif isinstance(value, np.ndarray):
                array = np.empty((n, *value.shape), dtype=value.dtype)
                for i, v in enumerate(values):
                    array[i] = v
            elif isinstance(value, dict):
                return self._add_slowly(infos)
            else:
                array = np.empty(n, dtype=object)
                for i, v in enumerate(values):
                    array[i] = v
            out[key], out[f"_{key}"] = array, np.ones(n, dtype=np.bool_)
        return out

    def _add_slowly(self, infos: list[dict[str, Any]]) -> dict[str, Any]:
        """Gymnasium's ``_add_info``, scene by scene."""
        out: dict[str, Any] = {}
        for i, info in enumerate(infos):
            out = self._add_info(out, info, i)
        return out

    def _batch(self, observations: list[dict[str, NDArray[Any]]]) -> dict[str, NDArray[Any]]:
        """The scenes' observations stacked, as a fresh copy (no step's output aliases another's)."""
        if not self._flat_dict:
            return copy.deepcopy(concatenate(self.single_observation_space, observations, self._obs))
        out = {}
        for key, buffer in self._obs.items():  # a Dict of Boxes: row by row into the buffer, then one copy
            for i, obs in enumerate(observations):
                buffer[i] = obs[key]
            out[key] = buffer.copy()
        return out

    def render(self) -> tuple[NDArray[np.uint8], ...] | None:
        """One RGB frame per scene for ``render_mode="rgb_array"``; None otherwise."""
        if self.render_mode != "rgb_array":
            return None
        return tuple(env.render() for env in self.envs)

    def __enter__(self) -> ImpactVectorEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close_extras(self, **kwargs: Any) -> None:
        """Release every scene's PyBullet client."""
        for env in getattr(self, "envs", []):
            env.close()


class ImpactProtocolVectorEnv(ImpactVectorEnv):
    """:class:`ImpactVectorEnv` of ``ImpactGym/ImpactProtocol-v0`` (its ``vector_entry_point``).

    Args:
        num_envs: the number of scenes.
        render_mode: None or "rgb_array".
        **kwargs: :class:`envs.tasks.impact_protocol.ImpactProtocolEnv`'s keyword arguments.
    """

    def __init__(self, num_envs: int = 1, *, render_mode: str | None = None, **kwargs: Any) -> None:
        super().__init__("ImpactGym/ImpactProtocol-v0", num_envs, render_mode=render_mode, **kwargs)

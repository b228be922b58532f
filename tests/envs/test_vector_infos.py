"""The vector env's info batching against Gymnasium's ``VectorEnv._add_info``, key for key."""

from __future__ import annotations

import numpy as np
from gymnasium.utils.env_checker import data_equivalence

from envs.vector import ImpactVectorEnv


def _bare(num_envs: int) -> ImpactVectorEnv:
    """A vector env with no scenes: only what the info batching reads."""
    vec = object.__new__(ImpactVectorEnv)
    vec.num_envs = num_envs
    return vec


def _info(i: int) -> dict:
    return {
        "time_s": 0.001 * i,
        "material": ("wood", "foam", "none")[i],
        "contact_force_n": np.full(10, i, np.float32),
        "in_contact": bool(i % 2),
        "count": i,
        "level": np.float32(i) / 3,
        "iso_limit_n": 110.0 + i,
    }


def _same(fast: dict, slow: dict) -> None:
    assert list(fast) == list(slow)
    for key in slow:
        assert type(fast[key]) is type(slow[key]), key
        if isinstance(slow[key], np.ndarray):
            assert fast[key].dtype == slow[key].dtype and fast[key].shape == slow[key].shape, key
    assert data_equivalence(fast, slow, exact=True)


def test_infos_with_the_same_keys_batch_as_gymnasium_does():
    vec = _bare(3)
    infos = [_info(i) for i in range(3)]
    fast = vec._batch_infos(infos)
    _same(fast, vec._add_slowly(infos))
    assert fast["material"].dtype == object and fast["_material"].all()
    fast["contact_force_n"][0] = -1.0  # fresh arrays: the scenes' own are untouched
    assert infos[0]["contact_force_n"][0] == 0.0


def test_keys_that_differ_between_scenes_or_nest_go_the_slow_way():
    vec = _bare(3)
    infos = [_info(i) for i in range(3)]
    del infos[1]["iso_limit_n"]
    fast = vec._batch_infos(infos)
    _same(fast, vec._add_slowly(infos))
    assert fast["_iso_limit_n"].tolist() == [True, False, True]
    nested = [{**_info(i), "task": {"phase": i}} for i in range(3)]
    _same(vec._batch_infos(nested), vec._add_slowly(nested))
    assert vec._batch_infos(nested)["task"]["phase"].tolist() == [0, 1, 2]

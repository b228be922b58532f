"""Determinism: a seeded ImpactProtocol episode is bit-identical in this process and in two fresh ones.

The digest is ``scripts.check_determinism.episode_digest`` (a SHA-256 over every observation, the
true contact force, the peak force and the onset of every step). Fresh processes start with new
numba, PyBullet and numpy state, so anything that leaked between episodes or depended on the
process (hash seeds, dict order, thread counts, uninitialised memory) would show.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
from hypothesis import given, settings
from hypothesis import strategies as st

import envs  # noqa: F401 - registers the ids
from scripts.check_determinism import episode_digest

ROOT = Path(__file__).resolve().parents[2]
EPISODE_S = 0.4

_CHILD = """
import json, sys
import gymnasium as gym
import envs
from scripts.check_determinism import episode_digest
cases = json.loads(sys.argv[1])
with gym.make("ImpactGym/ImpactProtocol-v0", episode_s=float(sys.argv[2])) as env:
    print(json.dumps([episode_digest(env, seed, options)[0] for seed, options in cases]))
"""


def _in_subprocess(cases: list) -> list[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONHASHSEED="random")
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, json.dumps(cases), str(EPISODE_S)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


case = st.tuples(
    st.integers(0, 2**31 - 1),
    st.fixed_dictionaries(
        {
            "material": st.sampled_from(["none", "foam", "wood", "metal", "plastic", "hand"]),
            "location": st.sampled_from(["C2", "C3"]),
            "direction_deg": st.sampled_from([30.0, 60.0, 90.0]),
            "speed_mps": st.sampled_from([0.1, 0.25, 0.45]),
        }
    ),
)


@settings(max_examples=1)  # two fresh processes per example: about 10 s
@given(cases=st.lists(case, min_size=2, max_size=3))
def test_the_same_seed_gives_the_same_episode_in_every_process(cases):
    cases = [(seed, {**options, "location_offset_m": [0.0, 0.0, 0.0]}) for seed, options in cases]
    with gym.make("ImpactGym/ImpactProtocol-v0", episode_s=EPISODE_S) as env:
        here = [episode_digest(env, seed, options)[0] for seed, options in reversed(cases)][::-1]  # other order
    first, second = _in_subprocess(cases), _in_subprocess(cases)
    assert first == second == here
    distinct = {(seed, json.dumps(o, sort_keys=True)) for seed, o in cases}
    assert len(set(here)) == len(distinct)  # the digest tells episodes apart

"""Bit-identity check of ImpactProtocol episodes: one SHA-256 over what a few seeded episodes produce.

    python -m scripts.check_determinism [--json] [--structure JSON]

Runs seeded ``ImpactGym/ImpactProtocol-v0`` episodes (Panda) under the protocol controller: every
material family (none, foam, wood, metal, plastic, hand), both locations, and a 45 deg direction,
and hashes every observation (``imu_acc``, ``imu_gyro``, ``joint_pos``, ``joint_vel``,
``joint_torque``, ``ee_pos``, ``ee_vel``) with the info's ``contact_force_n``, ``peak_force_n`` and
``onset_time_s`` of every step, byte for byte. A speed-up that leaves the physics alone leaves the
hash unchanged; any floating-point difference anywhere changes it. ``--structure`` passes the envs'
``structure`` kwarg (``'{"gear_error": false, "link_side_readings": false}'``: the first version's
joint readings without the gears' kinematic error, whose hash is the README's ``7220f475...``).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import hashlib
import json
import struct
import sys
import time
from typing import Any

import gymnasium as gym
import numpy as np

import envs

__all__ = ["CASES", "OBS_KEYS", "episode_digest", "main"]

OBS_KEYS = ("imu_acc", "imu_gyro", "joint_pos", "joint_vel", "joint_torque", "ee_pos", "ee_vel")
# (seed, reset options): every material family, both locations, one oblique direction.
CASES: tuple[tuple[int, dict[str, Any]], ...] = (
    (1, {"material": "none", "location": "C2"}),
    (2, {"material": "foam", "location": "C2"}),
    (3, {"material": "wood", "location": "C3"}),
    (4, {"material": "metal", "location": "C2"}),
    (5, {"material": "plastic", "location": "C3", "direction_deg": 45.0}),
    (6, {"material": "hand", "location": "C2", "speed_mps": 0.2}),
)


def _update(h: Any, obs: dict[str, np.ndarray], info: dict[str, Any]) -> None:
    for key in OBS_KEYS:
        a = np.ascontiguousarray(obs[key])
        h.update(key.encode() + str(a.dtype).encode() + str(a.shape).encode())
        h.update(a.tobytes())
    h.update(np.ascontiguousarray(info["contact_force_n"]).tobytes())
    h.update(struct.pack("<dd", float(info["peak_force_n"]), float(info["onset_time_s"])))


def episode_digest(env: gym.Env, seed: int, options: dict[str, Any]) -> tuple[str, int]:
    """SHA-256 (hex) over one controlled episode's observations and infos, and its step count."""
    h = hashlib.sha256()
    obs, info = env.reset(seed=seed, options=options)
    ctrl = envs.ProtocolController(env)
    _update(h, obs, info)
    steps = 0
    truncated = terminated = False
    while not (truncated or terminated):
        obs, _, terminated, truncated, info = env.step(ctrl.act(obs, info))
        _update(h, obs, info)
        steps += 1
    return h.hexdigest(), steps


def main(argv: list[str] | None = None) -> int:
    """Run the cases and print the combined hash (and each episode's with ``--json``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print a JSON object")
    parser.add_argument(
        "--structure", type=json.loads, default=None, help="the envs' structure kwarg as JSON (default: none)"
    )
    args = parser.parse_args(argv)
    total = hashlib.sha256()
    episodes = []
    start = time.perf_counter()
    try:
        env = gym.make("ImpactGym/ImpactProtocol-v0", robot="panda", structure=args.structure)
    except ValueError as err:
        print(f"check_determinism: {err}", file=sys.stderr)
        return 2
    with env:
        for seed, options in CASES:
            digest, steps = episode_digest(env, seed, options)
            total.update(bytes.fromhex(digest))
            episodes.append({"seed": seed, "options": options, "steps": steps, "sha256": digest})
    result = {"sha256": total.hexdigest(), "episodes": episodes, "wall_s": time.perf_counter() - start}
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        for e in episodes:
            print(f"{e['sha256'][:16]}  seed {e['seed']}  {e['options']}  ({e['steps']} steps)")
        print(result["sha256"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""What the demo's detector stack starts when the tool meets the packaging insert at a given velocity.

    python -m scripts.probe_approach [--approach VX,VZ ...] [--seeds 6] [--scene packaging] [--json]

Each ``--approach VX,VZ`` (m/s; default ``0,0.2``, ``0,0.35``, ``0.15,0.2`` and ``0.25,0.25``) is
run over ``--seeds`` seeded episodes of ``ImpactGym/PackItem-v0`` under the learning stack's
detector and ``ReactionWrapper`` (``reaction.learning.make_agent_env``, 1 ms control step): from
its start at rest the tool is commanded at the constant velocity ``(VX, 0, -VZ)`` (no acceleration
limit) until a reaction strategy starts or ``--max-s`` has passed. Per approach: the count of
``(first strategy, material)`` pairs (``none`` where nothing started), the speed, the angle of the
approach to the horizontal, and for the packaging scene the fraction that started the strategy
the insert calls for (a Retry). This is how ``docs/training.md`` measured that an oblique
approach onto the foam insert is read as a lid; it drives the env directly, so it needs no policy.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import Counter
from typing import Any

import numpy as np

from envs.contract import MAX_LINEAR_SPEED_MPS, REACTION_KEY
from envs.tasks.pack_item import SCENES
from reaction.learning import LearningSetup, make_agent_env

__all__ = ["main", "probe"]

DEFAULT_APPROACHES = ((0.0, 0.2), (0.0, 0.35), (0.15, 0.2), (0.25, 0.25))
# The strategy each scene's obstacle calls for (reaction.policy's mapping of its material class).
EXPECTED = {"packaging": "retry", "closed_box": "open_lid", "human": "retract"}


def probe(vx_mps: float, vz_mps: float, *, seeds: int, scene: str = "packaging", max_s: float = 2.0) -> dict[str, Any]:
    """The first strategy per seeded episode for the approach ``(vx, 0, -vz)``, m/s; a JSON-simple dict."""
    speed = math.hypot(vx_mps, vz_mps)
    if not 0.0 < speed <= MAX_LINEAR_SPEED_MPS:
        raise ValueError(f"approach speed must be in (0, {MAX_LINEAR_SPEED_MPS}] m/s, got {speed:g} m/s")
    if vz_mps <= 0.0:
        raise ValueError(f"the approach must descend (VZ > 0), got VZ={vz_mps:g} m/s")
    twist = np.zeros(6, np.float32)
    twist[0], twist[2] = vx_mps / MAX_LINEAR_SPEED_MPS, -vz_mps / MAX_LINEAR_SPEED_MPS
    firsts: Counter[str] = Counter()
    with make_agent_env(LearningSetup(), scene) as env:
        steps = round(max_s / LearningSetup().control_dt_s)
        for seed in range(seeds):
            _, info = env.reset(seed=seed)
            first = "none"
            for _ in range(steps):
                _, _, terminated, truncated, info = env.step(twist)
                report = info.get(REACTION_KEY)
                if report is not None and report["strategy"] is not None:
                    first = str(report["strategy"])
                    break
                if terminated or truncated:
                    break
            firsts[f"{first}/{info['material']}"] += 1
    row: dict[str, Any] = {
        "vx_mps": vx_mps,
        "vz_mps": vz_mps,
        "speed_mps": speed,
        "angle_deg": math.degrees(math.atan2(vz_mps, abs(vx_mps))),
        "episodes": seeds,
        "first_strategy": dict(sorted(firsts.items())),
    }
    if scene in EXPECTED:
        hits = sum(n for key, n in firsts.items() if key.split("/")[0] == EXPECTED[scene])
        row[f"{EXPECTED[scene]}_rate"] = hits / seeds
    return row


def _approach(text: str) -> tuple[float, float]:
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"--approach must be VX,VZ in m/s, got {text!r}")
    try:
        return float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"--approach must be VX,VZ in m/s, got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="probe_approach", description=__doc__.splitlines()[0])
    parser.add_argument("--approach", type=_approach, action="append", help="VX,VZ in m/s (repeatable)")
    parser.add_argument("--seeds", type=int, default=6, help="episodes per approach (seeds 0..N-1)")
    parser.add_argument("--scene", default="packaging", choices=SCENES)
    parser.add_argument("--max-s", type=float, default=2.0, help="per episode, s")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds must be at least 1, got {args.seeds}")
    if not args.max_s > 0.0:
        parser.error(f"--max-s must be positive, got {args.max_s}")
    t0 = time.perf_counter()
    try:
        rows = [
            probe(vx, vz, seeds=args.seeds, scene=args.scene, max_s=args.max_s)
            for vx, vz in (args.approach or DEFAULT_APPROACHES)
        ]
    except ValueError as exc:
        parser.error(str(exc))
    out = {"scene": args.scene, "approaches": rows, "wall_s": time.perf_counter() - t0}
    if args.json:
        print(json.dumps(out))
    else:
        for r in rows:
            print(f"({r['vx_mps']:.2f}, -{r['vz_mps']:.2f}) m/s, {r['angle_deg']:.0f} deg: {r['first_strategy']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

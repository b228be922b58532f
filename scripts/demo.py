"""The main job, until the reaction demo exists: one scripted impact per material, measured.

Runs ImpactGym/ImpactProtocol-v0 under the protocol controller (Panda, C2, 90 deg, 0.25 m/s by
default) once per material and prints the onset, the first impact's peak force and duration, the
episode's peak force and the dominant frequency of the flange IMU.

    python -m scripts.demo [--robot panda] [--speed 0.25] [--json]
"""

from __future__ import annotations

import os

# One BLAS thread: the env's linear algebra is tiny, and threads only contend (set before numpy loads).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import math
import sys

import gymnasium as gym

from envs.materials import MATERIAL_NAMES, check_material
from envs.scenario import ImpactScenario
from scripts.impact_report import measure_impact

__all__ = ["main"]


def _fmt(x: float, spec: str) -> str:
    return format(x, spec) if math.isfinite(x) else "-"


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="panda", choices=["panda", "iiwa"])
    parser.add_argument("--location", default="C2", choices=["C2", "C3"])
    parser.add_argument("--direction", type=float, default=90.0, help="angle to the surface, deg (30-90)")
    parser.add_argument("--speed", type=float, default=0.25, help="path speed, m/s (0.05-0.45)")
    parser.add_argument("--materials", default=",".join(MATERIAL_NAMES), help="comma-separated materials")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args = parser.parse_args(argv)
    materials = [m for m in args.materials.split(",") if m]
    try:
        if not materials:
            raise ValueError(f"--materials names no material; allowed: {', '.join(MATERIAL_NAMES)}")
        for material in materials:
            check_material(material)
        ImpactScenario(robot=args.robot, location=args.location, direction_deg=args.direction, speed_mps=args.speed)
    except ValueError as e:
        parser.error(str(e))
    rows = []
    with gym.make(
        "ImpactGym/ImpactProtocol-v0",
        robot=args.robot,
        material=materials[0],
        location=args.location,
        direction_deg=args.direction,
        speed_mps=args.speed,
    ) as env:
        for i, material in enumerate(materials):
            rows.append(measure_impact(env, seed=args.seed + i, options={"material": material}))
    if args.json:
        print(
            json.dumps(
                {
                    "robot": args.robot,
                    "location": args.location,
                    "direction_deg": args.direction,
                    "speed_mps": args.speed,
                    "impacts": [r.to_dict() for r in rows],
                },
                indent=2,
            )
        )
        return 0
    print(f"{args.robot} at {args.location}, {args.direction:g} deg, {args.speed:g} m/s; one impact per material")
    header = (
        f"{'material':<10} {'onset s':>8} {'peak N':>9} {'contact ms':>11} {'episode peak N':>15} "
        f"{'dominant Hz':>12} {'real-time x':>12}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        print(
            f"{r.material:<10} {_fmt(r.onset_s, '8.4f')} {r.peak_force_n:9.1f} {r.contact_duration_s * 1e3:11.2f} "
            f"{r.episode_peak_force_n:15.1f} {_fmt(r.dominant_freq_hz, '12.1f')} {r.real_time_factor:12.1f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Crash test of dataset runs: SIGKILL a run at random moments, resume it, compare with an uninterrupted run.

    python -m scripts.crash_test [--kills 20] [--workers 2] [--seed 0] [--workdir DIR] [--json]

The grid (``--materials``, ``--speeds``, ``--repetitions``, ``--episode-s``; by default 2 materials
x 2 speeds x 5 repetitions plus 2 collision-free runs, 1 s episodes: 22 experiments at C2, 90 deg)
is made once uninterrupted, then in rounds from no file, each killed at random moments and resumed
until a run finishes, until ``--kills`` SIGKILLs have hit working runs (``envs.datasets.crash``).
Prints whether every round's file holds every experiment exactly once, readable and bit-identical
to the uninterrupted run, with no part or temporary files left; exits 1 if not.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from envs.datasets.crash import crash_test
from envs.datasets.grid import GridSpec

__all__ = ["main"]


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(x) for x in text.split(","))


def main(argv: list[str] | None = None) -> int:
    """Run the crash test; print its report (a JSON object with ``--json``). Exit 1 if the file is not right."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=20, help="SIGKILLs to send (default 20)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes per run (default 2)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill moments")
    parser.add_argument("--materials", default="foam,metal", help="comma-separated materials (default foam,metal)")
    parser.add_argument("--speeds", default="0.1,0.2", help="comma-separated speeds, m/s (default 0.1,0.2)")
    parser.add_argument("--repetitions", type=int, default=5, help="runs per scenario (default 5)")
    parser.add_argument("--no-collision-repetitions", type=int, default=1, help="collision-free runs per speed")
    parser.add_argument("--episode-s", type=float, default=1.0, help="episode length, s (default 1)")
    parser.add_argument("--workdir", type=Path, default=None, help="where the files go (default: a temporary dir)")
    parser.add_argument("--json", action="store_true", help="print a JSON object")
    args = parser.parse_args(argv)
    try:
        grid = GridSpec(
            materials=tuple(args.materials.split(",")),
            locations=("C2",),
            directions_deg=(90.0,),
            speeds_mps=_floats(args.speeds),
            repetitions=args.repetitions,
            no_collision_repetitions=args.no_collision_repetitions,
            episode_s=args.episode_s,
        )
    except ValueError as exc:
        parser.error(str(exc))
    with tempfile.TemporaryDirectory(prefix="crash_test_") as tmp:
        workdir = args.workdir or Path(tmp)
        try:
            report = crash_test(grid, workdir, kills=args.kills, workers=args.workers, seed=args.seed)
        except ValueError as exc:
            parser.error(str(exc))
    if args.json:
        json.dump(report.to_dict(), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        for key, value in report.to_dict().items():
            print(f"{key}: {value}")
    return 0 if report.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())

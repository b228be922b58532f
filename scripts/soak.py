"""Soak: many env steps with random scenario resets and a detector on, then make/close cycles.

    python -m scripts.soak [--steps N] [--cycles M] [--seed S] [--json]

Steps ``ImpactGym/ImpactProtocol-v0`` behind ``detection.DetectionWrapper`` (``detection.default_detector``
where it exists, else the shipped ``SpectrumDetector``) under the protocol controller, with a random
scenario at every reset, and reads the resident memory after the warm-up (10 % of the steps) and at
the end; then makes, resets, steps and closes the env ``M`` times (default 1000 per 10^6 steps) and
counts the PyBullet clients connected before and after (``detection.soak``). The default is 10^6
steps and 1000 cycles.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402 - after the thread settings above
import json  # noqa: E402
import sys  # noqa: E402

from detection.soak import SoakSettings, soak  # noqa: E402

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Run the soak; print its figures (a JSON object with ``--json``). Exit 1 if clients leaked."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000, help="env steps (default 10^6)")
    parser.add_argument("--cycles", type=int, default=None, help="make/close cycles (default 1000 per 10^6 steps)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the scenario draws")
    parser.add_argument("--json", action="store_true", help="print a JSON object")
    args = parser.parse_args(argv)
    try:
        settings = SoakSettings(steps=args.steps, cycles=args.cycles, seed=args.seed)
    except ValueError as exc:
        parser.error(str(exc))
    progress = None if args.json else (lambda k: print(f"{k} steps", file=sys.stderr, flush=True))
    report = soak(settings, progress=progress)
    if args.json:
        json.dump(report.to_dict(), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        for key, value in report.to_dict().items():
            print(f"{key}: {value}")
    return 1 if report.clients_leaked else 0


if __name__ == "__main__":
    raise SystemExit(main())

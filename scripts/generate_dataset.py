"""``impactgym-dataset``: run ImpactProtocol-v0 over a grid of scenarios and store every experiment.

The default grid is Table I of the IMU paper (Sec. III-A): 8 materials, locations C2 and C3,
directions 90, 75, 60, 45 and 30 deg, speeds 0.10-0.25 m/s except 0.25 m/s for wood and metal,
20 repetitions: 6000 impacts; collision-free protocol runs (material "none") are added for the
"no collision" class. Flags or a TOML file (``--config``) give smaller grids.

A command line over :mod:`envs.datasets` (grid, runner, backends, format): each experiment runs in
a worker process (its own PyBullet client) under the :class:`envs.ProtocolController`; the parent
alone writes the HDF5 file (format: :mod:`envs.datasets.format`), one experiment at a time and
atomically. Seeds are a hash of the scenario and the repetition, so the data do not depend on the
number of workers or their scheduling. A run stopped in any way (Ctrl-C, SIGTERM, SIGKILL)
resumes on the next call with the same arguments: each finished experiment is committed to a
part file in ``OUT.parts/`` first, a file damaged by the stop is rebuilt from them, and the
finished file replaces the working copy atomically (``docs/datasets_crash_safety.md``).

Examples::

    impactgym-dataset --out impacts.h5                      # Table I, all cores
    impactgym-dataset --materials foam,metal --locations C2 --directions 90,45 \\
        --speeds 0.1,0.2 --repetitions 2 --workers 2 --out small.h5 --json
    impactgym-dataset --config scripts/configs/table1.toml
    impactgym-dataset --backend ray --ray-address auto --out impacts.h5   # on a Ray cluster
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
from collections.abc import Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any

from envs.datasets import BACKENDS, DatasetError, GridSpec, RunOptions, generate

__all__ = ["load_config", "main", "settings_from_args"]

_GRID_KEYS = tuple(f.name for f in fields(GridSpec))
_RUN_KEYS = ("out", "workers", "backend", "ray_address")


def load_config(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Settings from a TOML file: keys of :class:`GridSpec` and ``out``, ``workers``, ``backend``, ``ray_address``.

    ``speed_limits_mps`` is a table (``{ wood = 0.2, metal = 0.2 }``).

    Raises:
        ValueError: the file is not TOML or has an unknown key (the message lists the allowed ones).
    """
    try:
        import tomllib
    except ImportError:  # Python 3.10
        raise ValueError("--config needs Python 3.11 or later (tomllib)") from None
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path} is not valid TOML: {e}") from None
    except OSError as e:
        raise ValueError(f"cannot read config {path}: {e}") from None
    unknown = sorted(set(data) - set(_GRID_KEYS) - set(_RUN_KEYS))
    if unknown:
        raise ValueError(f"{path}: unknown settings {unknown}; allowed: {', '.join(_GRID_KEYS + _RUN_KEYS)}")
    return data


def _split(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


def _floats(text: str) -> list[float]:
    try:
        return [float(s) for s in _split(text)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _limits(text: str) -> dict[str, float]:
    if text.strip().lower() in ("", "none"):
        return {}
    out = {}
    for item in _split(text):
        material, sep, value = item.partition("=")
        try:
            out[material.strip()] = float(value)
        except ValueError:
            sep = ""
        if not sep:
            raise argparse.ArgumentTypeError(f"expected MATERIAL=SPEED pairs like wood=0.2,metal=0.2, got {item!r}")
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="impactgym-dataset",
        description="Run ImpactProtocol-v0 over a grid of scenarios and store every experiment in one HDF5 file. "
        "Defaults: Table I of the IMU paper (6000 impacts) plus collision-free runs. "
        "Rerun the same command to resume an interrupted run.",
    )
    g = p.add_argument_group("grid (defaults: IMU paper Table I)")
    g.add_argument("--config", type=Path, help="TOML file with any of the settings below (flags override it)")
    g.add_argument("--robot", help="panda or iiwa (default panda)")
    g.add_argument("--materials", type=_split, help="comma-separated, e.g. foam,metal (default: the 8 of Table I)")
    g.add_argument("--locations", type=_split, help="comma-separated, C2 and/or C3 (default both)")
    g.add_argument("--directions", type=_floats, dest="directions_deg", help="deg, e.g. 90,45 (default 90,75,60,45,30)")
    g.add_argument("--speeds", type=_floats, dest="speeds_mps", help="m/s, e.g. 0.1,0.2 (default 0.1,0.15,0.2,0.25)")
    g.add_argument(
        "--speed-limits",
        type=_limits,
        dest="speed_limits_mps",
        help="fastest speed per material, e.g. wood=0.2,metal=0.2 (the default); 'none' for no limits",
    )
    g.add_argument("--repetitions", type=int, help="runs per scenario, differing by seed (default 20)")
    g.add_argument(
        "--no-collision-repetitions",
        type=int,
        help="collision-free runs per location, direction and speed (default 2)",
    )
    g.add_argument("--episode-s", type=float, help="episode length in s (default: the env's, at least 3 s)")
    g.add_argument("--seed", type=int, help="dataset seed every run's seed is hashed from (default 0)")
    r = p.add_argument_group("run")
    r.add_argument("--out", type=Path, help="HDF5 file (default impact_dataset.h5)")
    r.add_argument("--workers", type=int, help="parallel simulations (default: all cores)")
    r.add_argument("--backend", choices=BACKENDS, help="worker processes (default) or Ray tasks")
    r.add_argument("--ray-address", help="ray.init address (default: start a local instance; 'auto': a running one)")
    r.add_argument("--json", action="store_true", help="print one JSON object summarising the call")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--verbose", action="store_true", help="one line per written experiment on stderr")
    return p


def settings_from_args(argv: Sequence[str]) -> tuple[GridSpec, RunOptions]:
    """The grid and run options that ``impactgym-dataset ARGV`` would use (``--config`` read, flags over it).

    Raises:
        ValueError: a bad setting (the message names the allowed values).
    """
    return _settings_from(_parser().parse_args(list(argv)))


def _settings_from(args: argparse.Namespace) -> tuple[GridSpec, RunOptions]:
    values = load_config(args.config) if args.config is not None else {}
    for key in _GRID_KEYS + _RUN_KEYS:
        if getattr(args, key, None) is not None:
            values[key] = getattr(args, key)
    grid = GridSpec(**{k: values[k] for k in _GRID_KEYS if k in values})
    run = RunOptions(
        **{k: values[k] for k in _RUN_KEYS if k in values},
        progress=not args.no_progress,
        verbose=args.verbose,
    )
    return grid, run


def _interrupt(signum: int, frame: Any) -> None:
    """SIGTERM stops a run like Ctrl-C: the file is closed cleanly and the run can resume."""
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """The ``impactgym-dataset`` command; returns the exit status.

    0: the dataset is complete; 1: it is not (a failed experiment, lost workers, a file that is not
    this grid's dataset); 2: bad settings; 130: interrupted (rerun to resume).
    """
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        grid, run = _settings_from(args)
    except (TypeError, ValueError) as e:
        parser.print_usage(sys.stderr)
        print(f"impactgym-dataset: error: {e}", file=sys.stderr)
        return 2
    previous = signal.getsignal(signal.SIGTERM)
    with contextlib.suppress(ValueError):  # not the main thread: leave SIGTERM alone
        signal.signal(signal.SIGTERM, _interrupt)
    try:
        summary = generate(grid, run)
    except (DatasetError, OSError) as e:  # OSError: the disk is full, the folder is read-only...
        print(f"impactgym-dataset: error: {e}", file=sys.stderr)
        if args.json:
            print(json.dumps({"out": str(run.out), "error": str(e)}))
        return 1
    finally:
        with contextlib.suppress(ValueError, TypeError):
            signal.signal(signal.SIGTERM, previous)
    if args.json:
        print(json.dumps(summary.to_dict()))
    else:
        print(
            f"{summary.out}: wrote {summary.written}, skipped {summary.skipped} of {summary.experiments} experiments "
            f"in {summary.seconds:.1f} s ({summary.bytes / 1e6:.1f} MB, "
            f"{summary.dataset_bytes_per_impact / 1e6:.2f} MB per experiment)"
        )
    if summary.interrupted:
        print(f"impactgym-dataset: interrupted; run the same command again to resume {summary.out}", file=sys.stderr)
        return 130
    if summary.error:
        print(f"impactgym-dataset: error: {summary.error}; run the same command again to resume", file=sys.stderr)
    if summary.failed:
        print(f"impactgym-dataset: {len(summary.failed)} experiments failed; rerun to retry them", file=sys.stderr)
    return 0 if summary.complete else 1


if __name__ == "__main__":
    sys.exit(main())

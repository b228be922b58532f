"""Evaluate detection + reaction on random PackItem episodes: success, strategy choice, human safety.

    python -m scripts.evaluate_reaction [--episodes 100] [--seed 0] [--workers N] [--scenes ...]
                                        [--model PATH] [--json]

Each episode draws its scene uniformly from ``--scenes`` (default all four) and its own seed from
``--seed``; the env draws the rest (insert or lid material, body region, positioning error,
specimen, noise) from that seed, and the JSON's ``failures`` list each failed episode's reset
options, which replay it. The stack is :func:`detection.default_detector` (the shipped fused
classifier on the momentum observer's contact events; ``--model`` another fused model file,
``spectrum`` the IMU paper's shipped model on the same events, ``oracle`` a ground-truth stand-in;
``reaction.episode.load_detector``), under the default
:class:`reaction.ReactionPolicy`, driven by :class:`envs.agents.PlacingPolicy` until
the env terminates or truncates (episode lengths per scene: ``reaction.episode.EPISODE_S``).

Figures (``--json`` prints them as one object; computed by :mod:`reaction.evaluation`):

* ``success_rate``: placed, over the episodes whose scene makes it possible (packaging, closed_box, free);
* ``correct_strategy_rate``: the first strategy started is the scene's expected one (packaging:
  retry, closed_box: open_lid, human: retract or stop, free: none), over all episodes;
* ``human_contacts`` (human episodes with a contact) and ``human_contacts_below_iso_transient_limit``
  (those whose peak force on the body stayed below the ISO/TS 15066 transient limit of the region);
* ``median_stop_time_ms``: human scenes, contact onset until the tool is at rest (|ee_vel| < 5 mm/s)
  and stays so to the episode's end;
* ``scenes``: per scene, episodes, successes, counts of the first strategy, of the sequence of
  strategies started (a preemption shows as "open_lid > retract"), of the first detected class (also
  per obstacle material), of first detections before any contact, and of outcomes; the median
  detection delay (onset to first detection) and reaction latency (onset to the first strategy's
  start), both in ms; the largest peak force;
* ``targets``: correct strategy >= 0.95, every human contact below its limit, success >= 0.90, each
  with ``pass`` (None where no episode could judge it); ``all_targets_pass``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from typing import Any

from detection import ModelError
from envs.tasks.pack_item import SCENES
from reaction.episode import EPISODE_S, check_scenes, load_detector
from reaction.evaluation import draw_episodes, run_episodes, summarize

__all__ = ["main"]


# ------------------------------------------------------------------------------------ output
def _fmt(x: float | None, spec: str) -> str:
    """``x`` formatted, or "-" padded to the spec's width."""
    return format("-", ">" + spec.split(".")[0]) if x is None else format(x, spec)


def _counts(d: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in d.items())


def _print_table(out: dict[str, Any], write: Callable[[str], Any] = print) -> None:
    write(
        f"{out['episodes']} PackItem episodes (seed {out['seed']}, model {out['model']}, {out['workers']} workers, "
        f"{out['wall_s']:.0f} s)"
    )
    header = (
        f"{'scene':<11} {'eps':>4} {'placed':>7} {'correct':>8} {'early':>6} {'detect ms':>10} {'react ms':>9} "
        f"{'max peak N':>11}  first strategy / first detection / outcomes"
    )
    write(header)
    write("-" * len(header))
    for scene, s in out["scenes"].items():
        placed = f"{s['successes']}/{s['episodes']}" if scene != "human" else "-"
        correct = f"{s['correct_strategy']}/{s['episodes']}"
        write(
            f"{scene:<11} {s['episodes']:>4} {placed:>7} {correct:>8} {s['detections_before_contact']:>6} "
            f"{_fmt(s['median_detection_delay_ms'], '10.1f')} {_fmt(s['median_reaction_latency_ms'], '9.1f')} "
            f"{s['max_peak_force_n']:11.1f}  {_counts(s['strategy_counts'])} / {_counts(s['detection_labels'])} / "
            f"{_counts(s['outcomes'])}"
        )
    write("early: first detection before any contact; detect / react ms: medians from the contact onset")
    write(f"median stop time (human, onset to at rest): {_fmt(out['median_stop_time_ms'], '.1f')} ms")
    for name, t in out["targets"].items():
        verdict = {True: "PASS", False: "FAIL", None: "n/a"}[t["pass"]]
        goal = f">= {t['min']:.2f}" if "min" in t else f"all {t['required']}"
        value = t["value"] if isinstance(t["value"], int) else _fmt(t["value"], ".3f")
        write(f"{verdict:<5} {name}: {value} (target {goal})")
    if out["errors"]:
        write(f"{out['errors']} episodes ended in a reaction error (see --json 'failures')")


# ------------------------------------------------------------------------------------ main
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="evaluate_reaction", description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=100, help="random episodes (default 100)")
    p.add_argument("--seed", type=int, default=0, help="draws the episodes (default 0)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes (default: one per core)")
    p.add_argument("--scenes", default=",".join(SCENES), help=f"scenes to draw from (default {','.join(SCENES)})")
    p.add_argument(
        "--model",
        default=None,
        help='fused model file (default: the shipped one); "spectrum": the IMU paper\'s model on contact events; '
        '"oracle": a ground-truth stand-in (diagnosis)',
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (0: evaluated, whatever the targets; 2: bad options)."""
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        scenes = check_scenes(args.scenes)
    except ValueError as e:
        parser.error(str(e))
    if args.episodes < 1:
        parser.error(f"--episodes must be at least 1, got {args.episodes}")
    if args.workers < 1:
        parser.error(f"--workers must be at least 1, got {args.workers}")
    if args.seed < 0:
        parser.error(f"--seed must be non-negative, got {args.seed}")
    try:
        detector = load_detector(args.model)  # fail here, once, not in each worker
    except ModelError as e:
        parser.error(f"{e} (pass --model PATH)" if args.model is None else str(e))
    tasks = draw_episodes(args.episodes, args.seed, scenes)
    t0 = time.perf_counter()
    results = run_episodes(tasks, model=args.model, workers=args.workers, detector=detector)
    out = {
        "seed": args.seed,
        "model": args.model or "pretrained",
        "workers": min(args.workers, len(tasks)),
        "scenes_drawn": list(scenes),
        "episode_s": {s: EPISODE_S[s] for s in scenes},
        "wall_s": time.perf_counter() - t0,
        **summarize(results),
    }
    if args.json:
        print(json.dumps(out))
    else:
        _print_table(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Scoring detection + reaction over many PackItem episodes: success, strategy choice, human safety.

:func:`draw_episodes` draws (scene, seed) pairs, :func:`run_episodes` runs them (in this process or
in spawned workers, each with its own detector and envs) through :func:`reaction.episode.run_episode`,
and :func:`summarize` turns the :class:`reaction.episode.EpisodeResult` s into the figures that
``scripts.evaluate_reaction`` prints:

* ``success_rate``: placed, over the episodes whose scene makes it possible (packaging, closed_box, free);
* ``correct_strategy_rate``: the first strategy started is the scene's expected one
  (:data:`EXPECTED_STRATEGIES`), over all episodes;
* ``human_contacts`` (human episodes with a contact) and ``human_contacts_below_iso_transient_limit``
  (those whose peak force on the body stayed below the ISO/TS 15066 transient limit of the region);
* ``median_stop_time_ms``: human scenes, contact onset until the tool is at rest and stays so;
* ``scenes``: per scene, counts of first strategies, strategy sequences, first detections (also per
  obstacle material), early detections and outcomes; median detection delay and reaction latency
  (ms); the largest peak force;
* ``targets`` (:data:`TARGETS`, and every human contact below its limit), each with ``pass`` (None
  where no episode could judge it); ``all_targets_pass``; ``failures``: each failed episode's reset
  options (they replay it) and what went wrong.
"""

from __future__ import annotations

import atexit
import contextlib
import multiprocessing
import os
import signal
import statistics
import sys
from collections import Counter
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from detection import SpectrumDetector
from envs.tasks.pack_item import SCENES
from reaction.episode import EpisodeResult, load_detector, make_env, run_episode

__all__ = ["EXPECTED_STRATEGIES", "TARGETS", "draw_episodes", "run_episodes", "summarize"]

EXPECTED_STRATEGIES: dict[str, tuple[str | None, ...]] = {
    "packaging": ("retry",),
    "closed_box": ("open_lid",),
    "human": ("retract", "stop"),
    "free": (None,),
}
TARGETS = {"correct_strategy_rate": 0.95, "success_rate": 0.90}  # and every human contact below its limit
_NONE = "none"  # the count key of "no strategy started" / "nothing detected"


def draw_episodes(episodes: int, seed: int, scenes: Sequence[str]) -> list[tuple[str, int]]:
    """(scene, episode seed) for each episode, drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    return [(scenes[int(rng.integers(len(scenes)))], int(rng.integers(2**31))) for _ in range(episodes)]


class _Runner:
    """One detector and one env per scene (made on first use), in this process."""

    def __init__(self, detector: SpectrumDetector) -> None:
        self.detector = detector
        self.envs: dict[str, Any] = {}

    def __call__(self, task: tuple[str, int]) -> EpisodeResult:
        scene, seed = task
        env = self.envs.get(scene)
        if env is None:
            env = self.envs[scene] = make_env(scene, self.detector)
        return run_episode(env, seed=seed)[0]

    def close(self) -> None:
        for env in self.envs.values():
            env.close()
        self.envs.clear()


_WORKER: _Runner | None = None


def _worker_init(model: str | None) -> None:
    """Worker side: leave Ctrl-C to the parent, keep stdout for the parent's JSON, load the detector."""
    global _WORKER
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with contextlib.suppress(OSError, ValueError):
        sys.stdout.flush()
        os.dup2(2, 1)
    _WORKER = _Runner(load_detector(model))
    atexit.register(_WORKER.close)


def _worker_run(task: tuple[str, int]) -> EpisodeResult:
    assert _WORKER is not None, "the pool's initializer did not run"
    return _WORKER(task)


def run_episodes(
    tasks: Sequence[tuple[str, int]], *, model: str | None, workers: int, detector: SpectrumDetector | None = None
) -> list[EpisodeResult]:
    """Run ``tasks`` ((scene, seed) pairs) in order, in this process or in ``workers`` spawned processes.

    Args:
        tasks: (scene, episode seed) pairs (:func:`draw_episodes`).
        model: the model file (None: the shipped model); each worker loads it.
        workers: processes; 1 runs here.
        detector: the detector to use here (None: loaded from ``model``); workers load their own.
    """
    if workers <= 1 or len(tasks) <= 1:
        runner = _Runner(detector or load_detector(model))
        try:
            return [runner(task) for task in tasks]
        finally:
            runner.close()
    threads = {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    for k in threads:
        os.environ[k] = "1"  # the spawned workers inherit one BLAS thread each
    try:
        context = multiprocessing.get_context("spawn")  # never fork a PyBullet client
        with ProcessPoolExecutor(
            max_workers=min(workers, len(tasks)), mp_context=context, initializer=_worker_init, initargs=(model,)
        ) as pool:
            return list(pool.map(_worker_run, tasks))
    finally:
        for k, v in threads.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _median_ms(values: Iterable[float | None]) -> float | None:
    xs = [v for v in values if v is not None]
    return 1e3 * statistics.median(xs) if xs else None


def _rate(hits: int, total: int) -> float | None:
    return hits / total if total else None


def _correct(r: EpisodeResult) -> bool:
    return r.first_strategy in EXPECTED_STRATEGIES[r.scene]


def _below_limit(r: EpisodeResult) -> bool:
    return r.iso_limit_n is not None and r.body_peak_force_n < r.iso_limit_n


def _human_contact(r: EpisodeResult) -> bool:
    return r.scene == "human" and r.onset_s is not None


def _failed(r: EpisodeResult) -> bool:
    unsafe = _human_contact(r) and not _below_limit(r)
    return not _correct(r) or (r.success_possible and not r.success) or unsafe or r.error is not None


def _scene_summary(rs: Sequence[EpisodeResult]) -> dict[str, Any]:
    possible = [r for r in rs if r.success_possible]
    onset_to_detection = [
        None if r.onset_s is None or r.first_detection_s is None else r.first_detection_s - r.onset_s for r in rs
    ]
    return {
        "episodes": len(rs),
        "successes": sum(r.success for r in possible),
        "success_rate": _rate(sum(r.success for r in possible), len(possible)),
        "correct_strategy": sum(_correct(r) for r in rs),
        "correct_strategy_rate": _rate(sum(_correct(r) for r in rs), len(rs)),
        "expected_strategy": [_NONE if s is None else s for s in EXPECTED_STRATEGIES[rs[0].scene]],
        "strategy_counts": dict(Counter(r.first_strategy or _NONE for r in rs).most_common()),
        "strategy_sequences": dict(Counter(" > ".join(r.strategies) or _NONE for r in rs).most_common()),
        "detection_labels": dict(Counter(r.first_detection or _NONE for r in rs).most_common()),
        "detection_labels_by_material": {
            m: dict(Counter(r.first_detection or _NONE for r in rs if r.material == m).most_common())
            for m in dict.fromkeys(r.material for r in rs)
        },
        "detections_before_contact": sum(
            r.first_detection_s is not None and (r.onset_s is None or r.first_detection_s < r.onset_s) for r in rs
        ),
        "materials": dict(Counter(r.material for r in rs).most_common()),
        "outcomes": dict(Counter(r.outcome for r in rs).most_common()),
        "median_detection_delay_ms": _median_ms(onset_to_detection),
        "median_reaction_latency_ms": _median_ms(r.reaction_latency_s for r in rs),
        "max_peak_force_n": max(r.peak_force_n for r in rs),
        "median_end_s": statistics.median(r.end_s for r in rs),
        "max_end_s": max(r.end_s for r in rs),
    }


def _failure(r: EpisodeResult) -> dict[str, Any]:
    keys = (
        "scene",
        "material",
        "first_detection",
        "first_detection_confidence",
        "detection_labels",
        "first_strategy",
        "strategies",
        "final_state",
        "tries",
        "outcome",
        "error",
        "peak_force_n",
        "iso_limit_n",
        "end_s",
    )
    d = r.to_dict()
    return {"episode": r.episode, **{k: d[k] for k in keys}}


def summarize(results: Sequence[EpisodeResult]) -> dict[str, Any]:
    """The figures of the module docstring for a list of episode results."""
    possible = [r for r in results if r.success_possible]
    human = [r for r in results if _human_contact(r)]
    below = sum(_below_limit(r) for r in human)
    success_rate = _rate(sum(r.success for r in possible), len(possible))
    correct_rate = _rate(sum(_correct(r) for r in results), len(results))

    def at_least(value: float | None, target: float) -> bool | None:
        return None if value is None else value >= target

    targets = {
        "correct_strategy_rate": {
            "min": TARGETS["correct_strategy_rate"],
            "value": correct_rate,
            "pass": at_least(correct_rate, TARGETS["correct_strategy_rate"]),
        },
        "human_contacts_below_iso_transient_limit": {
            "required": len(human),
            "value": below,
            "pass": (below == len(human)) if human else None,
        },
        "success_rate": {
            "min": TARGETS["success_rate"],
            "value": success_rate,
            "pass": at_least(success_rate, TARGETS["success_rate"]),
        },
    }
    by_scene = {s: [r for r in results if r.scene == s] for s in SCENES}
    return {
        "episodes": len(results),
        "success_rate": success_rate,
        "success_episodes": len(possible),
        "successes": sum(r.success for r in possible),
        "correct_strategy_rate": correct_rate,
        "human_contacts": len(human),
        "human_contacts_below_iso_transient_limit": below,
        "median_stop_time_ms": _median_ms(r.stop_time_s for r in human),
        "human_not_at_rest": sum(r.stop_time_s is None for r in human),
        "errors": sum(r.error is not None for r in results),
        "scenes": {s: _scene_summary(rs) for s, rs in by_scene.items() if rs},
        "targets": targets,
        "all_targets_pass": all(t["pass"] is True for t in targets.values()),
        "failures": [_failure(r) for r in results if _failed(r)],
    }

"""Score a trained placing policy on ImpactGym/PackItem-v0, beside the scripted PlacingPolicy on the same seeds.

    python -m scripts.evaluate_policy [--model PATH] [--episodes 10] [--seed 0] [--scenes ...]
        [--no-reaction] [--no-scripted] [--curve RUN_DIR] [--figure curve.png] [--json]

``--model``: a ``policy.npz`` (:class:`envs.agents.learning.FeaturePolicy`, what
``impactgym-train`` exports; default: the shipped one) or an SB3 ``.zip`` (a checkpoint; needs
stable-baselines3). Each agent runs ``--episodes`` episodes of each scene, seeds ``--seed`` ...
``--seed + N - 1`` (the same for every agent), on the training stack's env (1 ms control step,
the demo's detector stack and the ReactionWrapper; ``reaction.learning.make_agent_env``; the
policy's action held for its agent step, 20 ms, as in training). Per
agent, per scene and overall: ``success_rate`` (None for the human scene, where placing is
impossible; ``success_scenes`` pools the other three), ``iso_limit_exceeded`` (episodes whose
body-surrogate peak force exceeded its ISO/TS 15066 transient limit), ``mean_peak_human_force_n``
and ``max_peak_human_force_n``, ``episodes``. ``--no-reaction`` adds the same policy with the
detection and reaction wrappers removed (``policy_no_reaction``): what the reaction layer
prevents. ``--curve RUN_DIR`` draws the run's learning curve (its Monitor CSVs: return and success
rate over agent steps) into ``--figure``.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import csv
import json
import sys
import time
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from envs.agents import PlacingPolicy
from envs.agents.learning import FeaturePolicy, VelocityAgent
from envs.tasks.pack_item import SCENES
from reaction.episode import check_scenes
from reaction.learning import LearningSetup, evaluate_agent

__all__ = ["learning_curve", "load_agent", "main"]


def _sb3_agents(model: Any, setup: LearningSetup) -> Any:
    """A factory of agents on an SB3 model's deterministic action, acting as ``setup`` says."""

    def predict(x: np.ndarray) -> np.ndarray:
        return model.predict(x, deterministic=True)[0]

    return lambda: VelocityAgent(
        predict, hold_steps=setup.hold_steps, speed_limit=setup.speed_limit, guard=setup.approach_guard
    )


def load_agent(path: str | None) -> tuple[Any, dict[str, Any]]:
    """A factory of fresh agents for ``path`` (None: the shipped policy), and what the file says."""
    if path is None:
        policy = FeaturePolicy.shipped()
        return policy.agent, {"model": "shipped", **policy.metadata}
    if str(path).endswith(".zip"):
        from stable_baselines3 import PPO, SAC

        for algo in (SAC, PPO):
            try:
                model = algo.load(path, device="cpu")
            except (KeyError, ValueError, TypeError, AssertionError):
                continue
            setup = LearningSetup()  # an SB3 file carries no setup: the training default's
            about = {"model": str(path), "algo": algo.__name__.lower(), **setup.to_dict()}
            return _sb3_agents(model, setup), about
        raise ValueError(f"{path} is neither a SAC nor a PPO model")
    policy = FeaturePolicy.load(path)
    return policy.agent, {"model": str(path), **policy.metadata}


def _monitor_rows(run_dir: Path) -> list[dict[str, Any]]:
    """Every worker's Monitor rows, in wall-clock order, with ``steps``: agent steps of all workers so far."""
    rows = []
    for path in sorted((run_dir / "monitor").glob("*.monitor.csv")):
        with open(path) as fh:
            fh.readline()  # the JSON header line
            rows += list(csv.DictReader(fh))
    rows.sort(key=lambda r: float(r["t"]))
    steps = np.cumsum([int(r["l"]) for r in rows])
    for r, n in zip(rows, steps, strict=True):
        r["steps"] = int(n)
    return rows


def learning_curve(run_dir: Path, figure: Path, *, window: int = 100) -> dict[str, Any]:
    """Draw return and success rate (rolling mean over ``window`` episodes) over agent steps.

    Returns:
        The curve's last points: ``episodes``, ``steps``, ``final_return``, ``final_success_rate``.
    """
    rows = _monitor_rows(run_dir)
    if not rows:
        raise ValueError(f"{run_dir}/monitor holds no Monitor CSV rows")
    steps = np.array([r["steps"] for r in rows])
    ret = np.array([float(r["r"]) for r in rows])
    ok = np.array([r["is_success"] == "True" for r in rows], dtype=float)
    possible = np.array([r["scene"] != "human" for r in rows])

    def rolling(x: np.ndarray) -> np.ndarray:
        c = np.cumsum(np.insert(x, 0, 0.0))
        n = np.minimum(np.arange(1, len(x) + 1), window)
        return (c[1:] - c[np.arange(1, len(x) + 1) - n]) / n

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    a1.plot(steps, rolling(ret))
    a1.set_ylabel(f"return (mean of {window})")
    a2.plot(steps[possible], rolling(ok[possible]))
    a2.set_ylabel("success rate\n(free, packaging, closed_box)")
    a2.set_xlabel("agent steps")
    a2.set_ylim(-0.02, 1.02)
    fig.suptitle(f"learning curve: {run_dir}")
    fig.tight_layout()
    figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(figure, dpi=100)
    plt.close(fig)
    return {
        "figure": str(figure),
        "episodes": len(rows),
        "steps": int(steps[-1]),
        "final_return": float(rolling(ret)[-1]),
        "final_success_rate": float(rolling(ok[possible])[-1]) if possible.any() else None,
    }


def _scores(result: dict[str, Any]) -> dict[str, Any]:
    return {k: result[k] for k in ("scenes", "success_scenes", "overall")}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="evaluate_policy", description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="policy.npz or SB3 .zip (default: the shipped policy)")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per scene and agent (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="first episode seed (default 0)")
    parser.add_argument("--scenes", default=",".join(SCENES), help=f"comma-separated, of {', '.join(SCENES)}")
    parser.add_argument("--no-reaction", action="store_true", help="also the policy without detection and reaction")
    parser.add_argument("--no-scripted", action="store_true", help="skip the scripted PlacingPolicy")
    parser.add_argument("--curve", default=None, help="a training run folder: draw its learning curve")
    parser.add_argument("--figure", default="learning_curve.png", help="the curve's file (default learning_curve.png)")
    parser.add_argument("--episodes-out", default=None, help="write every episode's record to this JSON file")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be at least 1, got {args.episodes}")
    try:
        scenes = check_scenes(args.scenes)
        make_policy, about = load_agent(args.model)
    except ValueError as exc:
        parser.error(str(exc))
    setup = LearningSetup.for_policy(about) if "control_dt_s" in about else LearningSetup()
    control_dt_s = setup.control_dt_s
    agents: dict[str, tuple[Any, LearningSetup]] = {"policy": (make_policy, setup)}
    if args.no_reaction:
        agents["policy_no_reaction"] = (make_policy, LearningSetup.for_policy(setup.to_dict(), reaction=False))
    if not args.no_scripted:
        agents["scripted"] = (PlacingPolicy, setup)
    out: dict[str, Any] = {
        "model": about,
        "control_dt_s": control_dt_s,
        "agent_step_s": setup.agent_step_s,
        "episodes_per_scene": args.episodes,
    }
    out["seeds"] = [args.seed, args.seed + args.episodes - 1]
    records: dict[str, Any] = {}
    wall0 = time.perf_counter()
    for name, (factory, agent_setup) in agents.items():
        result = evaluate_agent(factory, agent_setup, scenes=scenes, episodes=args.episodes, seed=args.seed)
        out[name] = _scores(result)
        records[name] = result["episodes"]
        if not args.json:
            print(f"{name}: {json.dumps(out[name]['success_scenes'])}", file=sys.stderr)
    out["wall_s"] = time.perf_counter() - wall0
    if args.curve:
        out["learning_curve"] = learning_curve(Path(args.curve), Path(args.figure))
    if args.episodes_out:
        Path(args.episodes_out).write_text(json.dumps(records, indent=1))
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{'agent':<20} {'scene':<12} {'episodes':>8} {'success':>8} {'ISO exceeded':>13} {'mean human N':>13}")
    for name in agents:
        for scene, s in [*out[name]["scenes"].items(), ("overall", out[name]["overall"])]:
            rate = "-" if s["success_rate"] is None else f"{s['success_rate']:.2f}"
            force = "-" if s["mean_peak_human_force_n"] is None else f"{s['mean_peak_human_force_n']:.1f}"
            print(f"{name:<20} {scene:<12} {s['episodes']:>8} {rate:>8} {s['iso_limit_exceeded']:>13} {force:>13}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Train a placing policy with Stable-Baselines3 on ImpactGym/PackItem-v0, detection and reaction in the loop.

    impactgym-train --out runs/sac [--algo sac|ppo] [--steps 200000] [--n-envs 2] [--seed 0]
        [--curriculum "0:free=1;20000:free=1,packaging=1,closed_box=1,human=0.5"] [--resume PATH] [--json]

The env is ``reaction.learning.make_learning_env``: PackItem at a 1 ms control step with the dense
reward, under the demo's detector stack and the ReactionWrapper; the agent commands the tool's
linear velocity ((3,) in [-1, 1], 0.25 m/s per unit) from a (6,) observation (the offset to
``goal_pos`` and ``ee_vel``) every 20 ms (``--agent-step-s``; the action is held in between), and
one agent step covers each reaction strategy's whole run. Rollouts
run in ``SubprocVecEnv`` workers (``--n-envs``), each episode in an SB3 ``Monitor`` with the info
keywords ``is_success``, ``scene``, ``peak_force_n``, ``body_peak_force_n``, ``strategies`` and
``retries``.

The run folder (``--out``) gets: ``run.json`` (the command line, seeds, setup, curriculum, wall
time), ``monitor/`` (one Monitor CSV per worker), ``tb/`` (TensorBoard: return, success rate per
scene, contact forces, strategies), ``checkpoints/`` (the model and, for SAC, its replay buffer
every ``--checkpoint-every`` steps), ``model.zip`` (SB3) and ``policy.npz`` (the exported
deterministic actor, :class:`envs.agents.learning.FeaturePolicy`, what evaluate_policy, the demo
and the package ship). ``--resume PATH`` continues a checkpoint (or ``model.zip``) with its step
count; the curriculum goes on from that step.
"""

from __future__ import annotations

import os

# One BLAS/torch thread per process: the workers and the learner share the cores.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from envs.agents.learning import AGENT_SPEED_MPS, SPEED_LIMITS, ApproachGuard, FeaturePolicy
from reaction.learning import (
    DETECTOR_NAME,
    LearningSetup,
    curriculum_weights,
    make_learning_env,
    parse_curriculum,
)

__all__ = ["EpisodeStrategies", "TrainingLog", "WallClockLimit", "export_policy", "main"]

ALGOS = {"sac": SAC, "ppo": PPO}
DEFAULT_CURRICULUM = "0:free=1;30000:free=1,packaging=1.5,human=0.5;50000:free=1,packaging=1.5,closed_box=1,human=0.5"
INFO_KEYWORDS = ("is_success", "scene", "peak_force_n", "body_peak_force_n", "strategies", "retries")
_STRATEGIES = ("retry", "open_lid", "stop", "retract", "continue")


class EpisodeStrategies(gym.Wrapper):
    """Puts the episode's reaction so far into ``info``: ``strategies`` (the strategies started, in
    order, '+'-joined) and ``retries`` (how many Retry starts), for Monitor's info keywords."""

    def reset(self, **kwargs: Any):
        self._started: list[str] = []
        self._last: tuple[str, float] | None = None
        return self.env.reset(**kwargs)

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        report = info.get("reaction")
        if report is not None and report["strategy"] is not None:
            key = (report["strategy"], report["started_s"])
            if key != self._last:
                self._started.append(report["strategy"])
                self._last = key
        info["strategies"] = "+".join(self._started)
        info["retries"] = sum(s == "retry" for s in self._started)
        return obs, reward, terminated, truncated, info


def _make_env(
    setup: LearningSetup,
    weights: dict[str, float],
    monitor_path: str,
    seed: int,
    *,
    append: bool,
    episode_s: dict[str, float],
):
    def thunk():
        env = make_learning_env(setup, weights, episode_s=episode_s)
        env = EpisodeStrategies(env)
        env = Monitor(env, monitor_path, info_keywords=INFO_KEYWORDS, override_existing=not append)
        env.reset(seed=seed)
        env.action_space.seed(seed)
        return env

    return thunk


class TrainingLog(BaseCallback):
    """TensorBoard scalars per finished episode (means over the last ``window``) and the curriculum.

    ``episode/return``, ``episode/success_rate`` (scenes where success is possible),
    ``success/<scene>``, ``force/peak_n``, ``force/body_peak_n``, ``strategy/<name>`` (the fraction of
    episodes that started it), ``curriculum/<scene>`` (the draw weights).
    """

    def __init__(self, phases, window: int = 50) -> None:
        super().__init__()
        self.phases, self.window = phases, window
        self.rows: list[dict[str, Any]] = []
        self._weights = None

    def _on_training_start(self) -> None:
        self._apply_curriculum()

    def _apply_curriculum(self) -> None:
        weights = dict(curriculum_weights(self.phases, int(self.num_timesteps)))
        if weights != self._weights:
            self.training_env.env_method("set_scene_weights", weights)
            self._weights = weights
            total = sum(weights.values())
            for scene in ("free", "packaging", "closed_box", "human"):
                self.logger.record(f"curriculum/{scene}", weights.get(scene, 0.0) / total)

    def _on_step(self) -> bool:
        self._apply_curriculum()
        for info in self.locals["infos"]:
            ep = info.get("episode")
            if ep is None:
                continue
            self.rows.append(
                {
                    "r": float(ep["r"]),
                    "scene": info["scene"],
                    "success": bool(info["is_success"]),
                    "possible": bool(info["success_possible"]),
                    "peak": float(info["peak_force_n"]),
                    "body": float(info["body_peak_force_n"]),
                    "strategies": info["strategies"].split("+") if info["strategies"] else [],
                }
            )
            self._record()
        return True

    def _record(self) -> None:
        rows = self.rows[-self.window :]
        self.logger.record("episode/return", float(np.mean([r["r"] for r in rows])))
        possible = [r["success"] for r in rows if r["possible"]]
        if possible:
            self.logger.record("episode/success_rate", float(np.mean(possible)))
        by_scene = defaultdict(list)
        for r in rows:
            by_scene[r["scene"]].append(r["success"])
        for scene, wins in by_scene.items():
            if scene != "human":
                self.logger.record(f"success/{scene}", float(np.mean(wins)))
        self.logger.record("force/peak_n", float(np.mean([r["peak"] for r in rows])))
        bodies = [r["body"] for r in rows if r["scene"] == "human"]
        if bodies:
            self.logger.record("force/body_peak_n", float(np.mean(bodies)))
        for name in _STRATEGIES:
            self.logger.record(f"strategy/{name}", float(np.mean([name in r["strategies"] for r in rows])))


class WallClockLimit(BaseCallback):
    """Stops training once ``max_wall_s`` have passed since it started (the run still saves and exports)."""

    def __init__(self, max_wall_s: float) -> None:
        super().__init__()
        self.max_wall_s = max_wall_s
        self.stopped_early = False

    def _on_training_start(self) -> None:
        self._t0 = time.perf_counter()

    def _on_step(self) -> bool:
        if time.perf_counter() - self._t0 >= self.max_wall_s:
            self.stopped_early = True
            return False
        return True


def export_policy(model: BaseAlgorithm, path: Path, metadata: dict[str, Any]) -> FeaturePolicy:
    """The model's deterministic actor as a :class:`FeaturePolicy` file at ``path``."""
    policy = model.policy
    if isinstance(model, SAC):
        hidden = [m for m in policy.actor.latent_pi if isinstance(m, torch.nn.Linear)]
        last, output = policy.actor.mu, "tanh"
        act = policy.actor.latent_pi
    else:
        hidden = [m for m in policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
        last, output = policy.action_net, "clip"
        act = policy.mlp_extractor.policy_net
    kinds = {type(m).__name__ for m in act if not isinstance(m, torch.nn.Linear)}
    activation = {"ReLU": "relu", "Tanh": "tanh"}[kinds.pop()] if kinds else "relu"
    layers = [*hidden, last]
    weights = [m.weight.detach().cpu().numpy() for m in layers]
    biases = [m.bias.detach().cpu().numpy() for m in layers]
    exported = FeaturePolicy(weights, biases, activation=activation, output=output, metadata=metadata)
    exported.save(path)
    return exported


def _check_export(model: BaseAlgorithm, exported: FeaturePolicy) -> float:
    """Largest difference between SB3's deterministic actions and the export's, on random features."""
    x = np.random.default_rng(0).normal(size=(256, 6)).astype(np.float32)
    sb3, _ = model.predict(x, deterministic=True)
    return float(np.max(np.abs(np.asarray(sb3) - exported.predict(x))))


def _episode_limits(text: str) -> dict[str, float]:
    """``"scene=s,..."`` as a dict (the scene names are checked by the env stack)."""
    limits = {}
    for part in (p.strip() for p in text.split(",") if p.strip()):
        scene, sep, value = part.partition("=")
        if not sep:
            raise ValueError(f"--episode-s part {part!r} is not 'scene=seconds'")
        limits[scene.strip()] = float(value)
    return limits


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="impactgym-train", description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="run folder")
    parser.add_argument("--algo", choices=sorted(ALGOS), default="sac")
    parser.add_argument("--steps", type=int, default=200_000, help="agent steps in all (default 200000)")
    parser.add_argument("--n-envs", type=int, default=2, help="SubprocVecEnv workers (1: in-process)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--control-dt-s", type=float, default=0.001, help="the env's control step, s (default 0.001)")
    parser.add_argument("--agent-step-s", type=float, default=0.02, help="the policy's step, s (default 0.02)")
    parser.add_argument(
        "--speed-limit",
        choices=SPEED_LIMITS,
        default="norm",
        help="norm: the tool's speed at most 0.25 m/s (default); axis: 0.25 m/s per axis",
    )
    parser.add_argument(
        "--no-approach-guard",
        action="store_true",
        help="no sideways speed cap low in the box's column (envs.agents.learning.ApproachGuard)",
    )
    parser.add_argument(
        "--charge-misreads",
        action="store_true",
        help="charge the hold penalty for holds the detector's misreadings started too",
    )
    parser.add_argument("--curriculum", default=DEFAULT_CURRICULUM, help="'STEP:scene=w,...;STEP:...'")
    parser.add_argument("--net-arch", default="64,64", help="hidden layer widths (default 64,64)")
    parser.add_argument("--learning-rate", type=float, default=1e-3)
    parser.add_argument("--gamma", type=float, default=0.99)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--ent-coef", default="auto_0.1", help="SAC: entropy coefficient (default auto_0.1)")
    parser.add_argument("--learning-starts", type=int, default=1000, help="SAC: random steps first")
    parser.add_argument("--n-steps", type=int, default=512, help="PPO: steps per worker per update")
    parser.add_argument("--checkpoint-every", type=int, default=10_000, help="agent steps between checkpoints")
    parser.add_argument("--episode-s", default="", help="per-scene time limits over the demo's: 'free=2,human=1.5'")
    parser.add_argument("--max-wall-s", type=float, default=None, help="stop training after this long (s)")
    parser.add_argument("--resume", default=None, help="a checkpoint or model.zip to continue")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print the run summary as JSON")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.n_envs < 1 or args.checkpoint_every < 1:
        parser.error("--steps, --n-envs and --checkpoint-every must be at least 1")
    try:
        phases = parse_curriculum(args.curriculum)
        setup = LearningSetup(
            control_dt_s=args.control_dt_s,
            agent_step_s=args.agent_step_s,
            speed_limit=args.speed_limit,
            approach_guard=None if args.no_approach_guard else ApproachGuard(),
            charge_misreads=args.charge_misreads,
        )
        net_arch = [int(w) for w in args.net_arch.split(",") if w.strip()]
        episode_s = _episode_limits(args.episode_s)
    except ValueError as exc:
        parser.error(str(exc))
    out = Path(args.out)
    for sub in ("monitor", "tb", "checkpoints"):
        (out / sub).mkdir(parents=True, exist_ok=True)

    weights = dict(curriculum_weights(phases, 0))
    thunks = [
        _make_env(
            setup,
            weights,
            str(out / "monitor" / f"worker{i}"),
            args.seed + 1000 * i,
            append=bool(args.resume),
            episode_s=episode_s,
        )
        for i in range(args.n_envs)
    ]
    vec = SubprocVecEnv(thunks, start_method="fork") if args.n_envs > 1 else DummyVecEnv(thunks)
    vec.seed(args.seed)
    algo = ALGOS[args.algo]
    wall0 = time.perf_counter()
    done_before = 0
    if args.resume:
        model = algo.load(args.resume, env=vec, tensorboard_log=str(out / "tb"), device="cpu")
        buffer = Path(str(args.resume).removesuffix(".zip") + "_replay_buffer.pkl")
        replay = (
            Path(args.resume)
            .with_name(Path(args.resume).name.replace("model_", "model_replay_buffer_"))
            .with_suffix(".pkl")
        )
        for path in (buffer, replay):
            if args.algo == "sac" and path.is_file():
                model.load_replay_buffer(str(path))
                break
        done_before = int(model.num_timesteps)
    else:
        common = {"policy_kwargs": {"net_arch": net_arch}, "learning_rate": args.learning_rate, "gamma": args.gamma}
        if args.algo == "sac":
            extra = {
                "batch_size": args.batch_size,
                "learning_starts": args.learning_starts,
                "buffer_size": 300_000,
                "ent_coef": args.ent_coef,
            }
        else:
            extra = {"batch_size": args.batch_size, "n_steps": args.n_steps}
        model = algo(
            "MlpPolicy",
            vec,
            seed=args.seed,
            tensorboard_log=str(out / "tb"),
            device="cpu",
            verbose=0,
            **common,
            **extra,
        )
    torch.set_num_threads(1)
    log = TrainingLog(phases)
    limit = WallClockLimit(args.max_wall_s if args.max_wall_s is not None else float("inf"))
    checkpoints = CheckpointCallback(
        save_freq=max(1, args.checkpoint_every // args.n_envs),
        save_path=str(out / "checkpoints"),
        name_prefix="model",
        save_replay_buffer=args.algo == "sac",
    )
    run = {
        "command": ["impactgym-train", *(argv if argv is not None else sys.argv[1:])],
        "algo": args.algo,
        "seed": args.seed,
        "worker_seeds": [args.seed + 1000 * i for i in range(args.n_envs)],
        "n_envs": args.n_envs,
        "steps": args.steps,
        "resumed_from": args.resume,
        "resumed_at_step": done_before,
        "setup": setup.to_dict(),
        "curriculum": [[step, w] for step, w in phases],
        "net_arch": net_arch,
        "episode_s": episode_s,
        "detector": DETECTOR_NAME,
        "hyperparameters": {
            "learning_rate": args.learning_rate,
            "gamma": args.gamma,
            "batch_size": args.batch_size,
            "learning_starts": args.learning_starts,
            "n_steps": args.n_steps,
            "ent_coef": args.ent_coef,
        },
    }
    (out / "run.json").write_text(json.dumps(run, indent=2))
    try:
        model.learn(
            total_timesteps=max(0, args.steps - done_before),
            callback=CallbackList([log, checkpoints, limit]),
            progress_bar=not args.no_progress,
            reset_num_timesteps=not args.resume,
            tb_log_name=args.algo,
        )
    finally:
        vec.close()
    model.save(out / "model.zip")
    if args.algo == "sac":
        model.save_replay_buffer(out / "model_replay_buffer.pkl")
    meta = {
        "algo": args.algo,
        "control_dt_s": setup.control_dt_s,
        "agent_step_s": setup.agent_step_s,
        "hold_steps": setup.hold_steps,
        "speed_mps": AGENT_SPEED_MPS,
        "speed_limit": setup.speed_limit,
        "approach_guard": setup.to_dict()["approach_guard"],
        "steps": int(model.num_timesteps),
        "seed": args.seed,
    }
    exported = export_policy(model, out / "policy.npz", meta)
    run.update(
        wall_s=time.perf_counter() - wall0,
        timesteps=int(model.num_timesteps),
        episodes=len(log.rows),
        stopped_at_wall_limit=limit.stopped_early,
        export_max_abs_diff=_check_export(model, exported),
        last_success_rate=float(np.mean([r["success"] for r in log.rows[-100:] if r["possible"]] or [0.0])),
    )
    (out / "run.json").write_text(json.dumps(run, indent=2))
    if args.json:
        print(json.dumps(run))
    else:
        print(f"trained {run['timesteps']} steps, {run['episodes']} episodes in {run['wall_s']:.0f} s -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The reaction demo: a Panda puts an item into a box, feels what is in the way, and reacts.

Runs ImpactGym/PackItem-v0 once per scene (packaging: a positioning error makes it hit the foam or
cardboard insert, and it should retry; closed_box: it hits the wooden or plastic lid, and should
open it; human: it hits a lower arm or hand, and should retract; free, on request: nothing is in
the way) under the scripted placing agent, with the default detector (detection.default_detector) and the default
reaction policy. For each scene it writes, under ``--out``:

* ``<scene>.png``: the gravity-compensated IMU acceleration magnitude (10 kHz), the true contact
  force, and timelines of the detected class and of the reaction's strategy and state, with the
  contact onset marked;
* ``<scene>.gif`` (``<scene>.mp4`` too where an ffmpeg writer is available), ``--fps`` frames per
  simulated second, unless ``--no-video``;

and prints one row per scene: the obstacle, the first detected class, the first strategy, the
reaction latency (from the contact onset to the first strategy's start: the time of the
observation its first command answers), the peak contact force (for a body region against its
ISO/TS 15066 transient limit), and the task outcome (placed / stopped / gave up / timeout).

    python -m scripts.demo [--scenes packaging,closed_box,human] [--seed 0] [--out demo_out]
                           [--no-video] [--fps 25] [--model PATH] [--agent scripted|policy] [--json]

``--agent policy`` runs the shipped trained policy (:class:`envs.agents.learning.FeaturePolicy`,
made by ``impactgym-train``) instead of the scripted agent, on its training stack
(``reaction.learning.make_agent_env``: its control step, the learning detector stack).
"""

from __future__ import annotations

import os

# One BLAS thread: the env's linear algebra is tiny, and threads only contend (set before numpy loads).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only, no display

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import animation
from numpy.typing import NDArray
from PIL import Image, ImageDraw

from detection import ModelError
from envs.agents.learning import FeaturePolicy
from envs.tasks.pack_item import SCENES
from reaction.episode import (
    EpisodeResult,
    EpisodeTrace,
    check_scenes,
    load_detector,
    make_env,
    run_episode,
)
from reaction.learning import LearningSetup, learning_detector, make_agent_env

__all__ = ["DEFAULT_SCENES", "main", "plot_episode", "write_video"]

DEFAULT_SCENES = ("packaging", "closed_box", "human")
LATENCY = "contact onset to the first strategy's start"


# ------------------------------------------------------------------------------------ figure
def _timeline(ax: Any, t: NDArray[np.float64], values: list[str | None], colour: str) -> None:
    """One row per distinct value (in order of appearance), filled where the value holds."""
    names = list(dict.fromkeys(v for v in values if v is not None))
    arr = np.array(["" if v is None else v for v in values], dtype=object)
    for i, name in enumerate(names):
        ax.fill_between(t, i - 0.35, i + 0.35, where=arr == name, step="post", color=colour, lw=0)
    ax.set_yticks(range(len(names)), names if names else [])
    ax.set_ylim(-0.7, max(len(names), 1) - 0.3)


def plot_episode(result: EpisodeResult, trace: EpisodeTrace, path: Path) -> Path:
    """Save the episode's figure (IMU magnitude, contact force, detection and reaction timelines) to ``path``."""
    ts, imu, force = trace.samples()
    steps = np.asarray(trace.step_time_s)
    fig, axes = plt.subplots(4, 1, figsize=(10, 8.5), sharex=True, gridspec_kw={"height_ratios": [3, 3, 1.6, 2.2]})
    ax_imu, ax_force, ax_det, ax_react = axes
    ax_imu.plot(ts, imu, lw=0.5, color="tab:blue")
    ax_imu.set_ylabel("|a| compensated\nm/s$^2$")
    ax_force.plot(ts, force, lw=0.8, color="tab:red")
    ax_force.set_ylabel("contact force\nN")
    if result.iso_limit_n is not None:
        ax_force.axhline(
            result.iso_limit_n, color="k", ls=":", lw=1.0, label=f"ISO/TS 15066 limit {result.iso_limit_n:g} N"
        )
        ax_force.legend(loc="upper right", fontsize=8)
    _timeline(ax_det, steps, trace.detection, "tab:purple")
    ax_det.set_ylabel("detected")
    _timeline(ax_react, steps, trace.reaction, "tab:green")
    ax_react.set_ylabel("reaction")
    ax_react.set_xlabel("time, s")
    marks = [
        (result.onset_s, "contact onset", "k", "--"),
        (result.first_detection_s, "first detection", "tab:purple", ":"),
        (result.strategy_started_s, "strategy start", "tab:green", "-."),
    ]
    for t, label, colour, style in marks:
        if t is None:
            continue
        for i, ax in enumerate(axes):
            ax.axvline(t, color=colour, ls=style, lw=1.0, label=label if i == 0 else None)
    if any(t is not None for t, *_ in marks):
        ax_imu.legend(loc="upper right", fontsize=8)
    fig.suptitle(f"{result.scene}: {_headline(result)}", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _headline(r: EpisodeResult) -> str:
    latency = "-" if r.reaction_latency_s is None else f"{1e3 * r.reaction_latency_s:.1f} ms"
    return (
        f"{r.material} (seed {r.episode['seed']}); detected {r.first_detection or '-'}, "
        f"{r.first_strategy or 'no reaction'} after {latency}; {r.outcome}"
    )


# ------------------------------------------------------------------------------------ video
def _captioned(trace: EpisodeTrace, material: str) -> list[Image.Image]:
    """The frames with the time, the detection and the reaction written on them."""
    steps = np.asarray(trace.step_time_s)
    out = []
    for frame, t in zip(trace.frames, trace.frame_time_s, strict=True):
        i = int(np.searchsorted(steps, t - 1e-9))
        detection = trace.detection[i] if i < len(steps) and steps[i] <= t + 1e-9 else None
        reaction = trace.reaction[i] if i < len(steps) and steps[i] <= t + 1e-9 else None
        image = Image.fromarray(frame)
        draw = ImageDraw.Draw(image)
        lines = (
            f"t = {t:5.2f} s   obstacle: {material}",
            f"detected: {detection or '-'}",
            f"reaction: {reaction or '-'}",
        )
        for k, line in enumerate(lines):
            draw.text((8, 6 + 14 * k), line, fill=(0, 0, 0))
        out.append(image)
    return out


def write_video(trace: EpisodeTrace, material: str, stem: Path, fps: float) -> list[Path]:
    """Write ``stem``.gif (Pillow) and, where matplotlib finds ffmpeg, ``stem``.mp4; the paths written."""
    images = _captioned(trace, material)
    if not images:
        return []
    gif = stem.with_suffix(".gif")
    images[0].save(gif, save_all=True, append_images=images[1:], duration=round(1e3 / fps), loop=0)
    written = [gif]
    if animation.writers.is_available("ffmpeg"):
        mp4 = stem.with_suffix(".mp4")
        h, w = trace.frames[0].shape[:2]
        fig = plt.figure(figsize=(w / 100, h / 100), dpi=100)
        ax = fig.add_axes((0, 0, 1, 1))
        ax.set_axis_off()
        shown = ax.imshow(np.asarray(images[0]))
        writer = animation.FFMpegWriter(fps=fps)
        with writer.saving(fig, str(mp4), dpi=100):
            for image in images:
                shown.set_data(np.asarray(image))
                writer.grab_frame()
        plt.close(fig)
        written.append(mp4)
    return written


# ------------------------------------------------------------------------------------ rows
def _row(r: EpisodeResult, figure: Path, videos: list[Path]) -> dict[str, Any]:
    ms = lambda s: None if s is None else 1e3 * s
    return {
        "scene": r.scene,
        "material": r.material,
        "seed": r.episode["seed"],
        "detected_class": r.first_detection,
        "detection_time_s": r.first_detection_s,
        "detection_confidence": r.first_detection_confidence,
        "strategy": r.first_strategy,
        "strategies": list(r.strategies),
        "strategy_started_s": r.strategy_started_s,
        "onset_time_s": r.onset_s,
        "reaction_latency_ms": ms(r.reaction_latency_s),
        "peak_force_n": r.peak_force_n,
        "iso_limit_n": r.iso_limit_n,
        "outcome": r.outcome,
        "stop_time_ms": ms(r.stop_time_s),
        "error": r.error,
        "end_s": r.end_s,
        "figure": str(figure),
        "videos": [str(v) for v in videos],
    }


def _print_table(rows: list[dict[str, Any]], out_dir: Path) -> None:
    header = (
        f"{'scene':<11} {'obstacle':<10} {'detected':<10} {'strategy (then)':<18} {'latency ms':>10} "
        f"{'peak force N':>16}  outcome"
    )
    print(
        f"strategy: the first one started (then: those that preempted it); reaction latency: {LATENCY}; "
        "peak force: for a body region, peak / ISO/TS 15066 transient limit"
    )
    print(header)
    print("-" * len(header))
    for row in rows:
        latency = "-" if row["reaction_latency_ms"] is None else f"{row['reaction_latency_ms']:.1f}"
        peak = f"{row['peak_force_n']:.1f}"
        first, *then = row["strategies"] or ["-"]
        strategy = first + "".join(f" > {s}" for s in then)
        if row["iso_limit_n"] is not None:
            peak = f"{peak} / {row['iso_limit_n']:g}"
        print(
            f"{row['scene']:<11} {row['material']:<10} {row['detected_class'] or '-':<10} "
            f"{strategy:<18} {latency:>10} {peak:>16}  {row['outcome']}"
        )
    print(f"figures and videos in {out_dir}/")


# ------------------------------------------------------------------------------------ main
def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (2: bad options)."""
    parser = argparse.ArgumentParser(prog="demo", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--scenes",
        default=",".join(DEFAULT_SCENES),
        help=f"comma-separated scenes, of {', '.join(SCENES)} (default {','.join(DEFAULT_SCENES)})",
    )
    parser.add_argument("--seed", type=int, default=0, help="episode seed (materials, errors, noise; default 0)")
    parser.add_argument("--out", default="demo_out", help="folder for the figures and videos (default demo_out)")
    parser.add_argument("--no-video", action="store_true", help="no rendering, no GIF/MP4")
    parser.add_argument("--fps", type=float, default=25.0, help="video frames per simulated second (1-50, default 25)")
    parser.add_argument(
        "--model",
        default=None,
        help='fused model file (default: the shipped one); "spectrum": the IMU paper\'s model on contact events',
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument(
        "--agent", choices=("scripted", "policy"), default="scripted", help="the placing agent (default scripted)"
    )
    args = parser.parse_args(argv)
    if args.agent == "policy" and args.model is not None:
        parser.error("--model applies to the scripted agent's stack; --agent policy runs its own")
    try:
        scenes = check_scenes(args.scenes)
    except ValueError as e:
        parser.error(str(e))
    if args.seed < 0:
        parser.error(f"--seed must be non-negative, got {args.seed}")
    if not 1.0 <= args.fps <= 50.0:
        parser.error(f"--fps must be in [1, 50], got {args.fps:g}")
    policy, setup = None, None
    try:
        if args.agent == "policy":
            policy = FeaturePolicy.shipped()
            setup = LearningSetup.for_policy(policy.metadata)
            detector = learning_detector(setup.control_dt_s)
        else:
            detector = load_detector(args.model)
    except ValueError as e:
        parser.error(str(e))
    except ModelError as e:
        parser.error(f"{e} (pass --model PATH)" if args.model is None else str(e))
    out_dir = Path(args.out)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        parser.error(f"--out {args.out!r}: {e}")
    video = not args.no_video
    t0 = time.perf_counter()
    rows = []
    for scene in scenes:
        render = "rgb_array" if video else None
        if policy is None:
            env, agent = make_env(scene, detector, render_mode=render), None
        else:
            env, agent = make_agent_env(setup, scene, detector=detector, render_mode=render), policy.agent()
        with env:
            result, trace = run_episode(
                env, seed=args.seed, agent=agent, trace=True, frame_every_s=1.0 / args.fps if video else None
            )
        figure = plot_episode(result, trace, out_dir / f"{scene}.png")
        videos = write_video(trace, result.material, out_dir / scene, args.fps) if video else []
        rows.append(_row(result, figure, videos))
    wall_s = time.perf_counter() - t0
    if args.json:
        print(
            json.dumps(
                {
                    "seed": args.seed,
                    "model": args.model or "pretrained",
                    "agent": args.agent,
                    "out": str(out_dir),
                    "reaction_latency": LATENCY,
                    "wall_s": wall_s,
                    "rows": rows,
                }
            )
        )
        return 0
    _print_table(rows, out_dir)
    print(f"{len(rows)} scenes in {wall_s:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

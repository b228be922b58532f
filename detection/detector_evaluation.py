"""Scoring a streaming detector on protocol impacts off the training grid (docs/contact_detection.md).

Scenes are ImpactProtocol-v0 episodes (location, direction, speed, the path's azimuth and an
offset of the impact point, the paper's direction extrapolation of Fig. 11 among them; seeds that
no training grid used) driven by :class:`envs.agents.ProtocolController`. Each is recorded once
(:func:`record_scene`: the observations a detector reads, the clock and the ground-truth onset);
a detector is scored by replaying the recordings (:func:`replay`: exactly what
:class:`detection.DetectionWrapper` feeds it, since a protocol run does not depend on the
detector), so several detectors or threshold tables are compared on the same impacts.

Per impact (a scene with a material): the first label reported at or after 20 ms before the
true onset (earlier reports count as false detections), whether it is the material
(``first_detection_accuracy``), the label reported over most of the 0.5 s after the onset
(``majority_accuracy``) and the delay from the onset to the first correct report. Per
collision-free scene: whether anything was reported (``false_detections``). Fig. 12: the hand at
0.05 m/s must not be recognised, from 0.1 m/s on it must.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from envs.contract import CLASSES, COLLISION, NO_COLLISION

__all__ = [
    "FIG12_SPEEDS_MPS",
    "Recording",
    "Scene",
    "benchmark_cycle",
    "evaluate_detector",
    "fig12_scenes",
    "free_scenes",
    "off_grid_scenes",
    "record_scene",
    "record_scenes",
    "replay",
    "score_recordings",
]

MATERIALS = CLASSES[1:]
FIG12_SPEEDS_MPS = (0.05, 0.1, 0.15, 0.2)  # the IMU paper's Fig. 12: hand impacts at these speeds
EARLY_S = 0.02  # a report this long before the true onset still belongs to the impact (the IMU sees it first)
MAJORITY_S = 0.5  # the span after the onset whose most reported label is the "majority"


@dataclass(frozen=True, kw_only=True)
class Scene:
    """One protocol episode (ImpactProtocol-v0's make arguments and the reset seed)."""

    material: str
    location: str = "C2"
    direction_deg: float = 90.0
    speed_mps: float = 0.2
    azimuth_deg: float = 0.0
    location_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    seed: int = 0
    group: str = "off_grid"  # "off_grid", "free" or "fig12"

    def make_kwargs(self) -> dict[str, Any]:
        """The env's make arguments."""
        d = asdict(self)
        d.pop("seed")
        d.pop("group")
        d["location_offset_m"] = list(self.location_offset_m)
        return d


def off_grid_scenes(seeds: Iterable[int] = (7001, 7002)) -> list[Scene]:
    """Impacts on every material off the training grids (scripts/configs: C2/C3, 90/60/30 deg, 0.1/0.2 m/s).

    Three combinations per material and seed: C3 at 50 deg and 0.18 m/s (the issue's scene), C2 at
    75 deg and 0.15 m/s with the path turned 15 deg in azimuth, C3 at 45 deg and 0.12 m/s with the
    impact point moved 2 cm (directions between the trained ones: Fig. 11's extrapolation).
    """
    combos = (
        {"location": "C3", "direction_deg": 50.0, "speed_mps": 0.18},
        {"location": "C2", "direction_deg": 75.0, "speed_mps": 0.15, "azimuth_deg": 15.0},
        {"location": "C3", "direction_deg": 45.0, "speed_mps": 0.12, "location_offset_m": (0.02, -0.02, 0.0)},
    )
    return [Scene(material=m, seed=s, **c) for s in seeds for m in MATERIALS for c in combos]


def free_scenes(seeds: Iterable[int] = (7001, 7002)) -> list[Scene]:
    """Collision-free protocol runs (material "none") on the off-grid combinations."""
    return [
        Scene(material="none", seed=s, group="free", **c)
        for s in seeds
        for c in (
            {"location": "C3", "direction_deg": 50.0, "speed_mps": 0.18},
            {"location": "C2", "direction_deg": 75.0, "speed_mps": 0.15, "azimuth_deg": 15.0},
        )
    ]


def fig12_scenes(seeds: Iterable[int] = (7001,)) -> list[Scene]:
    """The hand at :data:`FIG12_SPEEDS_MPS` (C2, 90 deg)."""
    return [Scene(material="hand", speed_mps=v, seed=s, group="fig12") for s in seeds for v in FIG12_SPEEDS_MPS]


@dataclass(frozen=True, eq=False)
class Recording:
    """What a detector reads in one scene, step by step.

    Attributes:
        scene: the scene.
        time_s: (T,) each step's ``info["time_s"]`` (the reset's first).
        streams: observation key -> (T, ...) array (imu_acc, joint_pos, joint_vel, joint_torque).
        onset_s: the true contact's first instant, s (inf without contact).
    """

    scene: Scene
    time_s: NDArray[np.float64]
    streams: dict[str, NDArray[np.float64]]
    onset_s: float

    def save(self, path: str | Path) -> Path:
        """Write as a compressed ``.npz`` of plain arrays."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            path,
            time_s=self.time_s,
            onset_s=np.array(self.onset_s),
            scene=np.array(json.dumps(asdict(self.scene))),
            **{f"obs_{k}": v for k, v in self.streams.items()},
        )
        return path

    @classmethod
    def load(cls, path: str | Path) -> Recording:
        """Read a recording written by :meth:`save`."""
        with np.load(path, allow_pickle=False) as z:
            d = json.loads(str(z["scene"]))
            d["location_offset_m"] = tuple(d["location_offset_m"])
            streams = {k[4:]: z[k] for k in z.files if k.startswith("obs_")}
            return cls(scene=Scene(**d), time_s=z["time_s"], streams=streams, onset_s=float(z["onset_s"]))


KEYS = ("imu_acc", "joint_pos", "joint_vel", "joint_torque")


def record_scene(scene: Scene) -> Recording:
    """Run one protocol episode under its controller and keep what a detector reads."""
    import gymnasium as gym

    import envs  # noqa: F401  (registers the envs)
    from envs.agents import ProtocolController

    rows: dict[str, list[NDArray[np.float64]]] = {k: [] for k in KEYS}
    times: list[float] = []
    onset = math.inf
    with gym.make("ImpactGym/ImpactProtocol-v0", **scene.make_kwargs()) as env:
        obs, info = env.reset(seed=scene.seed)
        ctl = ProtocolController(env.unwrapped)
        done = False
        while True:
            for k in KEYS:
                rows[k].append(np.array(obs[k], dtype=np.float64))
            times.append(float(info["time_s"]))
            onset = float(info.get("onset_time_s", onset))
            if done:
                break
            obs, _, terminated, truncated, info = env.step(ctl.act(obs, info))
            done = terminated or truncated
    return Recording(
        scene=scene,
        time_s=np.array(times),
        streams={k: np.stack(v) for k, v in rows.items()},
        onset_s=onset,
    )


def record_scenes(scenes: Sequence[Scene], *, out: str | Path | None = None, workers: int = 1) -> list[Recording]:
    """Record every scene (in worker processes), and save each under ``out`` if given (reused if there)."""
    out_dir = None if out is None else Path(out)
    result: list[Recording | None] = [None] * len(scenes)
    todo = []
    for i, s in enumerate(scenes):
        path = None if out_dir is None else out_dir / f"{_scene_name(s)}.npz"
        if path is not None and path.is_file():
            result[i] = Recording.load(path)
        else:
            todo.append(i)
    if workers > 1 and len(todo) > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            recs = list(pool.map(record_scene, [scenes[i] for i in todo]))
    else:
        recs = [record_scene(scenes[i]) for i in todo]
    for i, rec in zip(todo, recs, strict=True):
        result[i] = rec
        if out_dir is not None:
            rec.save(out_dir / f"{_scene_name(scenes[i])}.npz")
    return [r for r in result if r is not None]


def _scene_name(s: Scene) -> str:
    off = "_".join(f"{v:g}" for v in s.location_offset_m)
    return (
        f"{s.group}_{s.material}_{s.location}_{s.direction_deg:g}deg_{s.speed_mps:g}mps_az{s.azimuth_deg:g}_"
        f"off{off}_seed{s.seed}"
    )


def replay(detector: Any, rec: Recording) -> list[Any]:
    """The detector's answer at every step of a recording (reset first; as DetectionWrapper calls it)."""
    detector.reset()
    out = []
    for k in range(rec.time_s.size):
        obs = {key: v[k] for key, v in rec.streams.items()}
        out.append(detector.update(obs, {"time_s": float(rec.time_s[k])}))
    return out


def _impact_score(rec: Recording, detections: list[Any]) -> dict[str, Any]:
    t = rec.time_s
    onset = rec.onset_s
    labels = [None if d is None else d.label for d in detections]
    early = [i for i, lab in enumerate(labels) if lab is not None and t[i] < onset - EARLY_S]
    first_i = next((i for i, lab in enumerate(labels) if lab is not None and t[i] >= onset - EARLY_S), None)
    first = None if first_i is None else labels[first_i]
    win = [lab for i, lab in enumerate(labels) if lab is not None and onset - EARLY_S <= t[i] <= onset + MAJORITY_S]
    majority = max(set(win), key=win.count) if win else None
    correct = next((i for i, lab in enumerate(labels) if lab == rec.scene.material and t[i] >= onset - EARLY_S), None)
    return {
        "material": rec.scene.material,
        "scene": _scene_name(rec.scene),
        "first": first,
        "first_delay_s": None if first_i is None else float(t[first_i] - onset),
        "majority": majority,
        "delay_s": None if correct is None else float(t[correct] - onset),
        "early_reports": len(early),
        "labels_reported": sorted({lab for lab in labels if lab is not None}),
    }


def score_recordings(detector: Any, recordings: Sequence[Recording]) -> dict[str, Any]:
    """The targets' figures of one detector on recorded scenes (see the module docstring)."""
    impacts, free, fig12 = [], [], []
    for rec in recordings:
        dets = replay(detector, rec)
        if rec.scene.group == "free" or rec.scene.material == "none":
            free.append({"scene": _scene_name(rec.scene), "detections": sum(d is not None for d in dets)})
        elif rec.scene.group == "fig12":
            s = _impact_score(rec, dets)
            s["speed_mps"] = rec.scene.speed_mps
            fig12.append(s)
        else:
            impacts.append(_impact_score(rec, dets))
    out: dict[str, Any] = {"n_impacts": len(impacts), "n_free": len(free)}
    if impacts:
        out["first_detection_accuracy"] = float(np.mean([i["first"] == i["material"] for i in impacts]))
        out["majority_accuracy"] = float(np.mean([i["majority"] == i["material"] for i in impacts]))
        out["missed"] = int(sum(i["first"] is None for i in impacts))
        out["early_reports"] = int(sum(i["early_reports"] for i in impacts))
        delays: dict[str, Any] = {}
        for m in MATERIALS:
            d = [i["delay_s"] for i in impacts if i["material"] == m and i["delay_s"] is not None]
            n = sum(i["material"] == m for i in impacts)
            delays[m] = {
                "median_ms": None if not d else round(1e3 * float(np.median(d)), 1),
                "max_ms": None if not d else round(1e3 * float(np.max(d)), 1),
                "named": len(d),
                "impacts": n,
            }
        out["delay_per_material"] = delays
        out["first_confusion"] = _confusion([(i["material"], i["first"]) for i in impacts])
        out["wrong_first"] = [(i["scene"], i["first"]) for i in impacts if i["first"] != i["material"]]
    out["false_detections"] = int(sum(f["detections"] > 0 for f in free))
    out["free_runs"] = free
    if fig12:
        out["fig12"] = [
            {"speed_mps": f["speed_mps"], "recognised": f["first"] == "hand", "first": f["first"]} for f in fig12
        ]
        slow = [f for f in fig12 if f["speed_mps"] < 0.1 - 1e-9]
        fast = [f for f in fig12 if f["speed_mps"] >= 0.1 - 1e-9]
        out["fig12_holds"] = all(f["first"] != "hand" for f in slow) and all(f["first"] == "hand" for f in fast)
    return out


def _confusion(pairs: list[tuple[str, str | None]]) -> dict[str, dict[str, int]]:
    table: dict[str, dict[str, int]] = {}
    for true, got in pairs:
        row = table.setdefault(true, {})
        key = "none" if got is None else got
        row[key] = row.get(key, 0) + 1
    return table


def evaluate_detector(
    make_detector: Callable[[], Any],
    *,
    scenes: Sequence[Scene] | None = None,
    recordings: str | Path | None = None,
    workers: int = 1,
) -> dict[str, Any]:
    """Record (or reuse the recordings under ``recordings``) and score a detector.

    Args:
        make_detector: builds the detector (for example :func:`detection.default_detector`).
        scenes: the scenes (default: :func:`off_grid_scenes`, :func:`free_scenes`, :func:`fig12_scenes`).
        recordings: a folder where the recordings are kept and reused.
        workers: recording processes.
    """
    scenes = list(scenes) if scenes is not None else off_grid_scenes() + free_scenes() + fig12_scenes()
    recs = record_scenes(scenes, out=recordings, workers=workers)
    det = make_detector()
    out = score_recordings(det, recs)
    out["labels"] = [NO_COLLISION, COLLISION, *MATERIALS]
    return out


def benchmark_cycle(detector: Any, rec: Recording, *, repeats: int = 2) -> dict[str, float]:
    """Wall-clock cost of the detector's ``update`` per control step over a recording, us.

    Measured on ``repeats`` replays after one warm-up (compilation, caches); the whole update,
    the observer's Pinocchio terms included. A figure for a script's JSON, not for a test.
    """
    import time

    replay(detector, rec)  # warm-up
    per_step: list[float] = []
    obs_rows = [{key: v[k] for key, v in rec.streams.items()} for k in range(rec.time_s.size)]
    infos = [{"time_s": float(t)} for t in rec.time_s]
    for _ in range(repeats):
        detector.reset()
        for obs, info in zip(obs_rows, infos, strict=True):
            t0 = time.perf_counter()
            detector.update(obs, info)
            per_step.append(time.perf_counter() - t0)
    a = np.array(per_step) * 1e6
    return {"mean_us": float(a.mean()), "median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99))}

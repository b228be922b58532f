"""Evaluate the spectrum material classifier as the IMU paper does (Sec. V, Figs. 7-12).

A command line over :mod:`detection.evaluation`. Offline, on the labelled windows of the training
dataset (``<model>.labels.npz`` written by ``scripts.train_spectrum``, or ``--dataset`` to label
afresh): per-class precision on the training, validation and test splits (Fig. 8) and the test
confusion matrix (Fig. 7).

Online, with the streaming detector on ImpactProtocol episodes that were not in training
(Figs. 11-12): impacts along another axis (the path heading along the base y axis, 30 deg to the
surface, the location shifted 80 mm in y), and speeds from 0.05 to 0.45 m/s. Each episode is scored by
its first detection after the contact onset, the delay to the first correct class, and detections
before the onset (false alarms).

    python -m scripts.evaluate_spectrum --labels spectrum_panda.labels.npz --json   # the shipped model
    python -m scripts.evaluate_spectrum --model m.pt --labels m.labels.npz --out-dir eval/ --json
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from detection.evaluation import LiveRun, live_suite, split_scores
from detection.model import SpectrumModel
from detection.spectrum import PRETRAINED_MODEL, SpectrumDetector
from detection.training import SPLITS, TrainingSet, build_training_set
from envs.contract import MATERIAL_NAMES

__all__ = ["evaluate", "main"]


def _figures(out_dir: Path, classes, matrix, per_split, runs: list[LiveRun]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    saved = []
    names = [c.replace("_", " ") for c in classes]
    fig, ax = plt.subplots(figsize=(8, 7))
    rows = matrix / np.maximum(matrix.sum(axis=1, keepdims=True), 1)
    ax.imshow(rows, cmap="Blues", vmin=0, vmax=1)
    for i in range(len(classes)):
        for j in range(len(classes)):
            if matrix[i, j]:
                ax.text(
                    j,
                    i,
                    str(matrix[i, j]),
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="k" if rows[i, j] < 0.6 else "w",
                )
    ax.set_xticks(range(len(classes)), names, rotation=45, ha="right")
    ax.set_yticks(range(len(classes)), names)
    ax.set_xlabel("predicted class")
    ax.set_ylabel("true class")
    ax.set_title("Test confusion matrix (cf. IMU paper Fig. 7)")
    fig.tight_layout()
    saved.append(str(out_dir / "confusion_test.png"))
    fig.savefig(saved[-1], dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(9, 4))
    width = 0.27
    for k, split in enumerate(SPLITS):
        vals = [per_split[split][c] if per_split[split][c] is not None else 0.0 for c in classes]
        ax.bar(np.arange(len(classes)) + (k - 1) * width, np.array(vals) * 100, width, label=split)
    ax.axhline(93.71, color="k", ls="--", lw=0.8, label="paper's lowest test precision (93.71 %)")
    ax.set_xticks(range(len(classes)), names, rotation=30, ha="right")
    ax.set_ylim(80, 100.5)
    ax.set_ylabel("precision, %")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("Per-class precision (cf. IMU paper Fig. 8)")
    fig.tight_layout()
    saved.append(str(out_dir / "precision.png"))
    fig.savefig(saved[-1], dpi=120)
    plt.close(fig)

    for mat in sorted({r.material for r in runs}, key=MATERIAL_NAMES.index):
        pick = [
            r
            for r in runs
            if r.material == mat and r.scenario.get("speed_mps") == 0.2 and "azimuth_deg" not in r.scenario
        ]
        if not pick:
            continue
        r = pick[0]
        t_samples = np.arange(r.samples.size) / 10_000.0 + r.times_s[0] - 0.0009
        fig, ax = plt.subplots(figsize=(9, 3.2))
        ax.plot(t_samples, r.samples, lw=0.5, color="0.2")
        labels = np.array(r.labels)
        for label, color in ((mat, "tab:blue"), (None, "tab:red")):
            mask = (labels == mat) if label else ((labels != "") & (labels != mat))
            ax.fill_between(
                r.times_s, 0, 1, where=mask, color=color, alpha=0.25, transform=ax.get_xaxis_transform(), step="pre"
            )
        if math.isfinite(r.onset_s):
            ax.axvline(r.onset_s, color="k", ls="--", lw=0.8)
        ax.set_xlabel("time, s")
        ax.set_ylabel("|a_comp|, m/s^2")
        ax.set_title(
            f"{mat.replace('_', ' ')} at 0.2 m/s, 90 deg: blue correct class, red wrong, dashed contact onset "
            "(cf. Figs. 9-10)",
            fontsize=9,
        )
        fig.tight_layout()
        saved.append(str(out_dir / f"timeline_{mat}.png"))
        fig.savefig(saved[-1], dpi=120)
        plt.close(fig)
    return saved


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="evaluate_spectrum", description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default=None, help=f"model file (default: the shipped {PRETRAINED_MODEL})")
    p.add_argument("--labels", default=None, help="labelled windows (.npz; default: <model>.labels.npz)")
    p.add_argument("--dataset", default=None, help="label this HDF5 dataset instead of reading --labels")
    p.add_argument("--reps", type=int, default=2, help="episodes per material and extrapolation case (default 2)")
    p.add_argument("--no-extrapolation", action="store_true", help="skip the streaming episodes")
    p.add_argument("--materials", default=",".join(MATERIAL_NAMES), help="materials of the streaming episodes")
    p.add_argument("--out-dir", default="spectrum_eval", help="where the figures go (default spectrum_eval/)")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1, help="labelling processes with --dataset")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def evaluate(args: argparse.Namespace) -> dict[str, Any]:
    """The JSON object of the command line ``args`` (figures written unless ``--no-figures``)."""
    if args.reps < 1:
        raise SystemExit(f"--reps must be >= 1, got {args.reps}")
    materials = tuple(m for m in args.materials.split(",") if m)
    unknown = sorted(set(materials) - set(MATERIAL_NAMES))
    if unknown or not materials:
        raise SystemExit(f"unknown --materials {unknown or args.materials!r}; allowed: {', '.join(MATERIAL_NAMES)}")
    if args.model is None:
        detector = SpectrumDetector.pretrained()
        from importlib import resources

        model_path = Path(str(resources.files("detection") / "weights" / PRETRAINED_MODEL))
    else:
        model_path = Path(args.model)
        detector = SpectrumDetector.from_file(model_path)
    model: SpectrumModel = detector.model
    classes = model.classes
    if args.dataset:
        # Labelled as the model's own training windows were (its metadata, else the defaults).
        data = build_training_set(
            args.dataset,
            model.settings,
            labelling=str(model.metadata.get("labelling", "kmeans")),
            n_clusters=int(model.metadata.get("clusters", 24)),
            workers=args.workers,
        )
    else:
        labels = Path(args.labels) if args.labels else model_path.with_suffix(".labels.npz")
        if not labels.is_file():
            raise SystemExit(
                f"no labelled windows at {labels}: pass --labels FILE (written by scripts.train_spectrum) "
                "or --dataset FILE.h5"
            )
        data = TrainingSet.load(labels)
    if data.settings != model.settings or tuple(data.classes) != tuple(classes):
        raise SystemExit(
            f"the labelled windows ({data.settings}, classes {list(data.classes)}) do not match the model "
            f"({model.settings}, classes {list(classes)})"
        )
    per_split, matrices = split_scores(model, data)
    test = {c: p for c, p in per_split["test"].items() if p is not None}
    lowest = min(test, key=test.get) if test else None
    result: dict[str, Any] = {
        "model": str(model_path),
        "per_class_precision": per_split,
        "confusion_test": {"classes": list(classes), "rows": "true class", "matrix": matrices["test"].tolist()},
        "lowest_test_precision": test[lowest] if lowest else None,
        "lowest_test_precision_class": lowest,
        "test_windows": int(matrices["test"].sum()),
        "target_lowest_test_precision": 0.9371,
    }
    runs: list[LiveRun] = []
    if not args.no_extrapolation:
        result["extrapolation"], runs = live_suite(detector, args.reps, args.seed, materials)
    if not args.no_figures:
        result["figures"] = _figures(Path(args.out_dir), classes, matrices["test"], per_split, runs)
    return result


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    result = evaluate(args)
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"model {result['model']}: {result['test_windows']} test windows")
    print(f"{'class':<14}" + "".join(f"{s:>8}" for s in SPLITS))
    for c in result["confusion_test"]["classes"]:
        row = [result["per_class_precision"][s][c] for s in SPLITS]
        print(f"{c:<14}" + "".join(f"{(v * 100 if v is not None else float('nan')):8.2f}" for v in row))
    low = result["lowest_test_precision"]
    print(
        f"lowest test precision {low:.4f} ({result['lowest_test_precision_class']})"
        if low is not None
        else "no test windows"
    )
    for case, summary in result.get("extrapolation", {}).get("speeds", {}).items():
        print(
            f"speed {case} m/s: first detection correct {summary['first_detection_correct']}, "
            f"median delay {summary['median_delay_ms']} ms"
        )
    if "extrapolation" in result:
        s = result["extrapolation"]["other_axis"]["all"]
        print(
            f"other axis: first detection correct {s['first_detection_correct']}, "
            f"median delay {s['median_delay_ms']} ms"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Train the IMU paper's material classifier on an impact dataset (Sec. III-B/C).

Steps: label the dataset's windows (gravity compensation, 4096-sample spectra every 10 samples,
K-means with 24 clusters per experiment; cached as an ``.npz`` next to the model so a rerun skips
it), split by repetition (14 / 3 / 3 of 20), train with Adam (1e-4) and early stopping on the
validation loss, save weights and feature settings together.

The shipped default model (``detection/weights/spectrum_panda.pt``) is made by::

    impactgym-dataset --config scripts/configs/spectrum_train.toml
    python -m scripts.train_spectrum --dataset spectrum_train.h5 --labelling kmeans_spectrum \
        --no-class-weights --max-epochs 600 --out detection/weights/spectrum_panda.pt

(``--labelling onset`` labels the windows that hold each contact's start instead; no such model
is shipped.)

Example with tiny settings::

    python -m scripts.train_spectrum --dataset small.h5 --out /tmp/model.pt --patience 5 --json
"""

from __future__ import annotations

import os

# One BLAS thread per process: labelling runs one process per core, and threads only contend
# (measured: two workers with default threads spent half their time in the kernel). Set before numpy loads.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from detection.features import SpectrumSettings
from detection.labelling import LABELLINGS
from detection.model import TrainingSettings, save_model, train_classifier
from detection.training import TrainingSet, build_training_set, provenance

__all__ = ["main", "train"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="train_spectrum", description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", required=True, help="HDF5 file written by impactgym-dataset")
    p.add_argument("--out", default="spectrum_model.pt", help="model file to write (default spectrum_model.pt)")
    p.add_argument("--labels", default=None, help="labelled-window cache (.npz; default: <out>.labels.npz)")
    p.add_argument("--relabel", action="store_true", help="ignore an existing label cache")
    p.add_argument("--max-freq", type=float, default=512.0, help="highest feature frequency, Hz (default 512)")
    p.add_argument(
        "--labelling",
        choices=LABELLINGS,
        default="kmeans",
        help="kmeans: the paper's unsupervised labelling, the collision cluster being the one with the "
        "highest mean acceleration magnitude (default); kmeans_spectrum: the same K-means, ranked by "
        "the mean amplitude of the clusters' spectra; contact: every window holding true contact; "
        "onset: the windows holding the true contact's start",
    )
    p.add_argument("--clusters", type=int, default=24, help="K-means clusters per experiment (default 24)")
    p.add_argument("--split", default="14,3,3", help="repetitions for train,val,test (default 14,3,3 of 20)")
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--eval-every", type=int, default=200, help="minibatches per early-stopping step (default 200)")
    p.add_argument("--patience", type=int, default=200, help="early-stopping steps without improvement (200)")
    p.add_argument("--max-epochs", type=int, default=200)
    p.add_argument("--max-seconds", type=float, default=None, help="wall-clock cap on training")
    p.add_argument("--learning-rate", type=float, default=1e-4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--no-class-weights",
        action="store_true",
        help="plain cross-entropy, as the paper (default: classes weighted by their inverse frequency)",
    )
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="labelling processes (default: all)")
    p.add_argument("--json", action="store_true", help="print one JSON object with the outcome")
    return p


def _split(text: str) -> tuple[int, int, int]:
    try:
        parts = tuple(int(v) for v in text.split(","))
    except ValueError:
        parts = ()
    if len(parts) != 3:
        raise SystemExit(f"--split must be three integers train,val,test (e.g. 14,3,3), got {text!r}")
    return parts  # type: ignore[return-value]


def train(args: argparse.Namespace, log: Any = None) -> dict[str, Any]:
    """Label (or load the cache), train, save; the summary."""
    out = Path(args.out)
    cache = Path(args.labels) if args.labels else out.with_suffix(".labels.npz")
    settings = SpectrumSettings(max_freq_hz=args.max_freq)
    data = None
    if cache.is_file() and not args.relabel:
        data = TrainingSet.load(cache)
        wanted = provenance(
            args.dataset, n_clusters=args.clusters, split=_split(args.split), seed=args.seed, labelling=args.labelling
        )
        if data.settings != settings or data.provenance != wanted:
            if log:
                log(f"{cache} was labelled from other data or settings ({data.provenance}); relabelling")
            data = None
    if data is None:
        progress = None
        if log:
            progress = lambda done, total: (done % 50 == 0 or done == total) and log(f"labelled {done}/{total}")
        data = build_training_set(
            args.dataset,
            settings,
            seed=args.seed,
            n_clusters=args.clusters,
            split=_split(args.split),
            labelling=args.labelling,
            workers=args.workers,
            progress=progress,
        )
        data.save(cache)
    x_train, y_train = data.part("train")
    x_val, y_val = data.part("val")
    training = TrainingSettings(
        learning_rate=args.learning_rate,
        batch_size=args.batch_size,
        eval_every_batches=args.eval_every,
        patience=args.patience,
        max_epochs=args.max_epochs,
        seed=args.seed,
        max_seconds=args.max_seconds,
        class_weights=not args.no_class_weights,
    )
    model = train_classifier(x_train, y_train, x_val, y_val, settings=settings, training=training, log=log)
    counts = {c: int(np.sum(data.labels == i)) for i, c in enumerate(data.classes)}
    model.metadata.update(
        {
            "dataset": Path(args.dataset).name,
            "labels": cache.name,
            "n_experiments": len(data.experiments),
            "windows_per_class": counts,
            "clusters": args.clusters,
            "labelling": args.labelling,
            "class_weights": not args.no_class_weights,
            "split": list(_split(args.split)),
            "seed": args.seed,
            "max_epochs": args.max_epochs,
            "max_seconds": args.max_seconds,
        }
    )
    save_model(model, out)
    return {"model": str(out), "labels": str(cache), **model.metadata}


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    log = None if args.json else (lambda msg: print(msg, file=sys.stderr, flush=True))
    summary = train(args, log)
    if args.json:
        print(json.dumps(summary))
    else:
        t = summary["training"]
        print(
            f"saved {summary['model']}: {summary['n_experiments']} experiments, {t['n_train']} training windows, "
            f"best validation loss {t['best_val_loss']:.4f} after {t['batches']} batches ({t['seconds']} s)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

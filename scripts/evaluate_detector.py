"""Score a streaming detector on protocol impacts off the training grid (docs/contact_detection.md).

A command line over :mod:`detection.detector_evaluation`: first_detection_accuracy,
majority_accuracy, false detections in collision-free runs, the delay per material, the paper's
Fig. 12 (hand speeds), the model's per-class test precision (from its metadata) and the cost of
one update (``--benchmark``)::

    python -m scripts.evaluate_detector --json                          # detection.default_detector()
    python -m scripts.evaluate_detector --model m.pt --recordings rec/ --json
    python -m scripts.evaluate_detector --detector spectrum --json      # the paper's model on contact events
    python -m scripts.evaluate_detector --seeds 7101,7102 --start-nm 1 --margins default=20,metal=5 --json
    python -m scripts.evaluate_detector --dataset grid.h5 --part val --ring-period-s 0.08 --min-gap-s 0.2 --json

The last scores other decision settings on other seeds: the shipped model's settings were chosen
so, on seeds 7101 and 7102 (``detection.fused_training.SHIPPED_DECISION``), and are scored on the
default seeds.

Recordings of the scenes are kept under ``--recordings`` (default: none kept) and reused.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    p = argparse.ArgumentParser(prog="evaluate_detector", description=__doc__.splitlines()[0])
    p.add_argument("--model", default=None, help="fused model file (default: the shipped one)")
    p.add_argument(
        "--detector",
        choices=("default", "spectrum"),
        default="default",
        help="default: the fused classifier on contact events; spectrum: the paper's shipped model on contact events",
    )
    p.add_argument("--recordings", default=None, help="folder to keep and reuse the scene recordings in")
    p.add_argument("--seeds", default="7001,7002", help="comma-separated reset seeds of the off-grid scenes")
    p.add_argument("--workers", type=int, default=1, help="recording processes (default 1)")
    p.add_argument("--start-nm", type=float, default=None, help="contact-event start, Nm (default: the model's)")
    p.add_argument(
        "--ring-period-s",
        type=float,
        default=None,
        help="period the contact's end test averages the residual over, s (0: the raw residual; default: the model's)",
    )
    p.add_argument("--min-gap-s", type=float, default=None, help="gap before a contact ends, s (default: the model's)")
    p.add_argument("--margins", default=None, help="decision table, e.g. default=20,metal=5 (default: the model's)")
    p.add_argument(
        "--dataset",
        default=None,
        help="the model's training dataset (HDF5): also stream the detector over its test split and score what it "
        "reports at each labelled test window (deployed_test_precision)",
    )
    p.add_argument(
        "--part",
        choices=("test", "val"),
        default="test",
        help="with --dataset: the split scored (val: the one to choose settings on; default test)",
    )
    p.add_argument("--benchmark", action="store_true", help="also time one update per step (us)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    try:
        seeds = tuple(int(s) for s in args.seeds.split(",") if s.strip())
    except ValueError:
        p.error(f"--seeds takes comma-separated integers, got {args.seeds!r}")
    if args.dataset is not None and args.detector != "default":
        p.error("--dataset scores the fused model's test windows: it needs --detector default")

    from detection.contact import ContactDetector, SpectrumEvidence, default_detector
    from detection.decision import DecisionSettings, decision_from_text
    from detection.events import ContactEventSettings

    given = {
        k: v
        for k, v in (("start_nm", args.start_nm), ("ring_period_s", args.ring_period_s), ("min_gap_s", args.min_gap_s))
        if v is not None
    }
    try:
        decision = None if args.margins is None else DecisionSettings(**decision_from_text(args.margins))
        events = None
        if given:  # the given fields over the model's own settings
            base = default_detector("panda", model=args.model).events.settings if args.detector == "default" else None
            events = replace(base, **given) if base is not None else ContactEventSettings(**given)
    except ValueError as exc:
        p.error(str(exc))
    from detection.detector_evaluation import (
        benchmark_cycle,
        fig12_scenes,
        free_scenes,
        off_grid_scenes,
        record_scenes,
        score_recordings,
    )
    from detection.spectrum import SpectrumDetector

    def make():
        if args.detector == "spectrum":
            return ContactDetector(SpectrumEvidence(SpectrumDetector.pretrained()), events=events, decision=decision)
        return default_detector("panda", model=args.model, decision=decision, events=events)

    scenes = off_grid_scenes(seeds) + free_scenes(seeds) + fig12_scenes(seeds[:1])
    recs = record_scenes(scenes, out=args.recordings, workers=args.workers)
    det = make()
    out = score_recordings(det, recs)
    model = getattr(getattr(det.classifier, "model", None), "metadata", None) or getattr(
        getattr(getattr(det.classifier, "detector", None), "model", None), "metadata", {}
    )
    precision = model.get("test_precision") if isinstance(model, dict) else None
    out["test_precision"] = precision
    if precision:
        out["lowest_test_precision"] = min(v for v in precision.values() if v is not None)
    given = model.get("test_precision_given_contact") if isinstance(model, dict) else None
    out["test_precision_given_contact"] = given
    if given:
        out["lowest_test_precision_given_contact"] = min(v for v in given.values() if v is not None)
    if args.dataset is not None:
        from detection.contact import DEFAULT_MODELS
        from detection.fused_training import deployed_summary, deployed_test_precision

        shipped = Path(__file__).resolve().parents[1] / "detection" / "weights" / DEFAULT_MODELS["panda"]
        path = args.model or str(shipped)
        deployed = deployed_test_precision(
            args.dataset, path, decision=decision, events=events, part=args.part, workers=args.workers
        )
        out.update(deployed_summary(deployed))
        out["deployed"] = deployed
    out["decision"] = det.decision.to_dict()
    out["events"] = asdict(det.events.settings)
    out["detector"] = args.detector
    if args.benchmark and recs:
        out["cycle"] = benchmark_cycle(det, recs[0])
    if args.json:
        print(json.dumps(out))
    else:
        for key in ("first_detection_accuracy", "majority_accuracy", "false_detections", "fig12_holds"):
            print(f"{key}: {out.get(key)}", file=sys.stdout)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

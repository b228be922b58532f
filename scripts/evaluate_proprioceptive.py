"""The fuzzy/time-series paper's evaluation on ``ImpactGym/SingleJointSine-v0``: Tab. 1, Figs. 7-9.

Records the training chirps (contact-free and touched) and the constant-velocity evaluation runs
(one collision each at 0.5 and 1.0 rad/s; ``--free-eval-s`` contact-free at each speed), trains
the Takagi-Sugeno system, the externally-dependent AR model and the momentum observer (exact and
with model error), scores them as the paper does, and cross-validates the torque-window classifier
on ImpactProtocol-v0 impact windows (:mod:`detection.proprioceptive_evaluation`).

Usage::

    python -m scripts.evaluate_proprioceptive --json --out results/proprioceptive

The JSON object: ``table`` (per method ``threshold_nm``, ``detection_time_ms`` and ``detected`` at
each speed, ``force_sensor_at_threshold_ms``: when the force sensor's own torque reached the
threshold, ``lag_ms``: the detection time less that, ``joint_torque_moved_by_threshold_ms``: when
joint 1's torque sensor had moved by the threshold, ``false_alarms_before_collision``),
``paper_table`` (Tab. 1), ``false_alarms_per_min``, ``peak_false_torque_accel_nm``,
``model_error_pct``, ``ar_order`` (with the BIC's own choice), ``bed`` (touch kind, feed-forward,
AR criterion and evaluation, the structure with its ``instance_seed``, and with ``--mesh-regressors`` the
extension's settings; its rows ``fuzzy_mesh`` and ``time_series_mesh`` join ``table`` and ``ar_order_mesh``
the JSON), ``observer_gains`` (each observer's ``K_O`` and the training-run
table it was chosen from), ``fuzzy_training`` (the kept epoch, and the least-loss one beside it),
``collisions`` (onset, peak, rise rate), ``impact_detection_time_ms``
and ``impact_collisions`` (the same detectors on one ISO/TS 15066 transient contact per speed),
``torque_window_classifier`` (``accuracy``, folds, windows), ``plots``, ``wall_time_s``.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from detection.observer import ModelMismatch
from detection.proprioceptive_evaluation import EvaluationSettings, evaluate, save_plots


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="evaluate_proprioceptive", description=__doc__.split("\n\n")[0])
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--out", default=None, help="directory for the Figs. 7-9 plots (none without it)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--train-s", type=float, default=70.0, help="each training run's length, s")
    p.add_argument("--free-eval-s", type=float, default=60.0, help="contact-free evaluation per speed, s")
    p.add_argument("--speeds", type=float, nargs="+", default=[0.5, 1.0], help="evaluation speeds, rad/s")
    p.add_argument("--mass-error-pct", type=float, default=25.0)
    p.add_argument("--inertia-error-pct", type=float, default=25.0)
    p.add_argument("--friction-error-pct", type=float, default=-30.0)
    p.add_argument(
        "--observer-gain",
        type=float,
        default=None,
        help="the observers' K_O, 1/s (default: each chosen on the training runs from 25, 50, 100, 200)",
    )
    p.add_argument("--fuzzy-epochs", type=int, default=30)
    p.add_argument(
        "--fuzzy-epoch-selection",
        choices=("loss", "detection"),
        default="loss",
        help="the fuzzy epoch kept: the least squared error, or the one detecting the training touches soonest",
    )
    p.add_argument(
        "--ar-order", type=int, nargs=2, default=None, metavar=("NA", "PA"), help="fixed AR orders (default: BIC)"
    )
    p.add_argument(
        "--ar-criterion", choices=("held_out", "bic"), default="held_out", help="how the AR orders are chosen"
    )
    p.add_argument(
        "--ar-per-block",
        action="store_true",
        help="the AR model once per completed 10 ms block (default: at every sample, on the block ending there)",
    )
    p.add_argument("--touch", choices=("push", "impact"), default="push", help="the hand's touches (the paper's: push)")
    p.add_argument(
        "--no-feedforward", action="store_true", help="no M(q) ddq_ref feed-forward in the position controller"
    )
    p.add_argument(
        "--no-other-touch", action="store_true", help="skip the detection times on collisions of the other touch kind"
    )
    p.add_argument(
        "--threshold-rule",
        choices=("max", "extreme_value"),
        default="max",
        help="max: the paper's (largest contact-free training error); extreme_value: that times the Gaussian "
        "extreme-value factor for --operation-h hours (a deviation; the paper's figures are reported beside)",
    )
    p.add_argument(
        "--training-pairs",
        type=int,
        default=2,
        help="pairs of training runs (contact-free, touched); 1: the paper's; 2 (default) or more: a deviation, "
        "every threshold the largest error over all the contact-free runs",
    )
    p.add_argument("--operation-h", type=float, default=8.0, help="hours the extreme_value threshold is to bound")
    p.add_argument("--windows-per-material", type=int, default=15, help="ImpactProtocol impacts per material (0: skip)")
    p.add_argument(
        "--structure",
        type=json.loads,
        default=None,
        help="the envs' structure kwarg as JSON, e.g. '{\"gear_error\": false}' (default: the gears' error on)",
    )
    p.add_argument(
        "--instance-seed",
        type=int,
        default=None,
        help="one robot instance: every episode's structural frequencies and gears from this seed (the "
        "structure's instance_seed; default: drawn per episode)",
    )
    p.add_argument(
        "--mesh-regressors",
        action="store_true",
        help="also score fuzzy_mesh and time_series_mesh: the learned models with the gears' mesh harmonics as "
        "regressors (an extension beyond the paper)",
    )
    p.add_argument("--mesh-harmonics", type=int, nargs="+", default=[2], help="harmonics h of N q (default: 2)")
    p.add_argument("--mesh-lags", type=int, default=6, help="the ARX's lags of each mesh regressor (100 Hz)")
    p.add_argument("--mesh-speed-order", type=int, default=6, help="the ARX's mesh coefficients' order in the speed")
    p.add_argument(
        "--fuzzy-mesh-speed-order", type=int, default=0, help="the fuzzy mesh regressors' order in the speed"
    )
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    structure = args.structure
    if args.instance_seed is not None:
        if structure is not None and not isinstance(structure, dict):
            print(f"evaluate_proprioceptive: --structure must be a JSON object, got {structure!r}", file=sys.stderr)
            return 2
        given = (structure or {}).get("instance_seed")
        if given is not None and given != args.instance_seed:
            print(
                f"evaluate_proprioceptive: --instance-seed {args.instance_seed} and --structure's instance_seed "
                f"{given!r} disagree; give one",
                file=sys.stderr,
            )
            return 2
        structure = {**(structure or {}), "instance_seed": args.instance_seed}
    try:
        settings = EvaluationSettings(
            seed=args.seed,
            train_s=args.train_s,
            training_pairs=args.training_pairs,
            free_eval_s=args.free_eval_s,
            speeds_radps=tuple(args.speeds),
            model_error=ModelMismatch(
                mass_pct=args.mass_error_pct, inertia_pct=args.inertia_error_pct, friction_pct=args.friction_error_pct
            ),
            observer_gain_per_s=args.observer_gain,
            fuzzy_epochs=args.fuzzy_epochs,
            fuzzy_epoch_selection=args.fuzzy_epoch_selection,
            ar_order=None if args.ar_order is None else tuple(args.ar_order),
            ar_criterion=args.ar_criterion,
            ar_every_sample=not args.ar_per_block,
            touch=args.touch,
            feedforward=not args.no_feedforward,
            impact_collisions=not args.no_other_touch,
            threshold_rule=args.threshold_rule,
            operation_h=args.operation_h,
            windows_per_material=args.windows_per_material,
            structure=structure,
            mesh_regressors=args.mesh_regressors,
            mesh_harmonics=tuple(args.mesh_harmonics),
            mesh_lags=args.mesh_lags,
            mesh_speed_order=args.mesh_speed_order,
            fuzzy_mesh_speed_order=args.fuzzy_mesh_speed_order,
        )
    except ValueError as err:
        print(f"evaluate_proprioceptive: {err}", file=sys.stderr)
        return 2

    def log(message: str) -> None:
        if not args.quiet:
            print(message, file=sys.stderr, flush=True)

    result = evaluate(settings, log=log)
    plots = save_plots(result, args.out) if args.out else []
    public: dict[str, Any] = {k: v for k, v in result.items() if not k.startswith("_")}
    public["plots"] = plots
    if args.json:
        print(json.dumps(public, indent=2))
    else:
        for method, row in public["table"].items():
            times = ", ".join(f"{k} rad/s: {v} ms" for k, v in row["detection_time_ms"].items())
            alarms = public["false_alarms_per_min"][method]["all"]
            print(f"{method:18s} threshold {row['threshold_nm']:.3f} Nm; {times}; {alarms:.2f} false alarms/min")
        print(f"torque-window classifier: {public['torque_window_classifier']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""scripts.evaluate_proprioceptive: a tiny end-to-end run through main()."""

from __future__ import annotations

import json
from dataclasses import asdict

import pytest

from envs.world.structure import StructureSpec
from scripts.evaluate_proprioceptive import main

METHODS = ("fuzzy", "time_series", "model_based", "model_based_exact")


def test_tiny_run_writes_json_and_plots(tmp_path, capsys):
    rc = main(
        [
            "--json",
            "--quiet",
            "--out",
            str(tmp_path),
            "--train-s",
            "3",
            "--free-eval-s",
            "1",
            "--speeds",
            "1.0",
            "--fuzzy-epochs",
            "2",
            "--ar-order",
            "4",
            "2",
            "--windows-per-material",
            "0",
            "--threshold-rule",
            "extreme_value",
            "--structure",
            '{"gear_error": false}',
            "--instance-seed",
            "3",
            "--mesh-regressors",
            "--mesh-lags",
            "2",
            "--mesh-speed-order",
            "1",
        ]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["table"]) == set(METHODS) | {"fuzzy_mesh", "time_series_mesh"}  # the extension's rows beside
    for method in ("fuzzy_mesh", "time_series_mesh"):
        assert out["table"][method]["threshold_nm"] > 0.0 and method in out["false_alarms_per_min"]
        assert out["paper_rule"][method]["threshold_nm"] > 0.0
    assert (out["ar_order_mesh"]["na"], out["ar_order_mesh"]["pa"]) == (4, 2)
    for method in METHODS:
        row = out["table"][method]
        assert row["threshold_nm"] > 0.0
        assert set(row["detection_time_ms"]) == {"1.0"}
        assert set(out["false_alarms_per_min"][method]["per_speed"]) == {"1.0"}
        assert set(out["impact_detection_time_ms"][method]) == {"1.0"}
        floor, lag = row["force_sensor_at_threshold_ms"]["1.0"], row["lag_ms"]["1.0"]
        dt = row["detection_time_ms"]["1.0"]
        assert lag is None or lag == pytest.approx(dt - floor, abs=0.11)  # the detector's part of its time
        assert "1.0" in row["joint_torque_moved_by_threshold_ms"]
    for name in ("model_based", "model_based_exact"):  # each observer's K_O, chosen on the training runs
        gains = out["observer_gains"][name]
        assert gains["chosen_by"] == "training touches"
        assert gains["gain_per_s"] in [c["gain_per_s"] for c in gains["candidates"]]
    assert set(out["peak_false_torque_accel_nm"]) >= {"model_based", "model_based_exact", "fuzzy"}
    assert out["model_error_part_accel_nm"] >= 0.0
    assert set(out["table"]["model_based_exact"]["filter_on_ramp_ms"]) == {"1.0"}
    # two training pairs by default; every threshold the paper's (largest contact-free error) times one factor
    assert out["training_pairs"] == 2 and out["training_samples"] == 4 * 3 * 500
    rule = out["threshold_rule"]
    assert rule["rule"] == "extreme_value" and rule["operation_h"] == 8.0 and rule["factor"] > 1.0
    for method in METHODS:
        paper = out["paper_rule"][method]
        assert out["table"][method]["threshold_nm"] == pytest.approx(rule["factor"] * paper["threshold_nm"], rel=1e-9)
        assert set(paper["detection_time_ms"]) == {"1.0"} and paper["false_alarms_per_min"] >= 0.0
    assert out["model_error_pct"] == {"mass": 25.0, "inertia": 25.0, "friction": -30.0}
    bed = dict(out["bed"])
    assert bed.pop("structure") == json.loads(json.dumps(asdict(StructureSpec(gear_error=False, instance_seed=3))))
    assert bed.pop("mesh_regressors") == {
        "gear_ratio": 160.0,  # the iiwa's datasheet ratio
        "harmonics": [2],
        "ar_lags": 2,
        "ar_speed_order": 1,
        "fuzzy_speed_order": 0,
    }
    assert bed == {"touch": "push", "feedforward": True, "ar_criterion": "held_out", "ar_every_sample": True}
    assert out["ar_order"]["criterion"] == "fixed" and (out["ar_order"]["na"], out["ar_order"]["pa"]) == (4, 2)
    assert set(out["impact_collisions"]) == {"impact_1.0"}
    assert out["collisions"]["eval_1.0"]["peak_tau_ext_nm"] > 0.0  # a push touched the arm
    assert out["torque_window_classifier"] == {"skipped": True}
    assert {p.split("/")[-1] for p in out["plots"]} == {
        "fig7_ar_training.png",
        "fig8_fuzzy_model.png",
        "fig9_time_series.png",
        "fig_onset.png",
    }
    assert all((tmp_path / p.split("/")[-1]).stat().st_size > 1000 for p in out["plots"])


def test_bad_settings_exit_2(capsys):
    assert main(["--speeds", "3.0", "--quiet"]) == 2
    assert "speeds_radps" in capsys.readouterr().err

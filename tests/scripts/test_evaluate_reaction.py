"""The reaction evaluation through its main() (three short episodes), its figures on made-up results,
and its option checks."""

from __future__ import annotations

import dataclasses
import json

import pytest

from scripts import evaluate_reaction
from scripts.reaction_run import EpisodeResult


def test_three_episodes_give_every_figure_in_range(capsys) -> None:
    argv = ["--episodes", "3", "--json", "--workers", "1", "--seed", "1", "--scenes", "human,free"]
    assert evaluate_reaction.main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == 3 and set(out["scenes"]) == {"human", "free"}  # seed 1 draws human, free, human
    assert out["model"] == "pretrained" and out["fallback_model"] == "spectrum_panda_onset.pt"
    assert 0.0 <= out["success_rate"] <= 1.0 and 0.0 <= out["correct_strategy_rate"] <= 1.0
    assert out["human_contacts"] == 2 and 0 <= out["human_contacts_below_iso_transient_limit"] <= 2
    assert out["median_stop_time_ms"] is None or 0.0 < out["median_stop_time_ms"] < 2500.0
    human = out["scenes"]["human"]
    assert human["episodes"] == 2 and sum(human["strategy_counts"].values()) == 2
    assert set(human["materials"]) <= {"lower_arm", "hand"} and human["expected_strategy"] == ["retract", "stop"]
    assert out["scenes"]["free"]["expected_strategy"] == ["none"] and out["episode_s"]["human"] == 2.5
    assert set(out["targets"]) == {"correct_strategy_rate", "human_contacts_below_iso_transient_limit", "success_rate"}
    assert all(t["pass"] in (True, False) for t in out["targets"].values())
    assert isinstance(out["all_targets_pass"], bool) and isinstance(out["failures"], list)


def _result(scene: str, **kw) -> EpisodeResult:
    base = {
        "scene": scene,
        "material": {"packaging": "foam", "closed_box": "wood", "human": "hand", "free": "none"}[scene],
        "episode": {"scene": scene, "seed": 0},
        "onset_s": None if scene == "free" else 0.67,
        "first_detection": None,
        "first_detection_s": None,
        "first_detection_confidence": None,
        "detection_labels": (),
        "first_strategy": None,
        "strategy_started_s": None,
        "reaction_latency_s": None,
        "detection_latency_s": None,
        "strategies": (),
        "final_strategy": None,
        "final_state": None,
        "tries": None,
        "lid_angle_rad": None,
        "peak_force_n": 0.0,
        "body_peak_force_n": 0.0,
        "iso_limit_n": 280.0 if scene == "human" else None,
        "stop_time_s": None,
        "success": False,
        "success_possible": scene != "human",
        "outcome": "timeout",
        "error": None,
        "end_s": 1.0,
        "wall_s": 0.1,
    }
    return EpisodeResult(**{**base, **kw})


def test_the_ground_truth_stand_in_meets_the_targets_on_a_packaging_episode(capsys) -> None:
    # The reaction and the task alone: with the true material the Retry gets the item placed.
    argv = ["--episodes", "1", "--json", "--workers", "1", "--scenes", "packaging", "--model", "oracle"]
    assert evaluate_reaction.main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["model"] == "oracle" and out["correct_strategy_rate"] == 1.0 and out["success_rate"] == 1.0
    assert out["fallback_model"] is None


def test_the_figures_of_made_up_results() -> None:
    retry = {"first_strategy": "retry", "first_detection": "foam", "reaction_latency_s": 0.02}
    results = [
        _result("packaging", **retry, strategies=("retry",), success=True, outcome="placed"),
        _result("packaging", **retry, strategies=("retry", "retract"), first_detection_s=0.41),  # before the onset
        _result("closed_box", first_strategy="retract", first_detection="hand", strategies=("retract",)),
        _result("human", first_strategy="retract", body_peak_force_n=40.0, stop_time_s=0.3, reaction_latency_s=0.03),
        _result("human", first_strategy="stop", body_peak_force_n=300.0, stop_time_s=0.5, reaction_latency_s=0.05),
        _result("free", success=True, outcome="placed"),
    ]
    out = evaluate_reaction.summarize(results)
    assert out["success_rate"] == pytest.approx(2 / 4) and out["correct_strategy_rate"] == pytest.approx(5 / 6)
    assert out["human_contacts"] == 2 and out["human_contacts_below_iso_transient_limit"] == 1
    assert out["median_stop_time_ms"] == pytest.approx(400.0)
    assert out["scenes"]["human"]["median_reaction_latency_ms"] == pytest.approx(40.0)
    assert out["scenes"]["packaging"]["strategy_counts"] == {"retry": 2}
    assert out["scenes"]["closed_box"]["detection_labels_by_material"] == {"wood": {"hand": 1}}
    assert out["scenes"]["packaging"]["strategy_sequences"] == {"retry": 1, "retry > retract": 1}
    assert out["scenes"]["packaging"]["detections_before_contact"] == 1
    targets = out["targets"]
    assert [targets[k]["pass"] for k in sorted(targets)] == [False, False, False] and not out["all_targets_pass"]
    assert [f["scene"] for f in out["failures"]] == ["packaging", "closed_box", "human"]
    good = [r for r in results if r.scene in ("human", "free")][:1] + [dataclasses.replace(results[0])]
    assert evaluate_reaction.summarize(good)["all_targets_pass"]
    no_human = evaluate_reaction.summarize([results[-1]])
    assert no_human["targets"]["human_contacts_below_iso_transient_limit"]["pass"] is None


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--episodes", "0"], "--episodes must be at least 1, got 0"),
        (["--workers", "0"], "--workers must be at least 1, got 0"),
        (["--seed", "-2"], "--seed must be non-negative, got -2"),
        (["--scenes", "human,attic"], "unknown scene 'attic'; allowed: packaging, closed_box, human, free"),
        (["--model", "/nonexistent/model.pt"], "no model file at /nonexistent/model.pt"),
        (["--episodes", "two"], "invalid int value: 'two'"),
    ],
)
def test_bad_options_are_refused(capsys, argv: list[str], message: str) -> None:
    with pytest.raises(SystemExit) as exc:
        evaluate_reaction.main(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_the_shipped_detector_speaks_through_the_contact_gate() -> None:
    from detection import ContactGate, MomentumObserver, SpectrumDetector
    from scripts.reaction_run import (
        GATE_FALLBACK_AFTER_S,
        GATE_THRESHOLD_NM,
        GATE_UNKNOWN_AFTER_S,
        GATE_WINDOW_S,
        GroundTruthDetector,
        load_detector,
    )

    gated = load_detector(None)
    assert isinstance(gated, ContactGate) and isinstance(gated.classifier, SpectrumDetector)
    assert isinstance(gated.observer, MomentumObserver) and gated.window_s == GATE_WINDOW_S
    assert set(gated.observer.threshold_nm) == {GATE_THRESHOLD_NM}
    assert gated.priority_labels == {"hand", "lower_arm", "upper_arm"} and gated.priority_level == 0.5
    assert gated.unknown_after_s == GATE_UNKNOWN_AFTER_S
    # The fallback for contacts the shipped model cannot name: the onset model, trusted with foam.
    fb = gated.fallback
    assert isinstance(fb, SpectrumDetector) and fb.model.metadata["labelling"] == "onset"
    assert fb.confidence == "given_collision" and fb.confirm_cycles == gated.classifier.confirm_cycles
    assert gated.fallback_labels == {"foam"} and gated.fallback_after_s == GATE_FALLBACK_AFTER_S == 0.2
    assert load_detector(None, fallback=False).fallback is None
    assert gated.classifier.class_confirm_cycles == {"plastic": 50}  # a lower arm's start reads plastic
    assert isinstance(load_detector(None, gate=False), SpectrumDetector)
    assert isinstance(load_detector("oracle"), GroundTruthDetector)

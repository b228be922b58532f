"""Scoring reaction episodes (reaction.evaluation) on made-up results whose figures are known."""

from __future__ import annotations

import dataclasses

import pytest

from reaction.episode import EpisodeResult
from reaction.evaluation import draw_episodes, summarize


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
    out = summarize(results)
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
    assert summarize(good)["all_targets_pass"]
    no_human = summarize([results[-1]])
    assert no_human["targets"]["human_contacts_below_iso_transient_limit"]["pass"] is None


def test_episodes_are_drawn_from_the_seed_alone() -> None:
    drawn = draw_episodes(20, 3, ("human", "free"))
    assert drawn == draw_episodes(20, 3, ("human", "free")) and drawn != draw_episodes(20, 4, ("human", "free"))
    assert {scene for scene, _ in drawn} == {"human", "free"} and all(0 <= seed < 2**31 for _, seed in drawn)

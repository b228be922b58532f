"""The demo's detector stack (reaction.episode.load_detector) and one scored episode of it."""

from __future__ import annotations

import math

import pytest

from reaction.episode import EPISODE_S, check_scenes, load_detector, make_env, run_episode


def test_the_shipped_detector_speaks_through_the_contact_gate() -> None:
    from detection import ContactGate, MomentumObserver, SpectrumDetector
    from reaction.episode import (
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


def test_scenes_are_checked_by_name() -> None:
    assert check_scenes("human, free,human") == ("human", "free")
    with pytest.raises(ValueError, match="unknown scene 'attic'; allowed: packaging, closed_box, human, free"):
        check_scenes("attic")


def test_a_free_episode_places_the_item_without_a_reaction() -> None:
    with make_env("free", load_detector("oracle")) as env:
        result, trace = run_episode(env, seed=3, trace=True)
    assert result.scene == "free" and result.material == "none" and result.onset_s is None
    assert result.success and result.outcome == "placed" and result.first_strategy is None
    assert result.reaction_latency_s is None and result.strategies == () and 0.0 < result.end_s <= EPISODE_S["free"]
    assert len(trace.step_time_s) == len(trace.detection) == len(trace.reaction) > 0
    times, imu, force = trace.samples()
    assert len(times) == len(imu) == len(force) == 10 * len(trace.step_time_s) and not force.any()
    assert math.isclose(times[-1], trace.step_time_s[-1], abs_tol=1e-9)
    d = result.to_dict()
    assert d["strategies"] == [] and d["episode"]["scene"] == "free"

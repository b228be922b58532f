"""The demo's detector stack (reaction.episode.load_detector) and one scored episode of it."""

from __future__ import annotations

import math

import pytest

from reaction.episode import EPISODE_S, check_scenes, load_detector, make_env, run_episode


def test_the_demo_runs_the_default_detector_and_names_its_alternatives() -> None:
    from detection.contact import ContactDetector, SpectrumEvidence
    from detection.fused import FusedClassifier
    from detection.spectrum import SpectrumDetector
    from reaction.episode import ORACLE, SPECTRUM, GroundTruthDetector

    det = load_detector(None)
    assert isinstance(det, ContactDetector) and isinstance(det.classifier, FusedClassifier)
    meta = det.classifier.model.metadata
    assert det.events.settings.start_nm == meta["events"]["start_nm"]  # the settings saved with the model
    assert det.decision.default_margin_nats == meta["decision"]["default_margin_nats"]
    paper = load_detector(SPECTRUM)
    assert isinstance(paper.classifier, SpectrumEvidence) and isinstance(paper.classifier.detector, SpectrumDetector)
    assert isinstance(load_detector(ORACLE), GroundTruthDetector)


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

"""The reaction evaluation through its main() (three short episodes, one with the ground-truth stand-in)
and its option checks; its figures are tested in tests/reaction/test_reaction_evaluation.py."""

from __future__ import annotations

import json

import pytest

from scripts import evaluate_reaction


def test_three_episodes_give_every_figure_in_range(capsys) -> None:
    argv = ["--episodes", "3", "--json", "--workers", "1", "--seed", "1", "--scenes", "human,free"]
    assert evaluate_reaction.main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == 3 and set(out["scenes"]) == {"human", "free"}  # seed 1 draws human, free, human
    assert out["model"] == "pretrained" and "fallback_model" not in out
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


def test_the_ground_truth_stand_in_meets_the_targets_on_a_packaging_episode(capsys) -> None:
    # The reaction and the task alone: with the true material the Retry gets the item placed.
    argv = ["--episodes", "1", "--json", "--workers", "1", "--scenes", "packaging", "--model", "oracle"]
    assert evaluate_reaction.main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["model"] == "oracle" and out["correct_strategy_rate"] == 1.0 and out["success_rate"] == 1.0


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

"""The arbiter's pure rules: which detection goes to which strategy."""

from __future__ import annotations

import pytest

from envs.contract import COLLISION, Detection
from reaction.arbiter import IGNORE, NONE, NOTIFY, OFFER, PREEMPT, START, Arbiter, Decision
from reaction.policy import ReactionPolicy


def det(label: str, confidence: float = 0.9) -> Detection:
    return Detection(time_s=0.1, label=label, confidence=confidence)


ARB = Arbiter(ReactionPolicy())


def test_only_an_onset_is_decided():
    assert ARB.decide(None, previous_label=None, running=None) == Decision(action=NONE)
    assert ARB.decide(det("foam"), previous_label="foam", running=None) == Decision(action=NONE)  # a held report
    assert ARB.decide(det("foam"), previous_label="wood", running=None).action == START


@pytest.mark.parametrize(
    ("label", "strategy"),
    [("foam", "retry"), ("cardboard", "retry"), ("wood", "open_lid"), ("plastic", "open_lid"), ("metal", "open_lid")]
    + [("hand", "retract"), ("lower_arm", "retract"), ("upper_arm", "retract"), (COLLISION, "stop")],
)
def test_with_nothing_running_the_policys_strategy_starts(label, strategy):
    assert ARB.decide(det(label), previous_label=None, running=None) == Decision(action=START, strategy=strategy)


def test_a_low_confidence_detection_starts_the_policys_stop():
    assert ARB.decide(det("wood", 0.3), previous_label=None, running=None) == Decision(action=START, strategy="stop")


def test_the_running_strategys_own_class_notifies_it_whatever_its_confidence():
    assert ARB.decide(det("cardboard"), previous_label=None, running="retry").action == NOTIFY
    assert ARB.decide(det("foam", 0.2), previous_label=None, running="retry").action == NOTIFY  # low confidence


def test_an_unnamed_contact_is_offered_first_then_preempts_or_is_ignored():
    d = ARB.decide(det(COLLISION), previous_label=None, running="retry")
    assert d == Decision(action=OFFER, otherwise=Decision(action=PREEMPT, strategy="stop"))
    d = ARB.decide(det(COLLISION), previous_label=None, running="retract")
    assert d == Decision(action=OFFER, otherwise=Decision(action=IGNORE))
    # a running Stop is the unknown contact's own strategy: it is notified
    assert ARB.decide(det(COLLISION), previous_label=None, running="stop").action == NOTIFY


def test_a_safety_reaction_preempts_a_task_strategy_and_nothing_preempts_a_safety_reaction():
    assert ARB.decide(det("hand"), previous_label=None, running="open_lid") == Decision(
        action=PREEMPT, strategy="retract"
    )
    assert ARB.decide(det("wood"), previous_label=None, running="retract") == Decision(action=IGNORE)
    assert ARB.decide(det("hand"), previous_label=None, running="stop") == Decision(action=IGNORE)
    assert ARB.decide(det("wood"), previous_label=None, running="retry") == Decision(action=IGNORE)


def test_a_label_the_table_maps_to_nothing_decides_nothing():
    table = dict(ReactionPolicy().table)
    table["metal"] = None
    arb = Arbiter(ReactionPolicy(table=table))
    assert arb.decide(det("metal"), previous_label=None, running=None) == Decision(action=NONE)


def test_decisions_are_checked():
    with pytest.raises(ValueError, match="action"):
        Decision(action="pause")
    with pytest.raises(ValueError, match="strategy"):
        Decision(action=START)
    with pytest.raises(ValueError, match="otherwise"):
        Decision(action=OFFER)
    with pytest.raises(TypeError, match="ReactionPolicy"):
        Arbiter({"foam": "retry"})  # type: ignore[arg-type]

"""The detection -> strategy table: each class, low confidence, unknown labels, no collision, bad tables."""

from __future__ import annotations

import json
import math
import pickle

import pytest

from detection.base import NO_COLLISION, Detection
from reaction import (
    HUMAN_LABELS,
    LID_LABELS,
    RETRY_LABELS,
    Continue,
    OpenLid,
    ReactionPolicy,
    Retract,
    Retry,
    Stop,
    default_table,
)


def _det(label: str, confidence: float = 0.9) -> Detection:
    return Detection(time_s=1.0, label=label, confidence=confidence)


@pytest.mark.parametrize(
    ("label", "kind", "name"),
    [(label, Retract, "retract") for label in HUMAN_LABELS]
    + [(label, Retry, "retry") for label in RETRY_LABELS]
    + [(label, OpenLid, "open_lid") for label in LID_LABELS]
    + [("collision", Stop, "stop"), ("banana", Stop, "stop")],
)
def test_default_table_maps_each_class(label: str, kind: type, name: str) -> None:
    policy = ReactionPolicy()
    assert policy.strategy_name(_det(label)) == name
    chosen = policy.choose(_det(label))
    assert type(chosen) is kind and chosen.state == "idle"


def test_default_stop_is_category_1_and_human_stop_is_configurable() -> None:
    assert ReactionPolicy().choose(_det("collision")).category == 1
    policy = ReactionPolicy(table=default_table(human_strategy="stop"))
    assert all(type(policy.choose(_det(label))) is Stop for label in HUMAN_LABELS)


def test_low_confidence_stops_whatever_the_label_and_the_threshold_is_inclusive() -> None:
    policy = ReactionPolicy(min_confidence=0.6)
    assert policy.strategy_name(_det("foam", 0.59)) == "stop"
    assert policy.strategy_name(_det("hand", 0.2)) == "stop"
    assert policy.strategy_name(_det("foam", 0.6)) == "retry"
    assert ReactionPolicy(min_confidence=0.0).strategy_name(_det("wood", 0.0)) == "open_lid"


def test_no_collision_means_no_reaction_at_any_confidence() -> None:
    policy = ReactionPolicy()
    assert policy.choose(_det(NO_COLLISION, 0.99)) is None
    assert policy.choose(_det(NO_COLLISION, 0.1)) is None


def test_choose_answers_a_fresh_instance_each_time_with_the_prototype_settings() -> None:
    policy = ReactionPolicy(strategies={"retry": Retry(max_tries=2, backoff_m=0.05)})
    a, b = policy.choose(_det("foam")), policy.choose(_det("cardboard"))
    assert a is not b and a is not policy.strategies["retry"]
    assert (a.max_tries, a.backoff_m) == (2, 0.05)


def test_custom_names_and_strategies() -> None:
    policy = ReactionPolicy(
        table={**default_table(), "foam": "stop0", "cardboard": "continue", "wood": None},
        strategies={"stop0": Stop(category=0)},
        unknown_strategy="retract",
    )
    assert policy.choose(_det("foam")).category == 0
    assert type(policy.choose(_det("cardboard"))) is Continue
    assert policy.choose(_det("wood")) is None
    assert type(policy.choose(_det("collision"))) is Retract
    assert type(policy.strategies["retry"]) is Retry  # the defaults stay available


def test_preemptive_set_and_describe() -> None:
    policy = ReactionPolicy()
    assert policy.preempts("stop") and policy.preempts("retract") and not policy.preempts("retry")
    report = policy.describe()
    assert json.loads(json.dumps(report)) == report
    assert report["table"]["hand"] == "retract" and report["table"][NO_COLLISION] is None
    assert report["min_confidence"] == 0.6 and report["preemptive"] == ["retract", "stop"]


def test_the_policy_copies_its_table_and_pickles() -> None:
    table = default_table()
    policy = ReactionPolicy(table=table)
    table["foam"] = "stop"
    assert policy.strategy_name(_det("foam")) == "retry"
    again = pickle.loads(pickle.dumps(policy))
    assert again.describe() == policy.describe() and type(again.choose(_det("wood"))) is OpenLid


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"table": {"foam": "teleport"}}, ValueError, r"table\['foam'\] = 'teleport'.*allowed: \['continue'"),
        ({"table": {NO_COLLISION: "stop"}}, ValueError, "no_collision.*must be None.*'stop'"),
        ({"table": {"": "stop"}}, ValueError, "non-empty"),
        ({"table": [("foam", "stop")]}, TypeError, "mapping"),
        ({"unknown_strategy": None}, ValueError, "unknown_strategy = None"),
        ({"low_confidence_strategy": "panic"}, ValueError, "low_confidence_strategy = 'panic'.*'stop'"),
        ({"min_confidence": 1.5}, ValueError, r"min_confidence.*\[0, 1\].*1.5"),
        ({"min_confidence": -0.1}, ValueError, "-0.1"),
        ({"min_confidence": math.nan}, ValueError, "nan"),
        ({"min_confidence": True}, ValueError, "True"),
        ({"strategies": {"stop": "Stop"}}, TypeError, r"strategies\['stop'\] must be a Strategy"),
        ({"preemptive": frozenset({"jump"})}, ValueError, "preemptive entry = 'jump'"),
        ({"preemptive": "stop"}, ValueError, "set of strategy names"),
    ],
)
def test_bad_policies_are_refused_naming_the_value(kwargs, error, match) -> None:
    with pytest.raises(error, match=match):
        ReactionPolicy(**kwargs)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match=r"human_strategy.*\['retract', 'stop'\].*'hug'"):
        default_table(human_strategy="hug")
    with pytest.raises(TypeError, match="Detection"):
        ReactionPolicy().choose("foam")  # type: ignore[arg-type]

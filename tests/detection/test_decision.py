"""The decision rule's threshold table on synthetic probability streams with known contacts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from detection.decision import DEFAULT_MARGIN_NATS, DecisionSettings, EvidenceRule
from envs.contract import COLLISION

CLASSES = ("no_collision", "foam", "wood", "metal")


def logp(*p: float) -> np.ndarray:
    return np.log(np.asarray(p, dtype=np.float64))


def drive(rule: EvidenceRule, stream: list[np.ndarray | None], *, start: int, end: int | None = None, dt=0.001):
    """Feed one cycle per step; the contact starts at step ``start`` (and its end is seen at ``end``)."""
    out = []
    for i, lp in enumerate(stream):
        t = i * dt
        if i == start:
            rule.start(t, t)
        out.append(rule.update(t, lp))
        if end is not None and i == end:
            rule.end(t, t)
    return out


def test_a_class_is_reported_once_its_lead_reaches_its_margin():
    # each cycle: metal 0.6, wood 0.2, foam 0.1 of the collision probability 0.9: lead log(3) per cycle
    rule = EvidenceRule(DecisionSettings(default_margin_nats=4.0, lookback_s=0.0), classes=CLASSES)
    out = drive(rule, [logp(0.1, 0.09, 0.18, 0.63)] * 20, start=0)
    first = next(i for i, d in enumerate(out) if d is not None)
    assert first == math.ceil(4.0 / math.log(0.63 / 0.18)) - 1  # 4 cycles: 4 x 1.25 nats >= 4
    assert out[first].label == "metal"
    assert out[first].onset_s == 0.0
    assert out[first].confidence == pytest.approx(1 / (1 + math.exp(-4 * math.log(3.5))))
    assert all(d is out[first] for d in out[first:])  # one report object while the winner holds


def test_the_table_gives_each_class_its_own_margin():
    stream = [logp(0.1, 0.09, 0.18, 0.63)] * 40
    plain = drive(EvidenceRule(DecisionSettings(lookback_s=0.0), classes=CLASSES), stream, start=0)
    strict = drive(
        EvidenceRule(DecisionSettings(margins_nats={"metal": 20.0}, lookback_s=0.0), classes=CLASSES), stream, start=0
    )
    first_plain = next(i for i, d in enumerate(plain) if d)
    first_strict = next(i for i, d in enumerate(strict) if d)
    lead = math.log(0.63 / 0.18)
    assert first_plain == math.ceil(DEFAULT_MARGIN_NATS / lead) - 1
    assert first_strict == math.ceil(20.0 / lead) - 1


def test_no_collision_probability_does_not_count_against_the_materials():
    # p(no collision) 0.9 in every cycle: the materials are compared given a collision
    rule = EvidenceRule(DecisionSettings(default_margin_nats=2.0, lookback_s=0.0), classes=CLASSES)
    out = drive(rule, [logp(0.9, 0.01, 0.01, 0.08)] * 5, start=0)
    assert out[0] is not None and out[0].label == "metal"  # log(8) = 2.08 nats in one cycle


def test_an_unnamed_contact_is_reported_unknown_after_the_stated_time():
    rule = EvidenceRule(DecisionSettings(unknown_after_s=0.05, lookback_s=0.0), classes=CLASSES)
    even = logp(0.1, 0.3, 0.3, 0.3)
    out = drive(rule, [even] * 100, start=10)
    first = next(i for i, d in enumerate(out) if d is not None)
    assert first == 60 and out[first].label == COLLISION and out[first].onset_s == pytest.approx(0.010)
    # a material that wins later replaces the unknown report only where revising is asked for
    late = [even] * 70 + [logp(0.1, 0.01, 0.01, 0.88)] * 10
    rule2 = EvidenceRule(DecisionSettings(unknown_after_s=0.05, lookback_s=0.0, revise=True), classes=CLASSES)
    out2 = drive(rule2, late, start=10)
    assert out2[65].label == COLLISION and out2[-1].label == "metal"
    out3 = drive(EvidenceRule(DecisionSettings(unknown_after_s=0.05, lookback_s=0.0), classes=CLASSES), late, start=10)
    assert out3[65].label == COLLISION and out3[-1].label == COLLISION


def test_nothing_is_reported_outside_a_contact_and_the_report_is_held_after_its_end():
    rule = EvidenceRule(DecisionSettings(default_margin_nats=4.0, hold_s=0.02, lookback_s=0.0), classes=CLASSES)
    strong = logp(0.01, 0.01, 0.01, 0.97)
    out = drive(rule, [strong] * 100, start=20, end=40)
    assert all(d is None for d in out[:20])
    assert all(d is not None and d.label == "metal" for d in out[20:61])  # 20 ms after the end is seen
    assert all(d is None for d in out[61:])


def test_the_look_back_counts_cycles_just_before_the_start():
    strong = logp(0.01, 0.01, 0.01, 0.97)
    flat = logp(0.1, 0.3, 0.3, 0.3)
    stream = [flat] * 10 + [strong] * 3 + [flat] * 20
    with_back = drive(EvidenceRule(DecisionSettings(lookback_s=0.003), classes=CLASSES), stream, start=13)
    without = drive(EvidenceRule(DecisionSettings(lookback_s=0.0), classes=CLASSES), stream, start=13)
    assert with_back[13] is not None and with_back[13].label == "metal"  # 3 cycles x 4.5 nats before the start
    assert all(d is None for d in without[13:])


def test_a_new_contact_starts_from_zero_evidence():
    rule = EvidenceRule(DecisionSettings(lookback_s=0.0, hold_s=0.0), classes=CLASSES)
    drive(rule, [logp(0.01, 0.01, 0.01, 0.97)] * 10, start=0, end=9)
    rule.start(1.0, 1.0)
    assert np.all(rule.evidence == 0.0) and rule.report(1.0) is None


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"margins_nats": {"metal": 0.0}}, "margins_nats"),
        ({"margins_nats": {"collision": 1.0}}, "margins_nats keys"),
        ({"margins_nats": [("metal", 1.0)]}, "mapping"),
        ({"default_margin_nats": -1.0}, "default_margin_nats"),
        ({"unknown_after_s": 0.0}, "unknown_after_s"),
        ({"lookback_s": -0.001}, "lookback_s"),
        ({"hold_s": math.nan}, "hold_s"),
        ({"min_probability": 0.0}, "min_probability"),
    ],
)
def test_bad_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DecisionSettings(**kwargs)


def test_the_table_is_frozen_and_checked_against_the_classes():
    s = DecisionSettings(margins_nats={"metal": 2.0})
    with pytest.raises(TypeError):
        s.margins_nats[0] = ("metal", 3.0)  # type: ignore[index]
    assert s.margin("metal") == 2.0 and s.margin("foam") == DEFAULT_MARGIN_NATS
    with pytest.raises(ValueError, match="hand"):
        EvidenceRule(DecisionSettings(margins_nats={"hand": 1.0}), classes=CLASSES)
    with pytest.raises(ValueError, match="no_collision"):
        EvidenceRule(DecisionSettings(), classes=("foam", "metal"))
    assert DecisionSettings(**s.to_dict()) == s


def test_one_contact_keeps_its_material_unless_revising_is_asked_for():
    foam = logp(0.01, 0.97, 0.01, 0.01)
    metal = logp(0.01, 0.01, 0.01, 0.97)
    stream = [foam] * 10 + [metal] * 40
    kept = drive(EvidenceRule(DecisionSettings(default_margin_nats=4.0), classes=CLASSES), stream, start=0)
    assert {d.label for d in kept if d is not None} == {CLASSES[1]}  # the later lead does not replace it
    revised = drive(
        EvidenceRule(DecisionSettings(default_margin_nats=4.0, revise=True), classes=CLASSES), stream, start=0
    )
    assert revised[5].label == CLASSES[1] and revised[-1].label == "metal"
    # the next contact is named afresh
    rule = EvidenceRule(DecisionSettings(default_margin_nats=4.0), classes=CLASSES)
    drive(rule, [foam] * 10, start=0, end=9)
    assert drive(rule, [metal] * 10, start=0)[-1].label == "metal"
    with pytest.raises(ValueError, match="revise"):
        DecisionSettings(revise="yes")

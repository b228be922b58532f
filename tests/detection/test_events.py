"""Contact events on synthetic residual streams with known onsets."""

from __future__ import annotations

import numpy as np
import pytest

from detection.events import ACTIVE, ENDED, IDLE, STARTED, ContactEvents, ContactEventSettings

DT = 0.001


def pulse_stream(n: int, pulses: list[tuple[int, int, float]], dof: int = 7, joint: int = 1) -> np.ndarray:
    """(n, dof) residual: zero, with first-order rises and decays (50 /s) around the given pulses.

    Each pulse (start step, end step, height Nm) holds ``height`` on ``joint`` between the steps,
    entered and left through the observer's lag, so the crossing times are closed forms.
    """
    r = np.zeros((n, dof))
    for a, b, h in pulses:
        k = np.arange(n)
        target = np.where((k >= a) & (k < b), h, 0.0)
        x = 0.0
        for i in range(n):  # the observer's own first-order lag, dr/dt = 50 (tau_ext - r)
            x += 50.0 * DT * (target[i] - x)
            r[i, joint] += x if target[i] or x > 1e-9 else 0.0
    return r


def run(ev: ContactEvents, r: np.ndarray) -> list[str]:
    return [ev.update(i * DT, r[i]) for i in range(r.shape[0])]


def first_above(r: np.ndarray, thr: float) -> int:
    return int(np.flatnonzero(np.max(np.abs(r), axis=1) > thr)[0])


def test_one_pulse_starts_at_the_threshold_crossing_and_ends_after_the_gap():
    r = pulse_stream(600, [(100, 200, 10.0)])
    ev = ContactEvents(ContactEventSettings(start_nm=2.0, end_fraction=0.5, min_gap_s=0.05))
    said = run(ev, r)
    start = first_above(r, 2.0)
    last_above_end = int(np.flatnonzero(np.max(np.abs(r), axis=1) > 1.0)[-1])
    assert said[:start] == [IDLE] * start
    assert said[start] == STARTED
    assert said.count(STARTED) == 1 and said.count(ENDED) == 1
    end_step = said.index(ENDED)
    assert end_step == last_above_end + 50  # the 50 ms gap after the last sample above 1 Nm
    assert all(s == ACTIVE for s in said[start + 1 : end_step])
    assert ev.count == 1
    # the ended contact is reported once, with its start and end times
    assert ev.contact is None and not ev.active


def test_the_ended_contact_carries_its_times_and_peak():
    r = pulse_stream(600, [(100, 200, 10.0)])
    ev = ContactEvents()
    seen = []
    for i in range(r.shape[0]):
        if ev.update(i * DT, r[i]) == ENDED:
            seen.append(ev.contact)
    (c,) = seen
    assert c.start_s == pytest.approx(first_above(r, 2.0) * DT)
    assert c.end_s == pytest.approx(int(np.flatnonzero(np.abs(r[:, 1]) > 1.0)[-1]) * DT)
    assert c.peak_nm == pytest.approx(np.abs(r).max())


def test_a_bounce_within_the_gap_continues_the_contact_and_a_later_one_is_new():
    # second pulse 30 ms after the first has decayed below 1 Nm: same contact; third, 300 ms on: new
    r = pulse_stream(1500, [(100, 150, 10.0), (230, 260, 10.0), (800, 850, 10.0)])
    ev = ContactEvents(ContactEventSettings(min_gap_s=0.05))
    said = run(ev, r)
    below = np.flatnonzero(np.abs(r[150:300, 1]) <= 1.0)
    assert below.size and 150 + below[0] < 230 and 230 - (150 + below[0]) < 50  # the bounce lies inside the gap
    assert said.count(STARTED) == 2
    assert said.count(ENDED) == 2
    assert ev.count == 2


def test_below_the_start_threshold_nothing_starts():
    r = pulse_stream(400, [(100, 200, 1.9)])
    ev = ContactEvents()
    assert set(run(ev, r)) == {IDLE}
    assert ev.level == pytest.approx(np.abs(r[-1]).max() / 2.0)


def test_per_joint_thresholds_and_watched_joints():
    r = pulse_stream(400, [(100, 200, 5.0)], joint=3)
    assert STARTED not in run(ContactEvents(ContactEventSettings(start_nm=(2, 2, 2, 9, 2, 2, 2))), r)
    assert STARTED not in run(ContactEvents(joints=(0, 1, 2)), r)
    assert STARTED in run(ContactEvents(joints=(3,)), r)


def test_blocks_give_the_same_events_as_samples():
    r = pulse_stream(600, [(100, 200, 10.0)])
    one = ContactEvents()
    run(one, r)
    blocks = ContactEvents()
    said = [blocks.update(np.arange(i, i + 10) * DT, r[i : i + 10]) for i in range(0, 600, 10)]
    assert said.count(STARTED) == 1 and said.count(ENDED) == 1
    assert blocks.count == one.count == 1


def test_reset_forgets():
    ev = ContactEvents()
    ev.update(0.0, np.full(7, 5.0))
    assert ev.active
    ev.reset()
    assert not ev.active and ev.count == 0
    assert ev.update(0.0, np.zeros(7)) == IDLE  # time may start again


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"start_nm": 0.0}, "start_nm"),
        ({"start_nm": (1.0, -1.0)}, "start_nm"),
        ({"start_nm": True}, "start_nm"),
        ({"end_fraction": 0.0}, "end_fraction"),
        ({"end_fraction": 1.5}, "end_fraction"),
        ({"min_gap_s": -0.1}, "min_gap_s"),
    ],
)
def test_bad_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ContactEventSettings(**kwargs)


def test_bad_streams_are_refused():
    ev = ContactEvents()
    with pytest.raises(ValueError, match="residual"):
        ev.update(0.0, np.zeros(6))
    with pytest.raises(ValueError, match="finite"):
        ev.update(0.0, np.full(7, np.nan))
    ev.update(0.0, np.zeros(7))
    with pytest.raises(ValueError, match="increase"):
        ev.update(0.0, np.zeros(7))
    with pytest.raises(ValueError, match="start_nm has 3"):
        ContactEvents(ContactEventSettings(start_nm=(1, 2, 3)))
    with pytest.raises(ValueError, match="joints"):
        ContactEvents(joints=(7,))

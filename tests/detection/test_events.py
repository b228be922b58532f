"""Contact events on synthetic residual streams with known onsets."""

from __future__ import annotations

import numpy as np
import pytest

from detection.events import ACTIVE, ENDED, IDLE, STARTED, ContactEvents, ContactEventSettings

DT = 0.001
RAW = {"ring_period_s": 0.0, "min_gap_s": 0.05}  # the rule on the raw residual (before the ringing's mean)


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
    ev = ContactEvents(ContactEventSettings(start_nm=2.0, end_fraction=0.5, min_gap_s=0.05, ring_period_s=0.0))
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
    ev = ContactEvents(ContactEventSettings(**RAW))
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
    ev = ContactEvents(ContactEventSettings(**RAW))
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
        ({"ring_period_s": -0.01}, "ring_period_s"),
        ({"ring_period_s": 2.0}, "ring_period_s"),
        ({"ring_period_s": True}, "ring_period_s"),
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


# --- the end on the mean over the ringing period ---------------------------------------------------

RING_HZ = 12.5  # a ringing whose period is the settings' 0.08 s
RING_TAU_S = 0.27  # its decay, 1 / (zeta omega) at zeta 0.05 (docs/physics.md section 3)


def ringing_stream(n: int, press: tuple[int, int, float], ring_nm: float, joint: int = 1) -> np.ndarray:
    """A press through the observer's lag, then from its release a free, decaying, zero-mean ringing."""
    r = pulse_stream(n, [press], joint=joint)
    _, b, _ = press
    t = (np.arange(n) - b) * DT
    ring = ring_nm * np.exp(-t / RING_TAU_S) * np.sin(2 * np.pi * RING_HZ * t)
    r[b:, joint] += ring[b:]
    return r


def first_quiet(r: np.ndarray, level: float, after: int) -> int:
    """The first step after which ``max_j |r_j|`` stays at or below ``level``."""
    loud = np.flatnonzero(np.max(np.abs(r), axis=1) > level)
    return int(loud[-1]) + 1 if loud.size and loud[-1] >= after else after


def test_a_ringing_release_ends_the_contact_on_the_mean_and_starts_no_other():
    n, release = 2500, 400
    r = ringing_stream(n, (100, release, 5.0), ring_nm=3.0)
    settings = ContactEventSettings(start_nm=1.0, ring_period_s=1 / RING_HZ, min_gap_s=0.2)
    ev = ContactEvents(settings)
    said, ended = [], None
    for i in range(n):
        said.append(ev.update(i * DT, r[i]))
        if said[-1] == ENDED:
            ended = ev.contact
    assert said.count(STARTED) == 1 and said.count(ENDED) == 1  # the ringing starts nothing
    # the mean over one period leaves 0.5 Nm within about a period of the release (the press decays
    # through the 20 ms lag); the end is seen min_gap_s after that
    assert release * DT < ended.end_s < (release + 80 + 40) * DT
    assert said.index(ENDED) == round(ended.end_s / DT) + 200
    # the raw residual rings above 0.5 Nm for ln(3 / 0.5) * 0.27 s = 0.48 s: the raw rule ends far later
    raw = ContactEvents(ContactEventSettings(start_nm=1.0, ring_period_s=0.0, min_gap_s=0.2))
    raw_said = run(raw, r)
    assert raw_said.count(STARTED) == 1
    assert raw_said.index(ENDED) >= first_quiet(r, 0.5, release) - 1 + 200 > said.index(ENDED) + 300


def test_the_ring_down_holds_off_raw_starts_until_the_ringing_has_died():
    n, release = 2500, 400
    r = ringing_stream(n, (100, release, 5.0), ring_nm=5.0)
    ev = ContactEvents(ContactEventSettings(start_nm=1.0, ring_period_s=1 / RING_HZ, min_gap_s=0.2))
    ringing, said = [], []
    for i in range(n):
        said.append(ev.update(i * DT, r[i]))
        ringing.append(ev.ringing)
    quiet = first_quiet(r, 0.5, release)
    # the raw ringing passes the 1 Nm start after the end; it is held off while it rings
    assert np.max(np.abs(r[said.index(ENDED) :, 1])) > 1.0 and ev.count == 1
    on = np.flatnonzero(ringing)
    assert on.size and on[-1] == (quiet - 1) + 80 - 1  # the ring-down: until a whole period at or below 0.5 Nm
    # after it, a raw crossing starts a contact again at once
    tap = pulse_stream(n, [(2300, 2400, 5.0)])
    ev2 = ContactEvents(ContactEventSettings(start_nm=1.0, ring_period_s=1 / RING_HZ, min_gap_s=0.2))
    both = r + tap
    said = run(ev2, both)
    starts = [i for i, x in enumerate(said) if x == STARTED]
    assert len(starts) == 2 and starts[1] == 2300 + first_above(both[2300:], 1.0)


def test_a_new_hit_during_the_ring_down_is_a_new_contact():
    n, release, hit = 2000, 400, 800
    r = ringing_stream(n, (100, release, 5.0), ring_nm=3.0) + pulse_stream(n, [(hit, hit + 30, 20.0)])
    ev = ContactEvents(ContactEventSettings(start_nm=1.0, ring_period_s=1 / RING_HZ, min_gap_s=0.2))
    said = run(ev, r)
    starts = [i for i, x in enumerate(said) if x == STARTED]
    assert len(starts) == 2 and ev.count == 2
    # the hit's residual rises 20 (1 - exp(-50 t)) Nm: it passes the ringing's last-period swing plus
    # the 1 Nm start within a few steps (the fresh-rise test), well before its mean could
    envelope = np.abs(r[hit - 80 : hit, 1]).max()
    rise = int(np.ceil(-np.log(1.0 - (envelope + 1.0 + 3.0) / 20.0) / 50.0 / DT))  # 3 Nm: the ringing's swing
    assert hit < starts[1] <= hit + rise


def test_bursts_within_the_gap_are_one_contact_on_the_mean():
    # a struck body bouncing on the tool: three short bursts 150 ms apart, then one 600 ms later
    r = pulse_stream(2500, [(100, 110, 8.0), (260, 270, 8.0), (410, 420, 8.0), (1300, 1310, 8.0)])
    said = run(ContactEvents(ContactEventSettings(start_nm=1.0, ring_period_s=0.08, min_gap_s=0.2)), r)
    assert said.count(STARTED) == 2 and said.count(ENDED) == 2
    said = run(ContactEvents(ContactEventSettings(start_nm=1.0, ring_period_s=0.08, min_gap_s=0.05)), r)
    assert said.count(STARTED) == 4


def test_blocks_give_the_same_events_as_samples_with_the_mean():
    n = 2000
    r = ringing_stream(n, (100, 400, 5.0), ring_nm=3.0) + pulse_stream(n, [(800, 830, 20.0)])
    settings = ContactEventSettings(start_nm=1.0, ring_period_s=0.08, min_gap_s=0.2)
    one, blocks = ContactEvents(settings), ContactEvents(settings)
    seen_one, seen_blocks = [], []
    for i in range(n):
        if one.update(i * DT, r[i]) in (STARTED, ENDED):
            seen_one.append(one.contact)
    for i in range(0, n, 10):
        blocks.update(np.arange(i, i + 10) * DT, r[i : i + 10])
        seen_blocks.append(blocks.contact)
    assert one.count == blocks.count == 2
    ended_one = [c for c in seen_one if c.end_s is not None]
    ended_blocks = {c for c in seen_blocks if c is not None and c.end_s is not None}
    assert {(c.start_s, c.end_s) for c in ended_one} == {(c.start_s, c.end_s) for c in ended_blocks}


def test_a_ten_ms_stream_averages_over_its_own_samples():
    # the learning env's 10 ms step: eight samples a period; the ringing still averages out
    n, release = 2500, 400
    r = ringing_stream(n, (100, release, 5.0), ring_nm=3.0)
    ev = ContactEvents(ContactEventSettings(start_nm=1.0, ring_period_s=0.08, min_gap_s=0.2))
    said = [ev.update(i * DT, r[i]) for i in range(0, n, 10)]
    assert said.count(STARTED) == 1 and said.count(ENDED) == 1
    assert said.index(ENDED) * 10 < first_quiet(r, 0.5, release)

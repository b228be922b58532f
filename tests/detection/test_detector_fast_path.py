"""The default detector's compiled per-step path against the numpy code it replaced.

The contact events' state machine, the evidence rule's arithmetic and the detector's glue are
compiled or trimmed for speed (the default detector's cycle limit); their outputs must not move by
a bit. The references below are the replaced implementations, kept verbatim in their logic; the
synthetic residual streams carry known onsets, bounces within the gap, gaps, peaks that rise late
and blocks in which one contact ends and the next begins.
"""

from __future__ import annotations

import itertools
import math
import pickle

import numpy as np
import pytest
from scipy.signal import lfilter

from detection.contact import ContactDetector
from detection.decision import DecisionSettings, EvidenceRule
from detection.events import ENDED, IDLE, STARTED, Contact, ContactEvents, ContactEventSettings
from detection.observer import MomentumObserver, default_observer

DT = 0.001
CLASSES = ("no_collision", "foam", "wood", "metal", "hand")


class ReferenceEvents:
    """The numpy state machine :class:`ContactEvents` replaced (its update, line for line)."""

    def __init__(self, settings: ContactEventSettings, *, dof: int = 7, joints: tuple[int, ...] | None = None):
        self.settings, self.dof = settings, dof
        self._watched = np.asarray(tuple(range(dof)) if joints is None else joints)
        self._start = settings.thresholds(dof)[self._watched]
        self._end = self._start * settings.end_fraction
        self.contact, self.level, self.count = None, 0.0, 0
        self._last_above_s, self._last_t, self._ended = -np.inf, -np.inf, False

    @property
    def active(self) -> bool:
        return self.contact is not None and self.contact.end_s is None

    def update(self, time_s, residual) -> str:
        r = np.asarray(residual, dtype=np.float64)
        t = np.atleast_1d(np.asarray(time_s, dtype=np.float64))
        if r.ndim == 1:
            r = r[None, :]
        if r.ndim != 2 or r.shape[1] != self.dof or t.shape != (r.shape[0],):
            raise ValueError(
                f"residual must be ({self.dof},) or (K, {self.dof}) with K times, got {r.shape} and {t.shape}"
            )
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
            raise ValueError(f"residual and time_s must be finite, got {r.tolist()} at {t.tolist()}")
        if t[0] <= self._last_t or np.any(np.diff(t) <= 0.0):
            raise ValueError(f"time_s must increase, got {t.tolist()} after {self._last_t}")
        mag = np.abs(r[:, self._watched])
        above_start = np.any(mag > self._start, axis=1)
        above_end = np.any(mag > self._end, axis=1)
        peaks = mag.max(axis=1)
        self.level = float(np.max(mag / self._start, axis=1)[-1])
        if self._ended:
            self.contact, self._ended = None, False
        said, gap = IDLE, self.settings.min_gap_s
        for i in range(t.size):
            ti = float(t[i])
            c = self.contact
            if c is None or c.end_s is not None:
                if above_start[i]:
                    self.contact = Contact(index=self.count, start_s=ti, peak_nm=float(peaks[i]))
                    self.count += 1
                    self._last_above_s, self._ended, said = ti, False, STARTED
                continue
            if above_end[i]:
                self._last_above_s = ti
            if peaks[i] > c.peak_nm:
                self.contact = c = Contact(index=c.index, start_s=c.start_s, peak_nm=float(peaks[i]))
            if ti - self._last_above_s >= gap - 1e-12 and not above_end[i]:
                self.contact = Contact(index=c.index, start_s=c.start_s, end_s=self._last_above_s, peak_nm=c.peak_nm)
                self._ended = True
                if said != STARTED:
                    said = ENDED
            elif said == IDLE:
                said = "active"
        self._last_t = float(t[-1])
        return said


class ReferenceRule(EvidenceRule):
    """:class:`EvidenceRule` with the numpy arithmetic it replaced (given_collision, update, _decide)."""

    def given_collision(self, log_probs):
        lp = np.maximum(np.asarray(log_probs, dtype=np.float64), self._floor)
        p0 = min(math.exp(float(lp[0])), 1.0 - 1e-12)
        return np.maximum(lp[1:] - math.log1p(-p0), self._floor)

    def observe(self, time_s, log_probs):
        self._back[self._back_pos] = self.given_collision(log_probs)
        self._back_t[self._back_pos] = time_s
        self._back_pos = (self._back_pos + 1) % self._back_t.size

    def update(self, time_s, log_probs):
        if log_probs is not None and not self.in_contact:
            self.observe(time_s, log_probs)
        if self.in_contact:
            if log_probs is not None:
                self.evidence += self.given_collision(log_probs)
                self.cycles += 1
            self._decide(time_s)
        return self.report(time_s)

    def _decide(self, time_s):
        from envs.contract import COLLISION, Detection

        e = self.evidence
        best = int(np.argmax(e))
        lead = e[best] - np.max(np.delete(e, best)) if e.size > 1 else math.inf
        if best != self._winner and lead >= self._margins[best]:
            self._winner = best
            confidence = 1.0 / (1.0 + math.exp(-min(lead, 700.0)))
            self._detection = Detection(
                time_s=time_s, label=self.materials[best], confidence=confidence, onset_s=self.start_s
            )
        elif (
            self._winner < 0
            and self._detection is None
            and time_s - self.start_s >= self.settings.unknown_after_s - 1e-9
        ):
            self._detection = Detection(time_s=time_s, label=COLLISION, confidence=1.0, onset_s=self.start_s)


def residual_stream(n: int = 2500, dof: int = 7, seed: int = 0) -> np.ndarray:
    """(n, dof) residual, Nm: sub-threshold noise and lagged (50 /s) pulses with known onsets.

    Pulses: a single hit on joint 1; a hit and a bounce 30 ms after it has decayed (one contact for a
    50 ms gap); a slow press on joint 3 whose peak rises for 200 ms; two hits of opposite sign on two
    joints; a hit just under the start threshold.
    """
    rng = np.random.default_rng(seed)
    target = np.zeros((n, dof))
    for a, b, joint, h in [
        (100, 160, 1, 8.0),
        (500, 540, 2, 6.0),
        (640, 660, 2, -5.0),
        (1000, 1300, 3, 4.0),
        (1700, 1720, 0, 9.0),
        (1700, 1730, 5, -7.0),
        (2100, 2200, 6, 1.9),
    ]:
        target[a:b, joint] = h
    target[1000:1300, 3] *= np.linspace(0.6, 1.0, 300)  # the press's peak rises while it lasts
    gain = 50.0 * DT
    r = lfilter([gain], [1.0, gain - 1.0], target, axis=0)  # dr/dt = 50 (tau_ext - r), Euler at 1 kHz
    return r + rng.normal(0.0, 0.05, r.shape)


def blocks(n: int, seed: int) -> list[slice]:
    """Consecutive blocks of 1 to 12 samples covering ``range(n)``."""
    rng = np.random.default_rng(seed)
    edges = np.concatenate(([0], np.cumsum(rng.integers(1, 13, n)))).clip(max=n)
    return [slice(int(a), int(b)) for a, b in itertools.pairwise(edges) if b > a]


def same_state(new: ContactEvents, ref: ReferenceEvents) -> None:
    assert new.contact == ref.contact
    assert new.level == ref.level and type(new.level) is float
    assert new.count == ref.count and new.active is ref.active


@pytest.mark.parametrize(
    ("settings", "joints"),
    [
        (ContactEventSettings(ring_period_s=0.0, min_gap_s=0.05), None),  # the reference's raw-residual rule
        (
            ContactEventSettings(
                start_nm=(2.0, 2.0, 3.0, 2.5, 2.0, 4.0, 2.0), end_fraction=0.3, ring_period_s=0.0, min_gap_s=0.05
            ),
            None,
        ),
        (ContactEventSettings(min_gap_s=0.0, ring_period_s=0.0), (1, 2, 3)),
    ],
)
def test_one_sample_per_update_gives_the_reference_strings_and_contacts(settings, joints):
    r = residual_stream()
    new, ref = ContactEvents(settings, joints=joints), ReferenceEvents(settings, joints=joints)
    said = []
    for i in range(r.shape[0]):
        t = i * DT
        got = new.update(t, r[i])
        assert got == ref.update(t, r[i])
        same_state(new, ref)
        said.append(got)
    assert said.count(STARTED) >= 3 and said.count(ENDED) >= 3  # the stream exercises the machine


@pytest.mark.parametrize("seed", [0, 1])
def test_blocks_give_the_reference_strings_and_contacts(seed):
    # a 4 ms gap: inside 12-sample blocks a contact ends and the next begins
    settings = ContactEventSettings(min_gap_s=0.004, ring_period_s=0.0)
    r = residual_stream(seed=seed)
    r[1400:1460:20, 4] = 6.0  # single-sample spikes 20 ms apart: separate contacts
    new, ref = ContactEvents(settings), ReferenceEvents(settings)
    said = []
    for s in blocks(r.shape[0], seed):
        t = np.arange(s.start, s.stop) * DT
        got = new.update(t, r[s])
        assert got == ref.update(t, r[s])
        same_state(new, ref)
        said.append(got)
    assert said.count(STARTED) >= 5


def test_bad_updates_raise_the_reference_errors_and_change_nothing():
    raw = ContactEventSettings(ring_period_s=0.0, min_gap_s=0.05)  # the reference's raw-residual rule
    new, ref = ContactEvents(raw), ReferenceEvents(raw)
    new.update(0.0, np.full(7, 5.0))
    ref.update(0.0, np.full(7, 5.0))
    bad = [
        (0.001, np.zeros(6)),
        (0.001, np.full(7, np.nan)),
        (math.nan, np.zeros(7)),
        (0.0, np.zeros(7)),
        (np.array([0.002, 0.002]), np.zeros((2, 7))),
        (np.array([0.001, 0.002]), np.zeros((3, 7))),
    ]
    for t, r in bad:
        with pytest.raises(ValueError) as got:
            new.update(t, r)
        with pytest.raises(ValueError) as want:
            ref.update(t, r)
        assert str(got.value) == str(want.value)
        same_state(new, ref)
    assert new.update(0.001, [0.0] * 7) == ref.update(0.001, [0.0] * 7)  # a list, a float32 array: the slow path
    assert new.update(0.002, np.full(7, 3.0, dtype=np.float32)) == ref.update(0.002, np.full(7, 3.0, np.float32))
    same_state(new, ref)
    with pytest.raises(ValueError, match="K >= 1"):
        new.update(np.zeros(0), np.zeros((0, 7)))


def log_prob_stream(n: int, seed: int) -> np.ndarray:
    """(n, classes) log-probabilities: softmax of noisy logits that favour one material per stretch."""
    rng = np.random.default_rng(seed)
    logits = rng.normal(0.0, 1.5, (n, len(CLASSES)))
    for a in range(0, n, 200):
        logits[a : a + 200, 1 + (a // 200) % (len(CLASSES) - 1)] += rng.uniform(0.0, 3.0)
    logits[::97, 0] += 12.0  # cycles that say "no collision" with p0 near 1
    z = logits - logits.max(axis=1, keepdims=True)
    return z - np.log(np.exp(z).sum(axis=1, keepdims=True))


@pytest.mark.parametrize(
    "settings",
    [
        # revise=True: the reference is the rule before one-material-per-contact (test_decision.py tests that)
        DecisionSettings(default_margin_nats=4.0, revise=True),
        DecisionSettings(margins_nats={"metal": 20.0, "hand": 2.0}, lookback_s=0.003, hold_s=0.02, revise=True),
        DecisionSettings(default_margin_nats=40.0, unknown_after_s=0.05, min_probability=0.01, revise=True),
    ],
)
def test_the_rule_reports_what_the_reference_reports(settings):
    lp = log_prob_stream(2000, seed=3)
    new, ref = EvidenceRule(settings, classes=CLASSES), ReferenceRule(settings, classes=CLASSES)
    reports = []
    for i in range(lp.shape[0]):
        t = i * DT
        if i % 300 == 10:
            new.start(t, t - 0.002)
            ref.start(t, t - 0.002)
        if i % 300 == 250:
            new.end(t, t - 0.01)
            ref.end(t, t - 0.01)
        cycle = None if i % 7 == 3 else lp[i]  # some steps without a new cycle
        got = new.update(t, cycle)
        assert got == ref.update(t, cycle)
        assert np.array_equal(new.evidence, ref.evidence) and new.cycles == ref.cycles
        assert np.array_equal(new._back, ref._back)
        reports.append(got)
    assert any(d is not None and d.label != "collision" for d in reports)


def test_given_collision_is_the_reference_to_the_bit():
    rng = np.random.default_rng(7)
    settings = DecisionSettings()
    new, ref = EvidenceRule(settings, classes=CLASSES), ReferenceRule(settings, classes=CLASSES)
    lp = np.log(rng.dirichlet(np.full(len(CLASSES), 0.3), 5000))  # many below the floor, some p0 near 1
    lp[:50, 0] = 0.0
    lp[50:60, 2] = -np.inf
    for row in lp:
        assert np.array_equal(new.given_collision(row), ref.given_collision(row))
    assert np.array_equal(new.given_collision(list(lp[0])), ref.given_collision(lp[0]))
    with pytest.raises(ValueError, match="one value per class"):
        new.given_collision(lp[0, :3])


class ScriptedObserver:
    """A momentum observer stand-in that plays a recorded residual (a stub for the detector's glue)."""

    robot = "panda"

    def __init__(self, residual: np.ndarray):
        self._r, self._k = residual, 0
        self.residual = np.zeros(residual.shape[1])

    def reset(self) -> None:
        self._k = 0

    def advance(self, obs, info) -> float:
        self.residual = self._r[self._k].copy()
        self._k += 1
        return 0.0


class ScriptedClassifier:
    """An evidence source that plays a log-probability stream, a new cycle on most steps."""

    classes = CLASSES

    def __init__(self, log_probs: np.ndarray):
        self._lp, self._k = log_probs, 0
        self.log_probabilities = np.zeros(len(CLASSES))

    def reset(self) -> None:
        self._k = 0

    def step(self, obs, residual) -> bool:
        k, self._k = self._k, self._k + 1
        if k % 5 == 2:
            return False
        self.log_probabilities[:] = self._lp[k]
        return True


def test_the_detector_gives_the_reference_reports_on_known_contacts():
    r = residual_stream()
    lp = log_prob_stream(r.shape[0], seed=4)
    settings = DecisionSettings(default_margin_nats=6.0, unknown_after_s=0.03, revise=True)  # as the reference
    raw = ContactEventSettings(ring_period_s=0.0, min_gap_s=0.05)  # the reference's raw-residual rule
    det = ContactDetector(ScriptedClassifier(lp), observer=ScriptedObserver(r), decision=settings, events=raw)
    events, rule = ReferenceEvents(raw), ReferenceRule(settings, classes=CLASSES)
    source = ScriptedClassifier(lp)
    got, want = [], []
    for i in range(r.shape[0]):
        t = i * DT
        got.append(det.update({}, {"time_s": t}))
        said = events.update(t, r[i])  # the glue as it was: observer, events, classifier, rule
        if said == STARTED:
            if rule.in_contact:
                rule.end(t, t)
            rule.start(t, events.contact.start_s)
        new = source.step({}, r[i])
        rule.update(t, source.log_probabilities if new else None)
        if said == ENDED:
            rule.end(t, events.contact.end_s)
        want.append(rule.report(t))
        assert det.events.contact == events.contact and det.rule.cycles == rule.cycles
        assert np.array_equal(det.rule.evidence, rule.evidence)
    assert got == want
    assert len({d.onset_s for d in got if d is not None}) >= 3  # reports about several contacts


def env_like(x: np.ndarray) -> np.ndarray:
    """``x`` as float32 with a dtype object of its own, as an env's observations arrive (a pickle's)."""
    return pickle.loads(pickle.dumps(np.asarray(x, dtype=np.float32)))


def joint_obs(q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> dict[str, np.ndarray]:
    return {"joint_pos": env_like(q), "joint_vel": env_like(dq), "joint_torque": env_like(tau)}


def test_env_like_float32_streams_take_the_compiled_fast_path(monkeypatch):
    rng = np.random.default_rng(2)
    n = 40
    q = 0.3 + 0.01 * np.cumsum(rng.normal(size=(n, 7)), axis=0)
    dq = rng.normal(0.0, 0.2, (n, 7))
    tau = rng.normal(0.0, 5.0, (n, 7))
    obs = [joint_obs(q[i], dq[i], tau[i]) for i in range(n)]
    assert obs[0]["joint_pos"].dtype is not np.dtype(np.float32)  # what the old identity test refused
    # the slow path: the same numbers as lists, through the observer's checked conversion
    slow = default_observer("panda")
    want = []
    for i in range(n):
        slow.update({k: v.tolist() for k, v in obs[i].items()}, {"time_s": i * DT})
        want.append(slow.residual)

    def refuse(*args, **kwargs):
        raise AssertionError("the checked slow path ran for an env-like float32 observation")

    fast = default_observer("panda")
    monkeypatch.setattr(MomentumObserver, "_streams", refuse)
    for i in range(n):
        fast.update(obs[i], {"time_s": i * DT})
        assert np.array_equal(fast.residual, want[i])
    assert np.abs(want[-1]).max() > 0.0

"""One decision rule: evidence summed per contact, and one threshold table for what is reported.

A classifier gives class probabilities every cycle (1 ms); a contact event
(:class:`detection.events.ContactEvents`) says when a contact starts and ends. Within one contact
the rule adds up, for every material ``c``, the log-probability of ``c`` given that something
touches (the observer says so)::

    E_c = sum over the contact's cycles of  log( p_c / (1 - p_no_collision) )

from ``lookback_s`` before the contact's start on (default 0: on the development grid a 5 ms
look-back, meant for the IMU's earlier view of a hit, let the windows before the contact, which
read as foam once a collision is given, name 6 of 6 metal impacts foam). A material is reported
once its lead over every other material, ``E_c - max_{c' != c} E_c'`` (a log-likelihood ratio,
nats), reaches its row of the threshold table (:attr:`DecisionSettings.margins_nats`); a contact
that no material has won ``unknown_after_s`` after its start is reported as ``"collision"``
(unknown) by the same rule: the unknown row's threshold is a time. One contact is one object
(``revise=False``, the default): once a material or "collision" is reported, the contact keeps it.
With ``revise=True`` a later material that takes the lead by its own margin replaces the report,
an unknown one too (one new :class:`Detection`). The report is held ``hold_s`` after the
contact's end is seen.

Everything here is arithmetic on arrays the caller owns (two small compiled loops per step,
:func:`add_given_collision` and :func:`best_and_lead`); the rule knows no classifier and no simulator.

Example:
    >>> rule = EvidenceRule(DecisionSettings(), classes=("no_collision", "foam", "metal"))
    >>> rule.start(0.0, 0.0)
    >>> [rule.update(t / 1000, np.log([0.01, 0.04, 0.95])) for t in range(1, 5)][-1].label  # 4 x 3.2 nats
    'metal'
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from envs.contract import COLLISION, NO_COLLISION, Detection
from envs.validate import check_number

__all__ = ["DEFAULT_MARGIN_NATS", "DecisionSettings", "EvidenceRule", "add_given_collision", "best_and_lead"]

# Lead (nats) a material needs over the next one (10 nats: a likelihood ratio of 2.2e4). On the
# small development grid (48 off-grid impacts, scripts/train_fused.py's model on 200 runs) 4.6 nats
# (a ratio of 100) made the first report right in 58 % of impacts, 10 in 77 %, 15-20 in 79 %, 30 in
# 81 %, at 6, 12, 20, 23 ms median metal delay: the remaining errors are the classifier's
# (plastic read as metal, a lower arm as an upper arm), not the rule's.
DEFAULT_MARGIN_NATS = 10.0


@dataclass(frozen=True, kw_only=True)
class DecisionSettings:
    """The threshold table of :class:`EvidenceRule` (one row per class) and its times.

    Attributes:
        margins_nats: per material, the lead over every other material its summed log-probability
            needs before it is reported, nats (> 0), given as ``{label: margin}`` (kept as sorted
            ``(label, margin)`` pairs: immutable, and copyable with the detector); a material not
            named uses ``default_margin_nats``.
        default_margin_nats: the margin of every material not in ``margins_nats``, nats (> 0).
        unknown_after_s: the unknown row: a contact no material has won this long after its start
            is reported as ``"collision"``, s (> 0).
        lookback_s: how far before a contact's start the classifier's cycles count for it, s.
        hold_s: how long the report is held after the contact's end is seen, s.
        min_probability: floor of each probability before its log (a single cycle can cost a class
            at most ``-log(min_probability)`` nats).
        revise: whether a later material may replace what was reported in the same contact (a
            material, or the unknown "collision"). False (default): one contact, one object, named
            within ``unknown_after_s`` or not at all. In the PackItem scenes (evaluate_reaction, 40
            episodes, seed 100) with revising, a Retry's back-off from the insert kept the contact
            and the classifier, out of its training motions, read it as an upper arm or a hand
            40-50 ms after naming the insert right, and OpenLid's slow push on the handle, reported
            unknown after 0.2 s, became an upper arm after 0.34 s: the body-part report preempted
            the strategy with a Retract (success 0.53; every first strategy right). Keeping the
            material: 0.87 (the lid pushes remained).
    """

    margins_nats: Mapping[str, float] | tuple[tuple[str, float], ...] = ()
    default_margin_nats: float = DEFAULT_MARGIN_NATS
    unknown_after_s: float = 0.2
    lookback_s: float = 0.0
    hold_s: float = 0.05
    min_probability: float = 1e-4
    revise: bool = False

    def __post_init__(self) -> None:
        raw = self.margins_nats
        if isinstance(raw, tuple) and all(isinstance(p, tuple) and len(p) == 2 for p in raw):
            raw = dict(raw)
        if not isinstance(raw, Mapping):
            raise ValueError(f"margins_nats must be a mapping of label to nats, got {self.margins_nats!r}")
        table = {}
        for label, m in raw.items():
            if not isinstance(label, str) or label in (NO_COLLISION, COLLISION):
                raise ValueError(f"margins_nats keys must be material labels, got {label!r}")
            table[label] = check_number(f"margins_nats[{label!r}]", m, lo=0.0, hi=1e3, lo_open=True, unit="nats")
        object.__setattr__(self, "margins_nats", tuple(sorted(table.items())))
        check_number("default_margin_nats", self.default_margin_nats, lo=0.0, hi=1e3, lo_open=True, unit="nats")
        check_number("unknown_after_s", self.unknown_after_s, lo=0.0, hi=60.0, lo_open=True, unit="s")
        check_number("lookback_s", self.lookback_s, lo=0.0, hi=1.0, unit="s")
        check_number("hold_s", self.hold_s, lo=0.0, hi=10.0, unit="s")
        check_number("min_probability", self.min_probability, lo=0.0, hi=0.5, lo_open=True)
        if not isinstance(self.revise, bool):
            raise ValueError(f"revise must be True or False, got {self.revise!r}")

    def margin(self, label: str) -> float:
        """The threshold row of ``label``, nats."""
        return float(dict(self.margins_nats).get(label, self.default_margin_nats))

    def to_dict(self) -> dict[str, object]:
        """JSON-simple form (saved with a model's metadata)."""
        return {
            "margins_nats": dict(self.margins_nats),
            "default_margin_nats": self.default_margin_nats,
            "unknown_after_s": self.unknown_after_s,
            "lookback_s": self.lookback_s,
            "hold_s": self.hold_s,
            "min_probability": self.min_probability,
            "revise": self.revise,
        }


class EvidenceRule:
    """Per-contact evidence and the decision (see the module docstring).

    Args:
        settings: the threshold table.
        classes: the classifier's class names, ``"no_collision"`` first.

    The caller drives it: :meth:`observe` for every classifier cycle (kept for the look-back),
    :meth:`start` when a contact begins, :meth:`update` every step while it lasts (with the cycle's
    log-probabilities, or None when the classifier had no new cycle), :meth:`end` when it ends and
    :meth:`report` every step for the held output.

    Raises:
        ValueError: ``classes`` without ``"no_collision"`` first, or a table row for no class.
    """

    def __init__(self, settings: DecisionSettings, *, classes: tuple[str, ...]) -> None:
        if not isinstance(settings, DecisionSettings):
            raise ValueError(f"settings must be a DecisionSettings, got {settings!r}")
        classes = tuple(classes)
        if len(classes) < 2 or classes[0] != NO_COLLISION:
            raise ValueError(f"classes must be {NO_COLLISION!r} then the materials, got {list(classes)}")
        unknown = sorted({label for label, _ in settings.margins_nats} - set(classes[1:]))
        if unknown:
            raise ValueError(
                f"margins_nats names {unknown}, not classes of the model; allowed: {', '.join(classes[1:])}"
            )
        self.settings = settings
        self.classes = classes
        self.materials = classes[1:]
        self._margins = tuple(settings.margin(c) for c in self.materials)
        self._n_classes = (len(classes),)  # the shape of one cycle's log-probabilities
        self._floor = math.log(settings.min_probability)
        n_back = max(1, round(settings.lookback_s * 1000.0) + 1)  # cycles kept (one per 1 ms step)
        self._back = np.zeros((n_back, len(self.materials)))
        self._back_t = np.full(n_back, -np.inf)
        self.evidence = np.zeros(len(self.materials))
        self._scratch = np.zeros(len(self.materials))
        self.reset()

    def reset(self) -> None:
        """No contact, no report, no look-back."""
        self._back[:] = 0.0
        self._back_t[:] = -np.inf
        self._back_pos = 0
        self.evidence[:] = 0.0
        self.in_contact = False
        self.start_s = -math.inf
        self.end_s: float | None = None
        self._ended_seen_s = -math.inf
        self.cycles = 0
        self._detection: Detection | None = None
        self._winner = -1

    def given_collision(self, log_probs: NDArray[np.float64]) -> NDArray[np.float64]:
        """``log(p_c / (1 - p_0))`` of each material from the classes' log-probabilities.

        Raises:
            ValueError: not one log-probability per class.
        """
        out = np.empty(len(self.materials))
        add_given_collision(self._checked(log_probs), self._floor, out, False)
        return out

    def _checked(self, log_probs: NDArray[np.floating]) -> NDArray[np.float64]:
        """``log_probs`` as a float64 array of one value per class."""
        lp = log_probs
        if type(lp) is np.ndarray and lp.dtype.type is np.float64 and lp.shape == self._n_classes:
            return lp  # the classifier's own array: no copy
        lp = np.asarray(lp, dtype=np.float64)
        if lp.shape != self._n_classes:
            raise ValueError(f"log_probs must hold one value per class ({len(self.classes)}), got shape {lp.shape}")
        return lp

    def observe(self, time_s: float, log_probs: NDArray[np.float64]) -> None:
        """A classifier cycle outside a contact (kept ``lookback_s`` for the next start)."""
        add_given_collision(self._checked(log_probs), self._floor, self._back[self._back_pos], False)
        self._back_t[self._back_pos] = time_s
        self._back_pos = (self._back_pos + 1) % self._back_t.size

    def start(self, time_s: float, start_s: float) -> None:
        """A contact began at ``start_s`` (seen at ``time_s``): evidence restarts from the look-back."""
        self.in_contact, self.start_s, self.end_s = True, float(start_s), None
        recent = self._back_t >= start_s - self.settings.lookback_s - 1e-9
        self.evidence[:] = self._back[recent].sum(axis=0)
        self.cycles = int(recent.sum())
        self._detection, self._winner = None, -1
        self._back_t[:] = -np.inf

    def end(self, time_s: float, end_s: float) -> None:
        """The contact ended at ``end_s`` (seen at ``time_s``: its report is held ``hold_s`` after that)."""
        self.in_contact, self.end_s, self._ended_seen_s = False, float(end_s), float(time_s)

    def update(self, time_s: float, log_probs: NDArray[np.float64] | None, weight: float = 1.0) -> Detection | None:
        """Add a cycle (None: none this step) and decide; the report (see :meth:`report`).

        ``weight``: how many classifier cycles the given one stands for (a control step longer than
        the classifier's hop, where only the step's last window is classified: 10 at a 10 ms step
        with the 1 ms hop; consecutive windows share all but 0.25 % of their samples).
        """
        if log_probs is not None and not self.in_contact:
            self.observe(time_s, log_probs)
        if self.in_contact:
            if log_probs is not None:
                if weight == 1.0:
                    add_given_collision(self._checked(log_probs), self._floor, self.evidence, True)
                else:
                    if not (weight > 0.0 and math.isfinite(weight)):
                        raise ValueError(f"weight must be a positive number of cycles, got {weight!r}")
                    add_given_collision(self._checked(log_probs), self._floor, self._scratch, False)
                    self.evidence += weight * self._scratch
                self.cycles += 1
            self._decide(time_s)
        return self.report(time_s)

    def _decide(self, time_s: float) -> None:
        if not self.settings.revise and (self._winner >= 0 or self._detection is not None):
            return  # this contact is named (or reported unknown): one contact, one object
        best, lead = best_and_lead(self.evidence)
        if best != self._winner and lead >= self._margins[best]:
            self._winner = best
            confidence = 1.0 / (1.0 + math.exp(-min(lead, 700.0)))  # the pairwise posterior of the lead
            self._detection = Detection(
                time_s=time_s, label=self.materials[best], confidence=confidence, onset_s=self.start_s
            )
        elif (
            self._winner < 0
            and self._detection is None
            and time_s - self.start_s >= self.settings.unknown_after_s - 1e-9
        ):
            self._detection = Detection(time_s=time_s, label=COLLISION, confidence=1.0, onset_s=self.start_s)

    def report(self, time_s: float) -> Detection | None:
        """The current report: while the contact lasts and ``hold_s`` after its end; else None."""
        if self._detection is None:
            return None
        if not self.in_contact and time_s - self._ended_seen_s > self.settings.hold_s + 1e-9:
            self._detection = None
            return None
        return self._detection


@njit(cache=True)
def add_given_collision(log_probs, floor, out, accumulate):  # pragma: no cover - compiled
    """``out (+)= max(log(p_c / (1 - p_0)), floor)`` per material ``c`` (``out`` one shorter than ``log_probs``).

    Each log-probability is first floored at ``floor`` (``log(min_probability)``), ``p_0`` is capped
    below 1 (``1 - 1e-12``). NaN passes through the floors as it does through ``np.maximum``.

    Args:
        log_probs: the classes' log-probabilities, ``"no_collision"`` first.
        floor: the floor, nats.
        out: the materials' values, written (``accumulate`` False) or added to (True).
        accumulate: whether to add to ``out``.
    """
    l0 = log_probs[0]
    if not (l0 >= floor or l0 != l0):
        l0 = floor
    p0 = math.exp(l0)
    if 1.0 - 1e-12 < p0:
        p0 = 1.0 - 1e-12
    given = math.log1p(-p0)
    for c in range(out.size):
        lc = log_probs[c + 1]
        if not (lc >= floor or lc != lc):
            lc = floor
        v = lc - given
        if not (v >= floor or v != v):
            v = floor
        if accumulate:
            out[c] += v
        else:
            out[c] = v


@njit(cache=True)
def best_and_lead(evidence):  # pragma: no cover - compiled
    """The leading material's index and its lead over the next, nats (``inf`` for a single material).

    The first of equal maxima leads (``np.argmax``); evidence with a NaN: the first NaN, lead NaN.
    """
    n = evidence.size
    for c in range(n):
        if evidence[c] != evidence[c]:
            return c, np.nan
    best = 0
    for c in range(1, n):
        if evidence[c] > evidence[best]:
            best = c
    if n == 1:
        return best, np.inf
    other = -np.inf
    for c in range(n):
        if c != best and evidence[c] > other:
            other = evidence[c]
    return best, evidence[best] - other


def decision_from_text(text: str) -> dict[str, object]:
    """A threshold table from ``"default=20,metal=5"`` as :class:`DecisionSettings` keyword arguments.

    ``default`` sets ``default_margin_nats``; every other ``LABEL=NATS`` item a row of ``margins_nats``.

    Raises:
        ValueError: an item that is not ``LABEL=NATS`` (the message names it).
    """
    out: dict[str, object] = {}
    rows: dict[str, float] = {}
    for item in (t.strip() for t in str(text).split(",") if t.strip()):
        label, sep, value = (p.strip() for p in item.partition("="))
        try:
            nats = float(value)
        except ValueError:
            nats = math.nan
        if not sep or not label or not math.isfinite(nats):
            raise ValueError(f"a margin must be LABEL=NATS (default=NATS for every other material), got {item!r}")
        if label == "default":
            out["default_margin_nats"] = nats
        else:
            rows[label] = nats
    out["margins_nats"] = rows
    return out

"""The reaction policy: which strategy a detection starts.

:class:`ReactionPolicy` maps a :class:`detection.base.Detection` (its label and confidence) to a
fresh strategy instance, through a table of label -> strategy name and a set of named strategy
prototypes. The default table (:func:`default_table`), in the order it is applied:

* "no_collision": no reaction (the agent keeps control), whatever the confidence;
* confidence below ``min_confidence`` (0.6): ``low_confidence_strategy`` ("stop"), whatever the label;
* "hand", "lower_arm", "upper_arm": "retract" (or "stop", with ``default_table(human_strategy="stop")``);
* "foam", "cardboard": "retry";
* "wood", "plastic", "metal": "open_lid";
* any other label (a generic detector's "collision"): ``unknown_strategy`` ("stop").

While a strategy runs, :class:`reaction.ReactionWrapper` hands it a new detection whose label the
table maps to it (:meth:`ReactionPolicy.label_strategy`), whatever the confidence: a low-confidence
"cardboard" during a Retry is the contact the Retry is already handling (for example the release
of its blocked approach), not an unknown one.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from envs.contract import NO_COLLISION, Detection
from envs.validate import check_fraction
from reaction.strategies import Continue, OpenLid, Retract, Retry, Stop, Strategy

__all__ = [
    "HUMAN_LABELS",
    "LID_LABELS",
    "RETRY_LABELS",
    "ReactionPolicy",
    "default_strategies",
    "default_table",
]

HUMAN_LABELS = ("hand", "lower_arm", "upper_arm")  # the PRMS-like body-part surrogates
RETRY_LABELS = ("foam", "cardboard")  # soft items: the way may be found beside them
LID_LABELS = ("wood", "plastic", "metal")  # the lid materials of the PackItem boxes
_HUMAN_STRATEGIES = ("retract", "stop")


def default_strategies() -> dict[str, Strategy]:
    """The named strategy prototypes: "stop" (category 1), "retract", "retry", "open_lid", "continue"."""
    return {
        "stop": Stop(category=1),
        "retract": Retract(),
        "retry": Retry(),
        "open_lid": OpenLid(),
        "continue": Continue(),
    }


def default_table(*, human_strategy: str = "retract") -> dict[str, str | None]:
    """The default label -> strategy-name table.

    Args:
        human_strategy: "retract" (default) or "stop", for the body parts. Retract is the default
            because a stopped arm keeps a clamped limb pinned between the tool and whatever is behind
            it at the quasi-static force of the stop position (ISO/TS 15066 asks that a clamped body
            region can be released); moving back along the contact normal unloads the limb at once.
            A category 1 stop is the choice where the retraction direction is not trusted.

    Raises:
        ValueError: ``human_strategy`` is neither "retract" nor "stop".
    """
    if human_strategy not in _HUMAN_STRATEGIES:
        raise ValueError(f"human_strategy must be one of {list(_HUMAN_STRATEGIES)}, got {human_strategy!r}")
    table: dict[str, str | None] = {NO_COLLISION: None}
    table.update(dict.fromkeys(HUMAN_LABELS, human_strategy))
    table.update(dict.fromkeys(RETRY_LABELS, "retry"))
    table.update(dict.fromkeys(LID_LABELS, "open_lid"))
    return table


@dataclass(frozen=True, kw_only=True, eq=False)
class ReactionPolicy:
    """A configurable mapping from a detection to a strategy.

    Args:
        table: label -> strategy name, or None for no reaction. ``"no_collision"`` may only map to None.
        unknown_strategy: the strategy for a label not in ``table`` (e.g. a generic "collision").
        low_confidence_strategy: the strategy for a detection with ``confidence < min_confidence``
            (any label but "no_collision").
        min_confidence: the confidence below which the label is not trusted, in [0, 1].
        strategies: named strategy prototypes, laid over :func:`default_strategies` (add names, or
            replace one, e.g. ``{"stop": Stop(category=0)}``); ``choose`` answers a fresh copy.
        preemptive: names of the strategies that replace a running strategy that is not itself
            preemptive (the safety reactions; a running preemptive strategy is never replaced).

    Raises:
        ValueError: a strategy name that is not in ``strategies``, a bad label, or a bad confidence.
        TypeError: a prototype that is not a :class:`reaction.strategies.Strategy`.

    >>> ReactionPolicy().strategy_name(Detection(time_s=0.0, label="foam", confidence=0.9))
    'retry'
    >>> ReactionPolicy().strategy_name(Detection(time_s=0.0, label="foam", confidence=0.3))
    'stop'
    """

    table: Mapping[str, str | None] = field(default_factory=default_table)
    unknown_strategy: str = "stop"
    low_confidence_strategy: str = "stop"
    min_confidence: float = 0.6
    strategies: Mapping[str, Strategy] = field(default_factory=dict)
    preemptive: frozenset[str] = frozenset({"stop", "retract"})

    def __post_init__(self) -> None:
        if not isinstance(self.strategies, Mapping):
            raise TypeError(f"strategies must be a mapping of name -> Strategy, got {self.strategies!r}")
        protos = default_strategies()
        for name, proto in self.strategies.items():
            if not isinstance(name, str) or not name:
                raise ValueError(f"strategy names must be non-empty strings, got {name!r}")
            if not isinstance(proto, Strategy):
                raise TypeError(f"strategies[{name!r}] must be a Strategy, got {proto!r}")
            protos[name] = proto
        allowed = sorted(protos)

        def check_name(what: str, name: Any, none_ok: bool) -> None:
            if (name is None and none_ok) or (isinstance(name, str) and name in protos):
                return
            extra = " or None" if none_ok else ""
            raise ValueError(f"{what} = {name!r} is not a strategy name; allowed: {allowed}{extra}")

        if not isinstance(self.table, Mapping):
            raise TypeError(f"table must be a mapping of label -> strategy name, got {self.table!r}")
        for label, name in self.table.items():
            if not isinstance(label, str) or not label:
                raise ValueError(f"table labels must be non-empty strings, got {label!r}")
            if label == NO_COLLISION and name is not None:
                raise ValueError(f"table[{NO_COLLISION!r}] must be None (nothing touches: no reaction), got {name!r}")
            check_name(f"table[{label!r}]", name, none_ok=True)
        check_name("unknown_strategy", self.unknown_strategy, none_ok=False)
        check_name("low_confidence_strategy", self.low_confidence_strategy, none_ok=False)
        c = check_fraction("min_confidence", self.min_confidence)
        if isinstance(self.preemptive, str) or not all(isinstance(n, str) for n in self.preemptive):
            raise ValueError(f"preemptive must be a set of strategy names, got {self.preemptive!r}")
        for name in self.preemptive:
            check_name("preemptive entry", name, none_ok=False)
        object.__setattr__(self, "table", dict(self.table))
        object.__setattr__(self, "strategies", protos)
        object.__setattr__(self, "preemptive", frozenset(self.preemptive))
        object.__setattr__(self, "min_confidence", float(c))

    def strategy_name(self, detection: Detection) -> str | None:
        """The name of the strategy ``detection`` starts, or None for no reaction.

        Raises:
            TypeError: ``detection`` is not a :class:`detection.base.Detection`.
        """
        if not isinstance(detection, Detection):
            raise TypeError(f"detection must be a detection.base.Detection, got {detection!r}")
        if detection.label != NO_COLLISION and detection.confidence < self.min_confidence:
            return self.low_confidence_strategy
        return self.label_strategy(detection.label)

    def label_strategy(self, label: str) -> str | None:
        """The name of the strategy the table gives ``label``, whatever the confidence (None: no reaction).

        >>> ReactionPolicy().label_strategy("cardboard")
        'retry'
        """
        if label == NO_COLLISION:
            return None
        return self.table[label] if label in self.table else self.unknown_strategy

    def choose(self, detection: Detection) -> Strategy | None:
        """A fresh (unstarted) instance of the strategy ``detection`` starts, or None for no reaction."""
        name = self.strategy_name(detection)
        return None if name is None else self.strategies[name].fresh()

    def preempts(self, name: str) -> bool:
        """Whether the strategy called ``name`` replaces a running non-preemptive strategy."""
        return name in self.preemptive

    def describe(self) -> dict[str, Any]:
        """The policy as JSON-simple data, for reports: the table, the fallbacks, the threshold, the preemptive set."""
        return {
            "table": dict(self.table),
            "unknown_strategy": self.unknown_strategy,
            "low_confidence_strategy": self.low_confidence_strategy,
            "min_confidence": self.min_confidence,
            "preemptive": sorted(self.preemptive),
            "strategies": {name: type(proto).__name__ for name, proto in self.strategies.items()},
        }

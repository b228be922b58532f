"""Which detection goes to which strategy: the :class:`ReactionWrapper`'s arbitration as a pure object.

The wrapper acts on a detection's *onset* (a report whose label differs from the previous step's:
a detector that holds its class repeats it, and the repeats start nothing). For an onset,
:meth:`Arbiter.decide` answers one :class:`Decision`, from the policy and the running strategy's
name alone:

* no strategy for the detection (the policy maps its label to none): ``NONE``;
* no strategy running: ``START`` the policy's strategy;
* the running strategy's own class (the policy's strategy for the detection, or for its label
  whatever the confidence, is the running one): ``NOTIFY`` it;
* an unnamed contact (label ``"collision"``): ``OFFER`` it to the running strategy first (a Retry's
  approach or an OpenLid's handle push may claim it); if it does not, ``otherwise`` says what
  follows (the next two rules);
* a preemptive strategy (by default Stop and Retract) while a non-preemptive one runs: ``PREEMPT``;
* else ``IGNORE``.

The object holds no state and calls no strategy; the wrapper carries the decision out.

Example:
    >>> from envs.contract import Detection
    >>> arb = Arbiter(ReactionPolicy())
    >>> arb.decide(Detection(time_s=0.1, label="hand", confidence=0.9), previous_label=None, running="retry")
    Decision(action='preempt', strategy='retract', otherwise=None)
"""

from __future__ import annotations

from dataclasses import dataclass

from envs.contract import COLLISION, Detection
from reaction.policy import ReactionPolicy

__all__ = ["IGNORE", "NONE", "NOTIFY", "OFFER", "PREEMPT", "START", "Arbiter", "Decision"]

NONE, START, NOTIFY, OFFER, PREEMPT, IGNORE = "none", "start", "notify", "offer", "preempt", "ignore"


@dataclass(frozen=True, kw_only=True)
class Decision:
    """What to do with one detection.

    Attributes:
        action: one of ``none`` (not an onset, or no strategy for it), ``start``, ``notify``,
            ``offer``, ``preempt``, ``ignore``.
        strategy: the policy's name of the strategy to start (``start``, ``preempt``), else None.
        otherwise: for ``offer``, the decision if the running strategy does not claim the contact
            (``preempt`` or ``ignore``); else None.
    """

    action: str
    strategy: str | None = None
    otherwise: Decision | None = None

    def __post_init__(self) -> None:
        if self.action not in (NONE, START, NOTIFY, OFFER, PREEMPT, IGNORE):
            raise ValueError(
                f"action must be one of {', '.join((NONE, START, NOTIFY, OFFER, PREEMPT, IGNORE))}, got {self.action!r}"
            )
        if (self.action in (START, PREEMPT)) != (self.strategy is not None):
            raise ValueError(f"a {self.action!r} decision {'needs' if self.strategy is None else 'takes no'} strategy")
        if (self.action == OFFER) != (self.otherwise is not None):
            raise ValueError(f"only an 'offer' has an otherwise; got {self.action!r} with otherwise={self.otherwise!r}")


class Arbiter:
    """The arbitration rules of the module docstring, for one :class:`ReactionPolicy`.

    Raises:
        TypeError: ``policy`` is not a :class:`ReactionPolicy`.
    """

    def __init__(self, policy: ReactionPolicy) -> None:
        if not isinstance(policy, ReactionPolicy):
            raise TypeError(f"policy must be a ReactionPolicy, got {policy!r}")
        self.policy = policy

    @staticmethod
    def is_onset(detection: Detection | None, previous_label: str | None) -> bool:
        """Whether ``detection`` starts something: a report whose label is not the previous step's."""
        return detection is not None and detection.label != previous_label

    def decide(self, detection: Detection | None, *, previous_label: str | None, running: str | None) -> Decision:
        """The decision for this step's detection, given the previous step's label and the running strategy."""
        if not self.is_onset(detection, previous_label):
            return Decision(action=NONE)
        assert detection is not None
        name = self.policy.strategy_name(detection)
        if name is None:
            return Decision(action=NONE)
        if running is None:
            return Decision(action=START, strategy=name)
        if name == running or self.policy.label_strategy(detection.label) == running:
            return Decision(action=NOTIFY)
        if self.policy.preempts(name) and not self.policy.preempts(running):
            after = Decision(action=PREEMPT, strategy=name)
        else:
            after = Decision(action=IGNORE)
        if detection.label == COLLISION:
            return Decision(action=OFFER, otherwise=after)
        return after

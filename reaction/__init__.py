"""impactgym reaction: what the arm does once a detector has felt a contact.

``reaction.strategies`` holds the strategies, small state machines that command the env's twist
action (:class:`Stop`, :class:`Retract`, :class:`Retry`, :class:`OpenLid`, :class:`Continue`);
``reaction.policy`` maps a :class:`detection.base.Detection` to one (:class:`ReactionPolicy`); and
``reaction.wrapper`` is the Gymnasium wrapper that runs it over the agent's actions
(:class:`ReactionWrapper`, on top of a detection wrapper). It knows the detection result type and the
envs' action contract, and imports nothing from ``envs`` (no PyBullet).

Whole episodes are in two modules this package does not import (they make PackItem envs):
``reaction.episode`` (``load_detector``, the demo's detector stack; ``make_env``; ``run_episode``
and its ``EpisodeResult``) and ``reaction.evaluation`` (many episodes, scored as
``scripts.evaluate_reaction`` prints them).
"""

from __future__ import annotations

from reaction.policy import HUMAN_LABELS, LID_LABELS, RETRY_LABELS, ReactionPolicy, default_strategies, default_table
from reaction.strategies import (
    DEFAULT_RETRY_OFFSETS_M,
    MAX_LINEAR_SPEED_MPS,
    Continue,
    OpenLid,
    Retract,
    Retry,
    Stop,
    Strategy,
    approach_direction,
)
from reaction.wrapper import ReactionWrapper

__all__ = [
    "DEFAULT_RETRY_OFFSETS_M",
    "HUMAN_LABELS",
    "LID_LABELS",
    "MAX_LINEAR_SPEED_MPS",
    "RETRY_LABELS",
    "Continue",
    "OpenLid",
    "ReactionPolicy",
    "ReactionWrapper",
    "Retract",
    "Retry",
    "Stop",
    "Strategy",
    "approach_direction",
    "default_strategies",
    "default_table",
]

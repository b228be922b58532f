"""reaction.learning: the setup's checks, the policy metadata it is rebuilt from, and one real agent step."""

from __future__ import annotations

import numpy as np
import pytest

from detection.contact import ContactDetector
from envs.agents.learning import ApproachGuard
from envs.tasks.pack_item import BODIES, LID_MATERIALS, PACKAGING_MATERIALS
from reaction.learning import RIGHT_STRATEGIES, SUCCESS_SCENES, LearningSetup, learning_detector, make_learning_env
from reaction.policy import ReactionPolicy


def test_setup_checks_the_agent_step_against_the_control_step() -> None:
    setup = LearningSetup()
    assert (setup.control_dt_s, setup.agent_step_s, setup.hold_steps) == (0.001, 0.02, 20)
    assert LearningSetup(control_dt_s=0.01, agent_step_s=0.01).hold_steps == 1
    with pytest.raises(ValueError, match=r"whole multiple of control_dt_s=0.002 s, got 0.005 s"):
        LearningSetup(control_dt_s=0.002, agent_step_s=0.005)
    with pytest.raises(ValueError, match="agent_step_s"):
        LearningSetup(control_dt_s=0.01, agent_step_s=0.005)  # shorter than the control step
    with pytest.raises(ValueError, match="agent_step_s"):
        LearningSetup(agent_step_s=0.5)


def test_setup_for_a_policy_reads_its_metadata() -> None:
    assert LearningSetup.for_policy({"control_dt_s": 0.001, "agent_step_s": 0.02}).hold_steps == 20
    old = LearningSetup.for_policy({"control_dt_s": 0.01})  # saved before the agent step existed
    assert (old.control_dt_s, old.agent_step_s, old.hold_steps) == (0.01, 0.01, 1)
    assert LearningSetup.for_policy({}, reaction=False).reaction is False
    assert old.speed_limit == "axis"  # saved before the norm limit: as it was trained
    assert LearningSetup.for_policy({"speed_limit": "norm"}).speed_limit == "norm" == LearningSetup().speed_limit
    with pytest.raises(ValueError, match="speed_limit"):
        LearningSetup(speed_limit="fast")
    assert old.approach_guard is None and LearningSetup().approach_guard == ApproachGuard()
    again = LearningSetup.for_policy(LearningSetup().to_dict())
    assert again == LearningSetup() and again.to_dict()["approach_guard"] == ApproachGuard().to_dict()
    with pytest.raises(ValueError, match="approach_guard"):
        LearningSetup(approach_guard={"top_m": 0.2})
    with pytest.raises(ValueError, match="charge_misreads"):
        LearningSetup(charge_misreads=1)


def test_right_strategies_are_what_the_reaction_policy_starts_for_each_scenes_obstacle() -> None:
    policy = ReactionPolicy()
    assert {policy.label_strategy(m) for m in PACKAGING_MATERIALS} == set(RIGHT_STRATEGIES["packaging"])
    assert {policy.label_strategy(m) for m in LID_MATERIALS} == set(RIGHT_STRATEGIES["closed_box"])
    assert {policy.label_strategy(b) for b in BODIES} <= set(RIGHT_STRATEGIES["human"])
    assert set(RIGHT_STRATEGIES) == set(SUCCESS_SCENES) - {"free"} | {"human"}


def test_one_agent_step_is_twenty_env_steps_under_the_demo_detector() -> None:
    assert isinstance(learning_detector(0.001), ContactDetector)
    with make_learning_env(LearningSetup(), {"free": 1.0}) as env:
        x, info = env.reset(seed=0)
        assert x.shape == (6,) and env.action_space.shape == (3,)
        t0 = float(info["time_s"])
        x, reward, terminated, truncated, info = env.step(np.array([0.0, 0.0, -1.0], np.float32))
        assert info["env_steps"] == 20 and not (terminated or truncated)
        assert float(info["time_s"]) - t0 == pytest.approx(0.02, abs=1e-9)
        assert x[5] < 0.0  # the tool has begun to descend (ee_vel z, in 0.1 m/s)
        assert np.isfinite(reward)

"""ReactionWrapper on a stub env with no physics: override, report, reset, bad input, each strategy end to end."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from reaction_stubs import DT_S, PointEnv, RegionDetector, ScriptedDetection, StubLid, TimedDetector, down

from detection.base import NO_COLLISION, Detection
from reaction import ReactionPolicy, ReactionWrapper, Retry, Stop, default_table

KEYS = {"strategy", "state", "started_s", "latency_s", "detection_label", "overriding", "details", "history"}
LID = {"hinge_m": (0.0, 0.1, 0.1), "axis": (-1.0, 0.0, 0.0), "handle_m": (0.0, -0.1, 0.1), "open_angle_rad": 1.75}


def _make(detector, policy: ReactionPolicy | None = None, **env_kwargs) -> ReactionWrapper:
    return ReactionWrapper(ScriptedDetection(PointEnv(**env_kwargs), detector), policy)


def _timed(phases, steps: int) -> list[dict]:
    """The reaction reports of a run on the stub under scripted ``(from_s, to_s, label, confidence)`` phases."""
    with _make(TimedDetector(phases)) as env:
        env.reset()
        return _run(env, steps)


def _run(env: ReactionWrapper, steps: int, action=None, until=None) -> list[dict]:
    """Step with the agent's action; the reaction reports, one per step."""
    action = down() if action is None else action
    reports = []
    for _ in range(steps):
        *_, info = env.step(action)
        reports.append(info["reaction"])
        if until is not None and until(info):
            break
    return reports


def test_agent_action_before_the_detection_and_the_strategy_after() -> None:
    with _make(TimedDetector([(0.050, 1.0, "hand", 0.9)])) as env:
        _, info = env.reset(seed=0)
        assert info["reaction"]["strategy"] is None and info["reaction"]["history"] == ()
        reports = _run(env, 600)
        applied = np.array(env.unwrapped.applied)
        assert np.all(applied[:50] == down())  # the detection is in step 49's info: acted on in step 50
        assert [r["overriding"] for r in reports[:50]] == [False] * 50
        assert reports[49]["strategy"] is None
        first = reports[50]
        assert first["strategy"] == "retract" and first["overriding"] is True and first["state"] == "backing_off"
        assert first["started_s"] == pytest.approx(0.050) and first["latency_s"] == pytest.approx(0.0)
        assert first["detection_label"] == "hand"
        assert np.allclose(first["details"]["normal"], (0.0, 0.0, 1.0))  # against the downward approach
        # The retract turns the command upward no faster than max_accel x horizon (0.06 m/s) away
        # from the measured velocity (the point follows its command at once).
        assert applied[50][2] == pytest.approx((-0.1 + 0.06) / 0.5, abs=1e-6)
        assert applied[52][2] > 0.0 and np.all(applied[50:, 3:] == 0.0)
        assert reports[-1]["state"] == "holding" and reports[-1]["overriding"] is True
        z0 = 0.15 - 0.1 * 0.050
        assert env.unwrapped.pos[2] == pytest.approx(z0 + 0.03, abs=1e-3)


def test_report_keys_latency_and_history() -> None:
    late = Detection(time_s=0.040, label="collision", confidence=0.9)  # decided at 40 ms, reported from 50 ms
    with _make(lambda obs, info: late if info["time_s"] >= 0.050 - 1e-9 else None) as env:
        _, info = env.reset()
        assert set(info["reaction"]) == KEYS
        reports = _run(env, 160)  # the Stop holds once it has been at rest for its rest_hold_s
        r = reports[50]
        assert set(r) == KEYS
        assert r["strategy"] == "stop" and r["started_s"] == pytest.approx(0.050)
        assert r["latency_s"] == pytest.approx(0.010)
        assert r["details"]["category"] == 1
        history = reports[-1]["history"]
        events = [(e[1], e[2]) for e in history]
        assert events == [("stop", "started by collision"), ("stop", "braking"), ("stop", "holding")]
        assert history[0][0] == pytest.approx(0.050)
        rest = reports[-1]["details"]["at_rest_time_s"]
        assert rest == pytest.approx(0.050 + 0.1 / 5.0, abs=2e-3)  # 0.1 m/s at 5 m/s^2
        assert history[2][0] == pytest.approx(rest + Stop().rest_hold_s)  # "holding" once at rest for rest_hold_s


def test_reset_clears_the_strategy_and_the_history() -> None:
    with _make(TimedDetector([(0.020, 0.030, "collision", 0.9)])) as env:
        env.reset()
        _run(env, 60)
        assert env.strategy is not None
        _, info = env.reset()
        assert env.strategy is None
        assert info["reaction"] == {
            "strategy": None,
            "state": None,
            "started_s": None,
            "latency_s": None,
            "detection_label": None,
            "overriding": False,
            "details": {},
            "history": (),
        }
        reports = _run(env, 10)
        assert not any(r["overriding"] for r in reports)
        assert np.all(np.array(env.unwrapped.applied) == down())


@pytest.mark.parametrize("bad", [np.zeros(5), [0.0, 0.0, np.nan, 0.0, 0.0, 0.0], "fast", None, np.zeros((2, 3))])
def test_bad_actions_are_refused_even_while_overriding(bad) -> None:
    with _make(TimedDetector([(0.002, 1.0, "collision", 0.9)])) as env:
        env.reset()
        with pytest.raises(ValueError, match="action must be 6 finite numbers"):
            env.step(bad)
        _run(env, 5)
        assert env.strategy is not None
        with pytest.raises(ValueError, match=r"got .*(nan|fast|None|0\.)"):
            env.step(bad)


def test_an_env_without_detection_is_refused_at_the_first_step() -> None:
    with ReactionWrapper(PointEnv()) as env:
        env.reset()
        with pytest.raises(RuntimeError, match=r"info\['detection'\].*DetectionWrapper"):
            env.step(down())


def test_a_detection_of_the_wrong_type_is_refused() -> None:
    with _make(lambda obs, info: "foam") as env:
        env.reset()
        with pytest.raises(TypeError, match="'foam'"):
            env.step(down())


def test_step_before_reset_and_bad_constructor_arguments() -> None:
    inner = ScriptedDetection(PointEnv(), lambda obs, info: None)
    with pytest.raises(RuntimeError, match="reset"):
        ReactionWrapper(inner).step(down())
    with pytest.raises(TypeError, match="ReactionPolicy"):
        ReactionWrapper(inner, {"foam": "stop"})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="info_key"):
        ReactionWrapper(inner, info_key="")
    with pytest.raises(ValueError, match=r"history_s.*0"):
        ReactionWrapper(inner, history_s=0)
    with pytest.raises(ValueError, match=r"max_history.*0"):
        ReactionWrapper(inner, max_history=0)
    with pytest.raises(ValueError, match=r"max_accel_mps2.*-1"):
        ReactionWrapper(inner, max_accel_mps2=-1.0)
    inner.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
    with pytest.raises(ValueError, match=r"\(6,\) Box"):
        ReactionWrapper(inner)
    w = ReactionWrapper(ScriptedDetection(PointEnv(), lambda obs, info: None), history_s=0.02)
    assert w._saved_kwargs["history_s"] == 0.02 and isinstance(w, gym.utils.RecordConstructorArgs)


def test_no_collision_and_no_detection_leave_the_agent_in_control() -> None:
    with _make(TimedDetector([(0.010, 1.0, NO_COLLISION, 0.95)])) as env:
        env.reset()
        reports = _run(env, 50)
        assert all(r["strategy"] is None and not r["overriding"] for r in reports)


def test_retry_finds_the_way_beside_a_small_block_and_hands_back() -> None:
    block = RegionDetector("foam", (-0.02, -0.02, -1.0), (0.02, 0.02, 0.1))
    with _make(block) as env:
        env.reset()
        reports = _run(env, 4000, until=lambda info: info["reaction"]["state"] == "done")
        last = reports[-1]
        assert last["strategy"] == "retry" and last["state"] == "done" and last["overriding"] is False
        assert last["details"]["tries"] == 1 and block.phases == 1
        pos = env.unwrapped.pos
        assert pos[0] == pytest.approx(0.04, abs=1e-3) and pos[2] == pytest.approx(0.09, abs=1e-3)
        n = len(env.unwrapped.applied)
        assert np.all(env.unwrapped.applied[-1] == down())  # the hand-back step applies the agent's action
        after = _run(env, 20)
        assert all(r["strategy"] is None and not r["overriding"] for r in after)
        assert np.all(np.array(env.unwrapped.applied[n:]) == down())
        events = [e[2] for e in last["history"]]
        assert events == ["started by foam", "backing_off", "shifting", "approaching", "done", "handed back"]


def test_retry_gives_up_after_max_tries_against_a_wide_block() -> None:
    block = RegionDetector("foam", (-1.0, -1.0, -1.0), (1.0, 1.0, 0.1))
    policy = ReactionPolicy(strategies={"retry": Retry(max_tries=3, approach_speed_mps=0.1)})
    with _make(block, policy) as env:
        env.reset()
        reports = _run(env, 5000)
        last = reports[-1]
        assert last["strategy"] == "retry" and last["state"] == "gave_up" and last["overriding"] is True
        assert last["details"]["tries"] == 3 and block.phases == 4
        assert np.all(np.array(env.unwrapped.applied[-200:]) == 0.0)
        assert [e[2] for e in last["history"]].count("notified by foam") == 3


def test_an_unnamed_contact_fails_a_retrys_approach_and_stops_anything_else() -> None:
    # foam under the start; under the first offset (+x) a contact no classifier names
    foam = RegionDetector("foam", (-0.02, -0.02, -1.0), (0.02, 0.02, 0.1))
    unnamed = RegionDetector("collision", (0.02, -0.02, -1.0), (0.06, 0.02, 0.1))
    with _make(lambda obs, info: foam(obs, info) or unnamed(obs, info)) as env:
        env.reset()
        reports = _run(env, 8000, until=lambda info: info["reaction"]["state"] == "done")
        last = reports[-1]
        assert last["strategy"] == "retry" and last["state"] == "done" and last["details"]["tries"] == 2
        assert "notified by collision" in [e[2] for e in last["history"]] and unnamed.phases == 1
        assert env.unwrapped.pos[0] == pytest.approx(-0.04, abs=1e-3)  # the second offset
    # while the Retry backs off, the same contact is not its own: the policy's Stop replaces it
    reports = _timed([(0.050, 0.060, "foam", 0.9), (0.070, 0.080, "collision", 0.9)], 150)
    assert reports[-1]["strategy"] == "stop"
    assert (pytest.approx(0.070), "retry", "preempted by stop") in reports[-1]["history"]


def test_a_safety_detection_preempts_a_retry_but_nothing_replaces_a_stop() -> None:
    reports = _timed([(0.050, 0.060, "foam", 0.9), (0.200, 0.300, "hand", 0.9)], 250)
    assert reports[100]["strategy"] == "retry" and reports[-1]["strategy"] == "retract"
    assert reports[-1]["started_s"] == pytest.approx(0.200)
    assert (pytest.approx(0.200), "retry", "preempted by retract") in reports[-1]["history"]
    reports = _timed([(0.050, 0.060, "collision", 0.9), (0.200, 0.300, "hand", 0.9)], 250)
    assert reports[-1]["strategy"] == "stop"
    assert (pytest.approx(0.200), "stop", "ignored hand") in reports[-1]["history"]


def test_continue_hands_back_in_its_own_step_and_a_held_detection_does_not_restart_it() -> None:
    policy = ReactionPolicy(table={**default_table(), "foam": "continue"})
    with _make(TimedDetector([(0.010, 0.100, "foam", 0.9)]), policy) as env:
        env.reset()
        reports = _run(env, 150)
        assert np.all(np.array(env.unwrapped.applied) == down())
        assert reports[10]["strategy"] == "continue" and reports[10]["state"] == "done"
        assert not any(r["overriding"] for r in reports)
        events = [e[2] for e in reports[-1]["history"]]
        assert events == ["started by foam", "done", "handed back"]


def test_low_confidence_stops() -> None:
    reports = _timed([(0.010, 1.0, "foam", 0.3)], 30)
    assert reports[-1]["strategy"] == "stop" and reports[-1]["detection_label"] == "foam"


def test_a_low_confidence_detection_of_the_running_strategys_class_is_handed_to_it_not_a_stop() -> None:
    # A Retry runs on cardboard; its class again at low confidence is its own contact (notified),
    # a body part at low confidence is not (a Stop replaces the Retry).
    reports = _timed([(0.050, 0.060, "cardboard", 0.9), (0.200, 0.210, "cardboard", 0.3)], 250)
    assert reports[-1]["strategy"] == "retry"
    assert (pytest.approx(0.200), "retry", "ignored cardboard") in reports[-1]["history"]
    reports = _timed([(0.050, 0.060, "cardboard", 0.9), (0.200, 0.210, "hand", 0.3)], 250)
    assert reports[-1]["strategy"] == "stop" and reports[-1]["detection_label"] == "hand"
    assert ReactionPolicy().label_strategy("cardboard") == "retry"
    assert ReactionPolicy().label_strategy("collision") == "stop"
    assert ReactionPolicy().label_strategy(NO_COLLISION) is None


def test_open_lid_end_to_end_opens_the_stub_lid_and_hands_back() -> None:
    lid = StubLid(**LID)
    box = RegionDetector("wood", (-0.15, -0.1, 0.0), (0.15, 0.1, 0.1))
    with _make(box, start_m=(0.0, 0.0, 0.12), lid=lid) as env:
        _, info = env.reset()
        assert info["lid"]["angle_rad"] == 0.0
        reports = _run(env, 12000, until=lambda info: info["reaction"]["state"] == "done")
        last = reports[-1]
        assert last["strategy"] == "open_lid" and last["state"] == "done"
        assert lid.angle_rad >= 1.75 and last["details"]["lid_angle_rad"] >= 1.75
        assert reports[-1]["history"][0][1:] == ("open_lid", "started by wood")
        assert len(reports) * DT_S < 8.0
        after = _run(env, 5)
        assert all(r["strategy"] is None for r in after)


def test_open_lid_claims_an_unnamed_contact_while_it_pushes_the_handle() -> None:
    lid = StubLid(**LID)
    box = RegionDetector("wood", (-0.15, -0.1, 0.0), (0.15, 0.1, 0.1))
    pushing = {"on": False}

    def detector(obs, info):
        d = box(obs, info)
        if d is None and pushing["on"]:  # the handle push, felt by the observer only
            return Detection(time_s=info["time_s"], label="collision", confidence=0.9)
        return d

    with _make(detector, start_m=(0.0, 0.0, 0.12), lid=lid) as env:
        env.reset()
        states = []
        for _ in range(12000):
            pushing["on"] = lid.angle_rad > 0.2  # from well into the opening
            *_, info = env.step(down())
            states.append(info["reaction"]["state"])
            if states[-1] == "done":
                break
        assert info["reaction"]["strategy"] == "open_lid" and states[-1] == "done"
        assert "notified by collision" in [e[2] for e in info["reaction"]["history"]]


def test_a_late_report_gets_the_motion_from_before_its_contact_began() -> None:
    # Down for 0.3 s, then a slow slide along +x: a contact reported at 0.8 s that began at 0.3 s.
    for onset, normal in ((0.3, (0.0, 0.0, 1.0)), (None, (-1.0, 0.0, 0.0))):
        late = Detection(time_s=0.8, label="hand", confidence=0.9, onset_s=onset)
        with _make(lambda obs, info, d=late: d if info["time_s"] >= 0.8 - 1e-9 else None) as env:
            _, info = env.reset()
            slide = np.array([0.01 / 0.5, 0.0, 0.0, 0.0, 0.0, 0.0], dtype=np.float32)  # 1 cm/s
            while info["reaction"]["strategy"] is None:
                *_, info = env.step(down() if info["time_s"] < 0.3 - 1e-9 else slide)
            # Retract's normal is against the approach it was handed.
            assert np.allclose(info["reaction"]["details"]["normal"], normal, atol=1e-6)
    with pytest.raises(ValueError, match="onset_s"):
        Detection(time_s=0.1, label="hand", confidence=0.9, onset_s=0.2)

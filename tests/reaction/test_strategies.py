"""Reaction strategies on a point tool with no physics: stop, retract, retry, open the lid, continue."""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from reaction_stubs import DT_S, SCALE_MPS, StubLid, drive

from detection.base import Detection
from reaction import (
    DEFAULT_RETRY_OFFSETS_M,
    Continue,
    OpenLid,
    Retract,
    Retry,
    Stop,
    approach_direction,
)

DET = Detection(time_s=0.5, label="collision", confidence=0.9)
LID = {"hinge_m": (0.0, 0.1, 0.1), "axis": (-1.0, 0.0, 0.0), "handle_m": (0.0, -0.1, 0.1), "open_angle_rad": 1.75}


def _start(strategy, pos, vel, t=0.5, history=None, info=None):
    obs = {"ee_pos": np.asarray(pos, dtype=float), "ee_vel": np.asarray(vel, dtype=float)}
    strategy.start(DET, obs, {"time_s": t, **(info or {})}, ee_vel_history=history)
    return strategy


def _speeds(actions: np.ndarray) -> np.ndarray:
    return np.linalg.norm(actions[:, :3], axis=1) * SCALE_MPS


# ------------------------------------------------------------------------------------------- Stop
def test_stop_category_0_commands_zero_at_once_and_holds_for_ever() -> None:
    s = _start(Stop(category=0), (0.1, 0.0, 0.2), (0.0, 0.0, -0.2))
    assert s.state == "braking"
    pos, actions, states = drive(s, pos_m=(0.1, 0.0, 0.2), vel_mps=(0.0, 0.0, -0.2), t_s=0.5, steps=300)
    assert len(actions) == 300 and not s.done  # it never hands back
    assert np.all(actions == 0.0) and actions.dtype == np.float32
    assert np.allclose(pos[-1], (0.1, 0.0, 0.2))
    # at rest from the second step on (the point model stops at once), "holding" once that has lasted 50 ms
    hold = round(Stop().rest_hold_s / DT_S)
    assert states[: hold + 1] == ["braking"] * (hold + 1) and states[hold + 1 :] == ["holding"] * (299 - hold)
    assert s.report() == {"category": 0, "at_rest_time_s": pytest.approx(0.5 + DT_S), "stopping_distance_m": 0.0}


def test_stop_reports_rest_only_after_the_speed_stays_below_its_threshold() -> None:
    # a rebound: the speed passes zero right after the ramp, then the tool moves back before it settles
    s = Stop(category=0, rest_hold_s=0.05)
    s.start(None, {"ee_pos": np.zeros(3), "ee_vel": np.zeros(3)}, {"time_s": 0.0}, [])
    speeds = [0.0] * 10 + [0.03] * 40 + [0.001] * 100  # still at 10 ms, moving back 10-50 ms, at rest from 50 ms
    states = []
    for k, v in enumerate(speeds):
        s.act({"ee_pos": np.zeros(3), "ee_vel": np.array([v, 0.0, 0.0])}, {"time_s": k * DT_S})
        states.append(s.state)
    assert "holding" not in states[:100]  # the first 10 quiet ms were not rest
    assert states[-1] == "holding" and s.report()["at_rest_time_s"] == pytest.approx(50 * DT_S)
    with pytest.raises(ValueError, match="rest_hold_s"):
        Stop(rest_hold_s=-1.0)


def test_stop_category_1_decelerates_at_the_set_rate_then_holds_zero() -> None:
    v0 = np.array([0.12, 0.0, -0.16])  # 0.2 m/s
    s = _start(Stop(category=1, deceleration_mps2=5.0), (0.0, 0.0, 0.2), v0)
    _, actions, _ = drive(s, pos_m=(0.0, 0.0, 0.2), vel_mps=v0, t_s=0.5, steps=200)
    speeds = _speeds(actions)
    assert speeds[0] == pytest.approx(0.2, abs=1e-6)
    assert np.allclose(np.diff(speeds[:40]), -5.0 * DT_S, atol=1e-6)  # 5 m/s^2 at 1 ms steps
    assert np.all(speeds[40:] == 0.0) and not s.done
    directions = actions[:39, :3] / np.linalg.norm(actions[:39, :3], axis=1, keepdims=True)
    assert np.allclose(directions, v0 / 0.2, atol=1e-6) and np.all(actions[:, 3:] == 0.0)
    rep = s.report()
    assert rep["at_rest_time_s"] == pytest.approx(0.5 + 0.041, abs=1.5e-3)
    assert rep["stopping_distance_m"] == pytest.approx(0.2**2 / (2 * 5.0), rel=0.05)  # v^2 / 2a
    assert s.state == "holding"


def test_stop_category_1_rate_is_the_configured_one() -> None:
    s = _start(Stop(category=1, deceleration_mps2=2.0), (0.0, 0.0, 0.2), (0.0, 0.3, 0.0))
    _, actions, _ = drive(s, pos_m=(0.0, 0.0, 0.2), vel_mps=(0.0, 0.3, 0.0), t_s=0.5, steps=200)
    assert _speeds(actions)[50] == pytest.approx(0.3 - 2.0 * 0.050, abs=1e-6)
    assert _speeds(actions)[150] == 0.0


# ---------------------------------------------------------------------------------------- Retract
def test_retract_moves_the_set_distance_against_the_approach_then_rests() -> None:
    d = np.array([1.0, 0.0, -1.0]) / math.sqrt(2.0)
    history = np.tile(0.1 * d, (50, 1))
    s = _start(Retract(distance_m=0.03, speed_mps=0.1), (0.2, 0.1, 0.3), 0.1 * d, history=history)
    pos, actions, states = drive(s, pos_m=(0.2, 0.1, 0.3), vel_mps=0.1 * d, t_s=0.5, steps=1500)
    assert len(actions) == 1500 and not s.done
    assert np.linalg.norm(pos[-1] - (np.array([0.2, 0.1, 0.3]) - 0.03 * d)) < 1e-3
    assert _speeds(actions).max() <= 0.1 + 1e-6
    assert states[-1] == "holding" and np.all(actions[-500:] == 0.0)
    assert np.allclose(s.report()["normal"], -d)
    assert np.all(actions[:, 3:] == 0.0)


def test_retract_goes_up_when_the_tool_was_still() -> None:
    s = _start(Retract(distance_m=0.02), (0.0, 0.0, 0.1), (0.0, 0.0, 0.0), history=np.zeros((50, 3)))
    pos, _, _ = drive(s, pos_m=(0.0, 0.0, 0.1), vel_mps=(0.0, 0.0, 0.0), steps=1000)
    assert np.linalg.norm(pos[-1] - (0.0, 0.0, 0.12)) < 1e-3


def test_approach_direction_is_the_mean_velocity_direction() -> None:
    rng = np.random.default_rng(0)
    v = np.tile([0.0, 0.1, -0.1], (40, 1)) + rng.normal(0.0, 0.01, (40, 3))
    assert np.allclose(approach_direction(v, still_speed_mps=0.005), np.array([0, 1, -1]) / math.sqrt(2), atol=0.03)
    assert approach_direction(np.full((10, 3), 1e-4), still_speed_mps=0.005) is None
    assert approach_direction(np.zeros((0, 3)), still_speed_mps=0.005) is None


# ------------------------------------------------------------------------------------------ Retry
def _run_retry(retry: Retry, blocked, steps: int = 20000):
    """Point-tool run of a started Retry; ``blocked(pos)`` says where a re-approach is detected again."""
    pos, vel = np.array([0.0, 0.0, 0.1]), np.array([0.0, 0.0, -0.1])
    inside = True
    states, contacts = [], []
    for k in range(steps):
        obs, info = {"ee_pos": pos, "ee_vel": vel}, {"time_s": 0.5 + k * DT_S}
        now = blocked(pos)
        if now and not inside:
            contacts.append(pos.copy())
            retry.notify(Detection(time_s=info["time_s"], label="foam", confidence=0.9), obs, info)
        inside = now
        a = retry.act(obs, info)
        states.append(retry.state)
        if a is None:
            break
        vel = a[:3].astype(float) * SCALE_MPS
        pos = pos + vel * DT_S
    return pos, states, contacts


def test_retry_backs_off_shifts_reapproaches_and_hands_back_when_the_way_is_clear() -> None:
    r = _start(Retry(), (0.0, 0.0, 0.1), (0.0, 0.0, -0.1), history=np.tile([0.0, 0.0, -0.1], (50, 1)))
    pos, states, contacts = _run_retry(r, lambda p: bool(abs(p[0]) < 0.02 and p[2] <= 0.1))
    assert states[-1] == "done" and r.done and contacts == []
    assert [s for i, s in enumerate(states) if i == 0 or s != states[i - 1]] == [
        "backing_off",
        "shifting",
        "approaching",
        "done",
    ]
    assert r.tries == 1 and r.report()["tries"] == 1
    assert pos[2] == pytest.approx(0.1 - 0.01, abs=1e-4)  # pass_depth_m beyond the contact
    assert pos[:2] == pytest.approx(DEFAULT_RETRY_OFFSETS_M[0], abs=1e-3)  # the first offset: +x


def test_retry_gives_up_after_max_tries_and_holds_still() -> None:
    r = _start(Retry(max_tries=3, approach_speed_mps=0.08), (0.0, 0.0, 0.1), (0.0, 0.0, -0.1))
    pos, states, contacts = _run_retry(r, lambda p: bool(p[2] <= 0.1), steps=8000)
    assert r.state == "gave_up" and not r.done and r.tries == 3
    assert len(contacts) == 3
    assert np.allclose(np.array(contacts)[:, :2], [(0.04, 0.0), (-0.04, 0.0), (0.0, 0.04)], atol=1e-3)
    assert pos[2] == pytest.approx(0.13, abs=2e-3)  # backed off once more before holding
    assert states.count("gave_up") > 1000


def test_retry_fails_a_blocked_approach_that_nothing_detects_and_tries_the_next_offset() -> None:
    # A soft insert under the first offset (+x) stops the tool 2 mm above the contact depth, and no
    # detection says so; the second offset (-x) is free.
    r = _start(Retry(), (0.0, 0.0, 0.1), (0.0, 0.0, -0.1), history=np.tile([0.0, 0.0, -0.1], (50, 1)))
    pos = np.array([0.0, 0.0, 0.1])
    states, pressed = [], 0
    for k in range(20000):
        info = {"time_s": 0.5 + k * DT_S}
        a = r.act({"ee_pos": pos, "ee_vel": np.zeros(3)}, info)
        states.append(r.state)
        if a is None:
            break
        new = pos + a[:3].astype(float) * SCALE_MPS * DT_S
        if new[0] > 0.02 and new[2] < 0.102:  # blocked: the tool cannot go deeper here
            new[2], pressed = 0.102, pressed + 1
        pos = new
    changes = [s for i, s in enumerate(states) if i == 0 or s != states[i - 1]]
    assert changes == ["backing_off", "shifting", "approaching", "backing_off", "shifting", "approaching", "done"]
    assert r.tries == 2 and r.report()["blocked"] == 1
    assert pos[:2] == pytest.approx(DEFAULT_RETRY_OFFSETS_M[1], abs=1e-3)
    # it noticed within two checks of stall_s (0.2 s) of pressing
    assert 0 < pressed <= 2 * 0.2 / DT_S + 1


def test_retry_approach_speed_and_axes_follow_the_approach_direction() -> None:
    u = np.array([0.0, 1.0, 0.0])  # a horizontal approach along +y: the pattern lies in x-z
    r = _start(Retry(approach_speed_mps=0.05), (0.0, 0.0, 0.1), 0.1 * u, history=np.tile(0.1 * u, (50, 1)))
    pos, actions, states = drive(r, pos_m=(0.0, 0.0, 0.1), vel_mps=0.1 * u, steps=5000)
    assert states[-1] == "done"
    approaching = actions[[s == "approaching" for s in states[: len(actions)]]]
    assert np.allclose(approaching[-100:, :3] * SCALE_MPS, 0.05 * u, atol=1e-4)
    e1 = np.array([1.0, 0.0, 0.0])
    assert np.allclose(pos[-1], 0.04 * e1 + np.array([0.0, 0.01, 0.1]), atol=1e-3)


# ---------------------------------------------------------------------------------------- OpenLid
def test_open_lid_reaches_the_handle_and_opens_the_lid_then_hands_back() -> None:
    lid = StubLid(**LID)
    s = _start(OpenLid(), (0.0, 0.0, 0.1), (0.0, 0.0, -0.1), info={"lid": lid.info()})
    pos, actions, states = drive(s, pos_m=(0.0, 0.0, 0.1), vel_mps=(0.0, 0.0, -0.1), t_s=0.5, steps=15000, lid=lid)
    assert s.done and states[-1] == "done"
    order = [st for i, st in enumerate(states) if i == 0 or st != states[i - 1]]
    assert order == ["backing_off", "approaching", "descending", "to_handle", "opening", "retreating", "done"]
    assert lid.angle_rad >= 1.75
    assert np.min(np.linalg.norm(pos - np.array(LID["handle_m"]), axis=1)) < 1e-3  # it reached the handle
    opening = pos[1:][[st == "opening" for st in states[: len(actions)]]]
    radial = np.linalg.norm(opening[:, 1:] - np.array([0.1, 0.1]), axis=1)
    assert np.abs(radial - 0.2).max() < 3e-3  # it pushed along the hinge circle
    assert np.all(actions[:, 3:] == 0.0) and _speeds(actions).max() <= 0.15 + 1e-6
    assert s.report()["lid_angle_rad"] >= 1.75
    # pre-grasp: in front of (y < handle) and below the handle, outside the box
    descended = pos[1:][[st == "descending" for st in states[: len(actions)]]][-1]
    assert descended[1] < -0.1 and descended[2] < 0.1


def test_open_lid_moves_out_no_lower_than_it_backed_off_when_the_push_point_lies_below_the_lid() -> None:
    # The push point 10 mm below the hinge's height (a handle touched from below): the opening
    # direction at it leans outwards by 5.7 deg. The contact lies 150 mm along the lid from it.
    geo = {**LID, "handle_m": (0.0, -0.1, 0.09)}
    s = _start(OpenLid(**geo), (0.0, 0.05, 0.11), (0.0, 0.0, -0.1))
    pos, actions, states = drive(s, pos_m=(0.0, 0.05, 0.11), vel_mps=(0.0, 0.0, -0.1), steps=15000)
    assert states[-1] == "done"
    out = pos[1:][[st == "approaching" for st in states[: len(actions)]]]
    assert out[:, 2].max() == pytest.approx(0.14, abs=1e-3)  # backed off 30 mm up
    # level to within the push point's own lean over the 30 mm pre-grasp distance (3 mm), never
    # sinking towards the lid on the way out (the lid-tilted height alone gave 0.122 m)
    assert out[:, 2].min() > 0.14 - 0.0035


def test_open_lid_uses_explicit_geometry_and_the_commanded_arc_without_info() -> None:
    s = _start(OpenLid(**LID, angular_rate_radps=1.0), (0.0, 0.0, 0.1), (0.0, 0.0, -0.1))
    _, _, states = drive(s, pos_m=(0.0, 0.0, 0.1), vel_mps=(0.0, 0.0, -0.1), steps=15000)
    assert states[-1] == "done"
    assert s.report()["commanded_angle_rad"] == pytest.approx(1.75, abs=2e-3)


def test_open_lid_gives_up_and_holds_when_the_lid_does_not_follow() -> None:
    lid = StubLid(**LID, band_m=0.0)  # it never lifts
    s = _start(
        OpenLid(overshoot_rad=0.1, angular_rate_radps=1.0), (0.0, 0.0, 0.1), (0.0, 0.0, -0.1), info={"lid": lid.info()}
    )
    _, actions, states = drive(s, pos_m=(0.0, 0.0, 0.1), vel_mps=(0.0, 0.0, -0.1), steps=6000, lid=lid)
    assert states[-1] == "gave_up" and not s.done and np.all(actions[-100:] == 0.0)
    assert lid.angle_rad == 0.0 and s.report()["commanded_angle_rad"] == pytest.approx(1.85)


def test_open_lid_without_geometry_gives_up_holding_still_and_says_why() -> None:
    # A lid material detected where there is no lid: nothing to open, the arm holds still.
    s = _start(OpenLid(), (0.0, 0.0, 0.1), (0.0, 0.0, -0.1))
    assert s.state == "gave_up" and "info['lid']" in s.report()["reason"]
    obs = {"ee_pos": np.zeros(3), "ee_vel": np.zeros(3)}
    assert np.all(s.act(obs, {"time_s": 0.6}) == 0.0) and not s.done


# --------------------------------------------------------------------------------------- Continue
def test_continue_hands_back_at_once() -> None:
    c = _start(Continue(), (0.0, 0.0, 0.1), (0.0, 0.0, 0.0))
    assert c.done and c.state == "done"
    assert c.act({"ee_pos": np.zeros(3), "ee_vel": np.zeros(3)}, {"time_s": 0.5}) is None


# -------------------------------------------------------------------------------------- protocol
@pytest.mark.parametrize("make", [Stop, Retract, Retry, Continue, lambda: OpenLid(**LID)])
def test_protocol_start_act_reset_fresh(make) -> None:
    s = make()
    assert s.state == "idle" and not s.done
    with pytest.raises(RuntimeError, match="before act"):
        s.act({"ee_pos": np.zeros(3), "ee_vel": np.zeros(3)}, {"time_s": 0.0})
    _start(s, (0.0, 0.0, 0.1), (0.0, 0.0, -0.1))
    with pytest.raises(RuntimeError, match="started already"):
        _start(s, (0.0, 0.0, 0.1), (0.0, 0.0, -0.1))
    copy = s.fresh()
    assert copy is not s and copy.state == "idle" and type(copy) is type(s)
    assert dataclasses.asdict(copy) == dataclasses.asdict(s)
    s.reset()
    assert s.state == "idle"
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.name = "other"  # type: ignore[misc]


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: Stop(category=2), "category must be 0 or 1.*2"),
        (lambda: Stop(deceleration_mps2=0.0), "deceleration_mps2.*0.0"),
        (lambda: Retract(distance_m=-0.01), "distance_m.*-0.01"),
        (lambda: Retract(speed_mps=0.8), "speed_mps.*0.5 m/s.*0.8"),
        (lambda: Retry(max_tries=9), r"max_tries.*\[1, 8\].*9"),
        (lambda: Retry(offsets_m=()), "offsets_m"),
        (lambda: Retry(offsets_m=((0.1, 0.0, 0.0),)), "offsets_m"),
        (lambda: Retry(approach_speed_mps=math.nan), "approach_speed_mps.*nan"),
        (lambda: Retry(stall_s=0.0), "stall_s.*0.0"),
        (lambda: Retry(stall_fraction=1.0), r"stall_fraction.*\(0, 1\).*1.0"),
        (lambda: OpenLid(hinge_m=(0.0, 0.0, 0.0)), "missing.*axis"),
        (lambda: OpenLid(**{**LID, "handle_m": (0.3, 0.1, 0.1)}), "off the hinge axis"),
        (lambda: OpenLid(**{**LID, "axis": (0.0, 0.0, 0.0)}), "non-zero"),
        (lambda: OpenLid(**{**LID, "open_angle_rad": -1.0}), "open_angle_rad.*-1.0"),
    ],
)
def test_bad_settings_are_refused_with_the_value(make, match) -> None:
    with pytest.raises(ValueError, match=match):
        make()


def test_strategies_read_what_they_need() -> None:
    s = Stop()
    with pytest.raises(ValueError, match="time_s"):
        s.start(DET, {"ee_pos": np.zeros(3), "ee_vel": np.zeros(3)}, {})
    with pytest.raises(ValueError, match="ee_vel"):
        s.start(DET, {"ee_pos": np.zeros(3)}, {"time_s": 0.0})


# The episode runners and their scoring (run_episode, evaluation, learning) drive the envs they
# evaluate; the reaction core (strategies, policy, arbiter, wrapper) knows only the contract.
INTEGRATION_MODULES = ("episode.py", "evaluation.py", "learning.py")


def test_reaction_imports_neither_envs_nor_pybullet() -> None:
    """Of envs, the reaction core imports only the contract and the validation module (no PyBullet, no simulation)."""
    root = Path(__file__).resolve().parents[2] / "reaction"
    core = [path for path in root.glob("*.py") if path.name not in INTEGRATION_MODULES]
    assert {"arbiter.py", "policy.py", "strategies.py", "wrapper.py"} <= {path.name for path in core}
    for path in core:
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            for name in names:
                top = name.split(".")[0]
                if name in ("envs.contract", "envs.validate"):
                    continue
                assert top not in ("envs", "pybullet", "torch"), f"{path.name} imports {name}"
                assert name.split(".")[:2] != ["detection", "wrapper"], f"{path.name} imports {name}"

"""Fuzzed make kwargs, reset options and actions of ImpactProtocol-v0 and PackItem-v0.

Every input is either accepted or refused with a ``ValueError`` (``KwargError`` is one) whose
message names the bad argument; an accepted action is clipped to [-1, 1] (envs.contract.twist_of:
"the clipped, scaled twist"), so the env steps on and its observation stays finite.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import envs
from envs.contract import twist_of

PROTOCOL = "ImpactGym/ImpactProtocol-v0"
PACK = "ImpactGym/PackItem-v0"

# Values a user might put in any slot: numbers of every kind, strings, containers, None.
ANY_VALUE = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.lists(st.floats(-1, 1), max_size=4),
    st.sampled_from(["panda", "iiwa", "xarm6", "metal", "foam", "C2", "C3", "human", "closed_box", "random"]),
)

PROTOCOL_KWARGS = (
    "robot",
    "material",
    "location",
    "direction_deg",
    "speed_mps",
    "control_dt_s",
    "azimuth_deg",
    "location_offset_m",
    "specimen_spread",
    "flatten_imu",
    "episode_s",
)
PACK_KWARGS = ("scene", "packaging_material", "lid_material", "body", "positioning_error_m", "episode_s", "flatten_imu")


def _names_it(exc: BaseException, name: str) -> bool:
    return name in str(exc)


@pytest.fixture(scope="module")
def protocol_env():
    with gym.make(PROTOCOL, episode_s=0.05) as env:
        env.reset(seed=0)
        yield env


@pytest.fixture(scope="module")
def pack_env():
    with gym.make(PACK, episode_s=0.05) as env:
        env.reset(seed=0)
        yield env


def _make_or_refuse(env_id: str, kwargs: dict) -> None:
    """Make (and close) the env, or check the refusal names one of the kwargs."""
    try:
        env = gym.make(env_id, **kwargs)
    except ValueError as exc:
        assert any(_names_it(exc, k) for k in kwargs), f"{kwargs!r}: {exc}"
        return
    env.close()


@given(kwargs=st.dictionaries(st.sampled_from(PROTOCOL_KWARGS), ANY_VALUE, min_size=1, max_size=2))
def test_protocol_make_kwargs_are_accepted_or_refused_by_name(kwargs):
    _make_or_refuse(PROTOCOL, kwargs)


@given(kwargs=st.dictionaries(st.sampled_from(PACK_KWARGS), ANY_VALUE, min_size=1, max_size=2))
def test_pack_item_make_kwargs_are_accepted_or_refused_by_name(kwargs):
    _make_or_refuse(PACK, kwargs)


@given(name=st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12))
def test_an_unknown_make_kwarg_is_a_kwarg_error(name):
    if name in PROTOCOL_KWARGS or name == "render_mode":
        return
    with pytest.raises(envs.validate.KwargError, match=name):
        gym.make(PROTOCOL, **{name: 1})


@pytest.mark.parametrize("name", ["flatten_imu", "specimen_spread"])
@pytest.mark.parametrize("value", ["false", "no", 0, 1, None])
def test_a_boolean_kwarg_refuses_what_only_reads_as_a_bool(name, value):
    # bool("false") is True: a string or a number here used to switch the option on silently
    with pytest.raises(ValueError, match=f"{name} must be True or False"):
        gym.make(PROTOCOL, **{name: value})


def _reset_or_refuse(env, options: dict) -> None:
    try:
        obs, info = env.reset(options=options)
    except ValueError as exc:
        assert any(_names_it(exc, k) for k in options), f"{options!r}: {exc}"
    else:
        for key, value in obs.items():
            assert np.all(np.isfinite(value)), key
        assert math.isfinite(info["time_s"])
    finally:
        env.reset(seed=0)  # the env is shared: leave it usable with its own settings


@given(
    options=st.dictionaries(
        st.sampled_from(("robot", "material", "location", "direction_deg", "speed_mps", "azimuth_deg", "seed")),
        ANY_VALUE,
        min_size=1,
        max_size=2,
    )
)
def test_protocol_reset_options_are_accepted_or_refused_by_name(protocol_env, options):
    _reset_or_refuse(protocol_env, options)


@given(
    options=st.dictionaries(
        st.sampled_from(("scene", "packaging_material", "lid_material", "body", "positioning_error_m", "seed")),
        ANY_VALUE,
        min_size=1,
        max_size=2,
    )
)
def test_pack_item_reset_options_are_accepted_or_refused_by_name(pack_env, options):
    _reset_or_refuse(pack_env, options)


@given(name=st.text(min_size=1, max_size=10))
def test_an_unknown_reset_option_is_refused_with_the_allowed_ones(protocol_env, name):
    if name in protocol_env.unwrapped.task.reset_options or name == "control_dt_s":
        return
    with pytest.raises(ValueError, match="unknown reset options"):
        protocol_env.reset(options={name: 1})


# ------------------------------------------------------------------------------------------ actions
REAL_DTYPES = st.sampled_from([np.float16, np.float32, np.float64, np.int8, np.int64, np.uint8, np.bool_])
SHAPES = hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=7)


@given(action=hnp.arrays(REAL_DTYPES, SHAPES, elements=None))
def test_twist_of_any_real_array(action):
    """A (6,) finite real action is clipped and scaled; anything else is a ValueError saying why."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape == (6,) and np.all(np.isfinite(a)):
        twist = twist_of(action)
        assert np.all(np.abs(twist[:3]) <= 0.5) and np.all(np.abs(twist[3:]) <= 1.0)
        assert np.array_equal(twist, np.clip(a, -1, 1) * np.array([0.5] * 3 + [1.0] * 3))
    else:
        with pytest.raises(ValueError, match="action must"):
            twist_of(action)


@pytest.mark.parametrize(
    "action",
    [
        "abc",
        ["1"] * 6,
        np.zeros(6, complex) + 1j,
        {"vx": 1.0},
        None,
        np.array([object()] * 6),
        [[0.0], [0.0, 0.0]],
        [0.0] * 5 + [None],
    ],
    ids=["str", "str6", "complex", "dict", "none", "objects", "ragged", "none6"],
)
def test_a_non_real_action_is_a_value_error_naming_the_action(action):
    # strings of digits were parsed, complex actions lost their imaginary part with a warning, and
    # objects and dicts raised a bare TypeError from float()
    with pytest.raises(ValueError, match="action must be"):
        twist_of(action)


@given(
    action=hnp.arrays(
        st.sampled_from([np.float32, np.float64]),
        st.sampled_from([(6,), (5,), (7,), (6, 1), (1, 6), ()]),
        elements=st.floats(allow_nan=True, allow_infinity=True, width=32),
    )
)
def test_protocol_steps_on_any_action(protocol_env, action):
    if action.shape == (6,) and np.all(np.isfinite(action)):
        obs, reward, terminated, truncated, _ = protocol_env.step(action)
        assert math.isfinite(reward)
        for key, value in obs.items():
            assert np.all(np.isfinite(value)), key
            assert protocol_env.observation_space[key].contains(value), key
        if terminated or truncated:
            protocol_env.reset(seed=0)
    else:
        with pytest.raises(ValueError, match="action must"):
            protocol_env.step(action)


@given(action=hnp.arrays(np.float64, (6,), elements=st.floats(-1e30, 1e30)))
def test_pack_item_clips_large_actions(pack_env, action):
    obs, reward, terminated, truncated, _ = pack_env.step(action)
    assert math.isfinite(reward)
    assert np.all(np.isfinite(obs["ee_pos"])) and np.all(np.isfinite(obs["joint_pos"]))
    if terminated or truncated:
        pack_env.reset(seed=0)


def test_step_before_reset_and_after_a_refused_reset_is_a_runtime_error():
    with gym.make(PROTOCOL, episode_s=0.05) as env:
        with pytest.raises(RuntimeError, match="reset"):
            env.unwrapped.step(np.zeros(6, np.float32))
        env.reset(seed=0)
        with pytest.raises(ValueError, match="speed_mps"):
            env.reset(options={"speed_mps": 9.0})
        with pytest.raises(RuntimeError, match="reset"):
            env.unwrapped.step(np.zeros(6, np.float32))

"""envs.contract: the action scale, the acceleration limit, the names every layer shares, Detection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.contract import (
    BODY_REGION_NAMES,
    CLASSES,
    MATERIAL_NAMES,
    MAX_ANGULAR_SPEED_RADPS,
    MAX_LINEAR_SPEED_MPS,
    NO_COLLISION,
    SENSOR_KEYS,
    Detection,
    action_of_velocity,
    check_speed,
    limit_acceleration,
    twist_of,
)


def test_twist_is_the_clipped_action_times_the_full_scale() -> None:
    twist = twist_of(np.array([0.5, -2.0, 0.0, 1.0, 0.25, -1.5], np.float32))
    expected = [0.5 * MAX_LINEAR_SPEED_MPS, -MAX_LINEAR_SPEED_MPS, 0.0, MAX_ANGULAR_SPEED_RADPS, 0.25, -1.0]
    assert twist.dtype == np.float64 and twist.tolist() == expected
    with pytest.raises(ValueError, match=r"action must have shape \(6,\), got \(3,\)"):
        twist_of(np.zeros(3))
    with pytest.raises(ValueError, match=r"action must be finite, got \[0.0, inf"):
        twist_of([0.0, math.inf, 0, 0, 0, 0])


def test_action_of_velocity_round_trips_through_twist_of() -> None:
    v = np.array([0.1, -0.2, 0.3])
    a = action_of_velocity(v)
    assert a.dtype == np.float32 and a.shape == (6,) and not a[3:].any()
    np.testing.assert_allclose(twist_of(a)[:3], v, rtol=1e-7)
    assert action_of_velocity([1.0, 0.0, 0.0])[0] == 1.0  # clipped at full scale
    assert action_of_velocity([1.0, 0.0, 0.0], clip=False)[0] == 2.0


def test_acceleration_limit_shortens_the_step_along_itself() -> None:
    cur = np.array([0.1, 0.0, 0.0])
    want = np.array([0.1, 0.3, 0.4])  # a 0.5 m/s step; 0.05 allowed: a tenth of it
    action = np.concatenate([want / MAX_LINEAR_SPEED_MPS, [0.1, 0.2, 0.3]]).astype(np.float32)
    out = limit_acceleration(action, cur, 0.05)
    np.testing.assert_allclose(out[:3] * MAX_LINEAR_SPEED_MPS, [0.1, 0.03, 0.04], rtol=1e-6)
    assert out.dtype == np.float32 and out[3:].tolist() == action[3:].tolist()  # angular part kept
    within = limit_acceleration(action, want, 0.05)
    assert within.tobytes() == action.tobytes() and within is not action  # no limit: the action, a copy


def test_free_braking_leaves_the_braking_axes_alone() -> None:
    # x brakes (same sign, slower), y reverses, z speeds up: only y and z are limited, together.
    cur = np.array([0.3, 0.1, 0.0])
    want = np.array([0.1, -0.2, -0.4])
    action = np.concatenate([want / MAX_LINEAR_SPEED_MPS, np.zeros(3)])
    free = limit_acceleration(action, cur, 0.05, free_braking=True)[:3] * MAX_LINEAR_SPEED_MPS
    step = np.array([-0.3, -0.4]) * (0.05 / 0.5)  # (want - cur) on y, z: norm 0.5
    np.testing.assert_allclose(free, [0.1, 0.1 + step[0], step[1]], rtol=1e-6)
    limited = limit_acceleration(action, cur, 0.05)[:3] * MAX_LINEAR_SPEED_MPS
    full = want - cur
    np.testing.assert_allclose(limited, cur + full * 0.05 / np.linalg.norm(full), rtol=1e-6)


def test_check_speed_is_positive_and_within_the_full_scale() -> None:
    assert check_speed("v", 0.5) == 0.5
    with pytest.raises(ValueError, match=r"v must be at most the action's full scale 0.5 m/s, got 0.6"):
        check_speed("v", 0.6)
    with pytest.raises(ValueError, match=r"v must be a positive number \(m/s\), got 0"):
        check_speed("v", 0)


def test_the_names_have_one_home() -> None:
    from detection import Detection as DetectionFromDetection
    from detection.model import CLASSES as MODEL_CLASSES
    from envs.physics.materials import BODY_REGIONS, MATERIALS

    assert MODEL_CLASSES is CLASSES and CLASSES == (NO_COLLISION, *MATERIAL_NAMES)
    assert tuple(MATERIALS) == MATERIAL_NAMES and BODY_REGIONS == BODY_REGION_NAMES
    assert DetectionFromDetection is Detection


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"time_s": 1.0, "label": "", "confidence": 0.5}, "label must be a non-empty string"),
        ({"time_s": math.nan, "label": "foam", "confidence": 0.5}, "time_s must be a finite"),
        ({"time_s": True, "label": "foam", "confidence": 0.5}, "time_s must be a finite"),
        ({"time_s": 1.0, "label": "foam", "confidence": 1.5}, r"confidence must be in \[0, 1\], got 1.5"),
        ({"time_s": 1.0, "label": "foam", "confidence": 0.5, "onset_s": 1.5}, "onset_s must be None or"),
    ],
)
def test_detection_refuses_bad_fields(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Detection(**kwargs)


def test_detection_accepts_numpy_numbers() -> None:
    d = Detection(time_s=np.float32(0.5), label="foam", confidence=np.float64(0.9), onset_s=np.int64(0))
    assert d.label == "foam" and d.onset_s == 0


def test_the_observation_builder_uses_the_contract_keys_in_order() -> None:
    from envs.observations import sensor_spaces
    from envs.world.sensors import ImuSpec, JointSensorSpec

    spaces = sensor_spaces(ImuSpec(), JointSensorSpec(), dof=7, control_dt_s=0.001, flatten_imu=False)
    assert tuple(spaces) == SENSOR_KEYS and spaces["imu_acc"].shape == (10, 3)

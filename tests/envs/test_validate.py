"""envs.validate: the shared checks accept what they should, refuse the rest naming the value."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.validate import (
    KwargError,
    check_choice,
    check_fraction,
    check_int,
    check_kwargs,
    check_non_negative,
    check_number,
    check_positive,
    check_seed,
    check_vector,
    closest,
    is_number,
)


def test_numbers_are_reals_but_never_bools() -> None:
    assert all(is_number(x) for x in (0, 1.5, np.int64(3), np.float32(0.5), math.inf))
    assert not any(is_number(x) for x in (True, np.bool_(False), "1", None, [1.0], 1j))


@pytest.mark.parametrize(
    ("kwargs", "value", "message"),
    [
        ({"lo": 0, "hi": 60, "lo_open": True, "unit": "s"}, 0.0, r"^x must be a number in \(0, 60\] s, got 0.0$"),
        ({"lo": 0, "hi": 60, "lo_open": True, "unit": "s"}, 61, r"^x must be a number in \(0, 60\] s, got 61$"),
        ({"lo": 0.05, "hi": 0.45, "unit": "m/s"}, math.nan, r"in \[0.05, 0.45\] m/s, got nan$"),
        ({"lo": 0.0, "hi": 1.0, "hi_open": True}, 1.0, r"in \[0.0, 1.0\), got 1.0$"),
        ({}, math.inf, r"^x must be a finite number, got inf$"),
        ({"lo": 2}, 1, r"^x must be a number >= 2, got 1$"),
        ({"hi": 2, "hi_open": True}, 2, r"^x must be a number < 2, got 2$"),
        ({}, True, r"got True$"),
        ({}, "0.5", r"got '0.5'$"),
    ],
)
def test_check_number_refuses_naming_the_range_and_the_value(kwargs: dict, value, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        check_number("x", value, **kwargs)


def test_check_number_returns_a_float_at_the_closed_bounds() -> None:
    assert check_number("x", np.float32(0.25), lo=0.25, hi=0.5) == 0.25
    assert type(check_number("x", np.int64(3), lo=3)) is float
    assert check_positive("x", 1e-12) == 1e-12 and check_non_negative("x", 0) == 0.0
    assert check_fraction("x", 1) == 1.0 and check_fraction("x", 0.5, open_interval=True) == 0.5
    with pytest.raises(ValueError, match=r"^x must be a positive number \(m/s\^2\), got 0$"):
        check_positive("x", 0, unit="m/s^2")
    with pytest.raises(ValueError, match=r"^x must be a number >= 0, got -0.1$"):
        check_non_negative("x", -0.1)
    with pytest.raises(ValueError, match=r"\(0, 1\), got 0$"):
        check_fraction("x", 0, open_interval=True)


def test_check_int_and_seed() -> None:
    assert check_int("n", np.int32(4), lo=1, hi=4) == 4 and type(check_int("n", np.int32(4))) is int
    assert check_seed(0) == 0
    for bad, message in (
        (True, r"^n must be an integer >= 1, got True$"),
        (2.0, r"got 2.0$"),
        (0, r"got 0$"),
    ):
        with pytest.raises(ValueError, match=message):
            check_int("n", bad, lo=1)
    with pytest.raises(ValueError, match=r"^n must be an integer in \[1, 8\], got 9$"):
        check_int("n", 9, lo=1, hi=8)
    with pytest.raises(ValueError, match=r"^n must be an integer <= 0, got 1$"):
        check_int("n", 1, hi=0)
    with pytest.raises(ValueError, match=r"^seed must be an integer >= 0, got -1$"):
        check_seed(-1)


def test_check_choice_names_the_allowed_and_the_closest() -> None:
    assert check_choice("scene", "free", ("packaging", "free")) == "free"
    with pytest.raises(ValueError, match=r"^unknown scene 'fre'; allowed: packaging, free \(did you mean 'free'\?\)$"):
        check_choice("scene", "fre", ("packaging", "free"))
    with pytest.raises(ValueError, match=r"^unknown scene 'zzz'; allowed: packaging, free$"):
        check_choice("scene", "zzz", ("packaging", "free"))
    with pytest.raises(ValueError, match=r"^unknown scene 3; allowed"):
        check_choice("scene", 3, ("packaging", "free"))
    assert closest("materal", ("material", "robot")) == "material" and closest(3, ("a",)) is None


def test_check_vector() -> None:
    v = check_vector("p", [1, 2, 3], 3)
    assert v.dtype == np.float64 and v.tolist() == [1.0, 2.0, 3.0]
    for bad in ([1, 2], [1, 2, math.nan], "abc", None):
        with pytest.raises(ValueError, match=r"^p must be 3 finite numbers \(m\), got"):
            check_vector("p", bad, 3, unit="m")


def test_check_kwargs_names_the_valid_ones_and_the_closest() -> None:
    check_kwargs({"speed_mps": 0.1}, ("speed_mps", "material"), "Env")
    with pytest.raises(KwargError) as caught:
        check_kwargs({"material": "foam", "speed": 0.1}, ("speed_mps", "material"), "Env")
    text = str(caught.value)
    assert (
        text == "Env got an unexpected keyword argument 'speed' (did you mean 'speed_mps'?); valid: material, speed_mps"
    )
    assert isinstance(caught.value, TypeError) and isinstance(caught.value, ValueError)
    with pytest.raises(KwargError, match=r"'colour'; valid: material$"):
        check_kwargs(("colour",), ("material",), "Env")

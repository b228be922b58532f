"""The shared input checks of every layer, with one wording of their error messages.

Each check takes the argument's name and value, raises a ``ValueError`` that names the bad value
and what is allowed, and returns the value in its plain Python type (``float``, ``int``, ``str``)
so a caller can store it::

    self.episode_s = check_number("episode_s", episode_s, lo=0, hi=60, lo_open=True, unit="s")

* :func:`check_number`: a finite real number (never a ``bool``) within bounds;
  :func:`check_positive`, :func:`check_non_negative`, :func:`check_fraction` name the common ranges.
* :func:`check_bool`: a ``bool`` (or a numpy bool), never a string or a number that reads as one.
* :func:`check_int`: an integer (``int`` or a numpy integer, never a ``bool``) within bounds;
  :func:`check_seed` a non-negative one.
* :func:`check_choice`: one of a tuple of names (the closest one is suggested).
* :func:`check_vector`: a fixed number of finite numbers, as a float64 array.
* :func:`check_kwargs`: the keyword arguments of a constructor (``gym.make``'s kwargs): a
  misspelt one (``speed=``, ``materal=``) names the valid ones and the closest.

This module imports nothing but numpy, so ``detection`` and ``reaction`` use it as well as ``envs``.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "KwargError",
    "check_bool",
    "check_choice",
    "check_fraction",
    "check_int",
    "check_kwargs",
    "check_non_negative",
    "check_number",
    "check_positive",
    "check_seed",
    "check_vector",
    "closest",
    "is_number",
]


class KwargError(TypeError, ValueError):
    """An unknown keyword argument: a ``TypeError`` as Python's own, and a ``ValueError`` as every bad input here."""


def is_number(value: Any) -> bool:
    """True for a real number (``int``, ``float``, numpy integer or floating), False for a ``bool``.

    >>> is_number(1), is_number(np.float32(0.5)), is_number(True), is_number("1")
    (True, True, False, False)
    """
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool | np.bool_)


def _bounds(lo: float, hi: float, lo_open: bool, hi_open: bool, unit: str) -> str:
    """The words for a range: "a positive number (s)", "a number >= 0", "a number in (0, 60] s"."""
    units = f" ({unit})" if unit else ""
    if hi == math.inf:
        if lo == -math.inf:
            return f"a finite number{units}"
        if lo == 0.0:
            return ("a positive number" if lo_open else "a number >= 0") + units
        return f"a number {'>' if lo_open else '>='} {lo}{units}"
    if lo == -math.inf:
        return f"a number {'<' if hi_open else '<='} {hi}{units}"
    units = f" {unit}" if unit else ""
    return f"a number in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}{units}"


def check_number(
    name: str,
    value: Any,
    *,
    lo: float = -math.inf,
    hi: float = math.inf,
    lo_open: bool = False,
    hi_open: bool = False,
    unit: str = "",
) -> float:
    """``value`` as a float: a finite real number (not a bool) in the range from ``lo`` to ``hi``.

    Args:
        name: the argument's name, for the message.
        value: the value to check.
        lo: lower bound (``-inf``: none).
        hi: upper bound (``inf``: none).
        lo_open: exclude ``lo`` itself.
        hi_open: exclude ``hi`` itself.
        unit: the unit named in the message ("s", "m/s"); the bounds are printed as given.

    Raises:
        ValueError: ``value`` is not a number, not finite, or out of range.

    >>> check_number("episode_s", 5, lo=0, hi=60, lo_open=True, unit="s")
    5.0
    >>> check_number("episode_s", 0.0, lo=0, hi=60, lo_open=True, unit="s")
    Traceback (most recent call last):
    ...
    ValueError: episode_s must be a number in (0, 60] s, got 0.0
    >>> check_positive("max_accel_mps2", -1, unit="m/s^2")
    Traceback (most recent call last):
    ...
    ValueError: max_accel_mps2 must be a positive number (m/s^2), got -1
    """
    ok = is_number(value) and math.isfinite(value)
    if ok:
        x = float(value)
        ok = (x > lo if lo_open else x >= lo) and (x < hi if hi_open else x <= hi)
    if not ok:
        raise ValueError(f"{name} must be {_bounds(lo, hi, lo_open, hi_open, unit)}, got {value!r}")
    return float(value)


def check_positive(name: str, value: Any, *, unit: str = "") -> float:
    """``value`` as a float: a finite number > 0 (see :func:`check_number`)."""
    return check_number(name, value, lo=0.0, lo_open=True, unit=unit)


def check_non_negative(name: str, value: Any, *, unit: str = "") -> float:
    """``value`` as a float: a finite number >= 0 (see :func:`check_number`)."""
    return check_number(name, value, lo=0.0, unit=unit)


def check_fraction(name: str, value: Any, *, open_interval: bool = False) -> float:
    """``value`` as a float in [0, 1], or in (0, 1) with ``open_interval`` (see :func:`check_number`)."""
    return check_number(name, value, lo=0, hi=1, lo_open=open_interval, hi_open=open_interval)


def check_int(name: str, value: Any, *, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an int: an ``int`` or numpy integer (not a bool) in ``[lo, hi]``.

    Raises:
        ValueError: ``value`` is not an integer or out of range.

    >>> check_int("max_history", np.int64(3), lo=1)
    3
    """
    ok = isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)
    ok = ok and (lo is None or value >= lo) and (hi is None or value <= hi)
    if not ok:
        if lo is not None and hi is not None:
            what = f"an integer in [{lo}, {hi}]"
        elif lo is not None:
            what = f"an integer >= {lo}"
        elif hi is not None:
            what = f"an integer <= {hi}"
        else:
            what = "an integer"
        raise ValueError(f"{name} must be {what}, got {value!r}")
    return int(value)


def check_bool(name: str, value: Any) -> bool:
    """``value`` as a bool: ``True`` or ``False`` (a numpy bool too); ``"false"`` or ``0`` is refused.

    >>> check_bool("flatten_imu", np.True_)
    True
    """
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def check_seed(value: Any, *, name: str = "seed") -> int:
    """``value`` as an int: a non-negative integer (a seed)."""
    return check_int(name, value, lo=0)


def closest(name: str, allowed: Iterable[str]) -> str | None:
    """The allowed name closest to ``name`` (difflib), or None when none is close.

    >>> closest("materal", ("material", "robot", "speed_mps"))
    'material'
    """
    found = difflib.get_close_matches(name, list(allowed), n=1, cutoff=0.5) if isinstance(name, str) else []
    return found[0] if found else None


def check_choice(name: str, value: Any, allowed: Iterable[str]) -> str:
    """``value``: one of the names ``allowed``.

    Raises:
        ValueError: naming the allowed names and, where one is close, the likely one.

    >>> check_choice("scene", "packagin", ("packaging", "free"))
    Traceback (most recent call last):
    ...
    ValueError: unknown scene 'packagin'; allowed: packaging, free (did you mean 'packaging'?)
    """
    choices = tuple(allowed)
    if not isinstance(value, str) or value not in choices:
        near = closest(value, choices)
        hint = f" (did you mean {near!r}?)" if near is not None else ""
        raise ValueError(f"unknown {name} {value!r}; allowed: {', '.join(choices)}{hint}")
    return value


def check_vector(name: str, value: Any, size: int, *, unit: str = "") -> NDArray[np.float64]:
    """``value`` as a (size,) float64 array of finite numbers (any array-like of that many numbers).

    Raises:
        ValueError: ``value`` is not ``size`` finite numbers.
    """
    try:
        v = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        v = np.full(1, np.nan)
    if v.shape != (size,) or not np.all(np.isfinite(v)):
        units = f" ({unit})" if unit else ""
        raise ValueError(f"{name} must be {size} finite numbers{units}, got {value!r}")
    return v


def check_kwargs(given: Iterable[str], valid: Iterable[str], where: str) -> None:
    """Refuse keyword arguments that ``where`` does not take, naming the valid ones and the closest.

    Args:
        given: the keyword names passed (a kwargs dict works).
        valid: the keyword names ``where`` takes.
        where: who takes them, for the message (an env id or class name).

    Raises:
        KwargError: (a ``TypeError`` and a ``ValueError``) for the first unknown name.

    >>> check_kwargs({"materal": "foam"}, ("material",), "f")
    Traceback (most recent call last):
    ...
    envs.validate.KwargError: f got an unexpected keyword argument 'materal' (did you mean 'material'?); valid: material
    """
    names = tuple(valid)
    for key in given:
        if key not in names:
            near = closest(key, names)
            hint = f" (did you mean {near!r}?)" if near is not None else ""
            raise KwargError(
                f"{where} got an unexpected keyword argument {key!r}{hint}; valid: {', '.join(sorted(names))}"
            )

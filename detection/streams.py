"""One joint's samples out of a step's observation: the input side of the single-joint detectors.

A step's observation carries each joint stream either as one sample, an array of shape ``(dof,)``
at ``info["time_s"]``, or as a block of K samples at a known rate, shape ``(K, dof)``, the newest
last and ending at ``info["time_s"]``. :func:`joint_samples` returns the chosen joint's samples of
some keys as ``(K,)`` float64 arrays, with their times; :func:`run_start` the time at which a run of
threshold crossings began. :func:`float_array` and :func:`step_time` are the checked reads every
detector's input goes through (a ValueError naming the key, not numpy's or a bare KeyError).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["float_array", "joint_samples", "run_start", "step_time"]


def float_array(name: str, value: Any) -> NDArray[np.float64]:
    """``value`` as a float64 array.

    Raises:
        ValueError: it is not an array of numbers (the message names ``name``).
    """
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an array of numbers, got {value!r:.80}") from None


def step_time(info: Any) -> float:
    """``info["time_s"]`` as a float, s.

    Raises:
        ValueError: ``info`` has no ``time_s``, or it is not a number.
    """
    try:
        t = info["time_s"]
    except (KeyError, TypeError, IndexError):
        keys = sorted(info) if isinstance(info, Mapping) else type(info).__name__
        raise ValueError(f"the detector needs info['time_s'] (s), got info keys {keys}") from None
    try:
        return float(t)
    except (TypeError, ValueError):
        raise ValueError(f"info['time_s'] must be a number of seconds, got {t!r:.80}") from None


def joint_samples(
    obs: Mapping[str, Any],
    info: Mapping[str, Any],
    keys: Sequence[str],
    *,
    joint: int,
    sample_rate_hz: float,
) -> tuple[dict[str, NDArray[np.float64]], NDArray[np.float64]]:
    """The samples of joint ``joint`` in ``obs[key]`` for each key, and their times.

    Args:
        obs: the step's observation; each ``obs[key]`` of shape ``(dof,)`` or ``(K, dof)``.
        info: the step's info, with ``time_s`` (the time of the newest sample), s.
        keys: the observation keys to read.
        joint: the joint's index in the streams.
        sample_rate_hz: the streams' sample rate (spacing of a block's samples), Hz.

    Returns:
        ``{key: (K,) array}`` and the samples' times ``(K,)``, s.

    Raises:
        ValueError: a key is missing, the arrays have another shape, lengths differ, or values are
            not finite.

    >>> s, t = joint_samples({"q": np.zeros((2, 3))}, {"time_s": 1.0}, ["q"], joint=1, sample_rate_hz=500.0)
    >>> s["q"].shape, t.tolist()
    ((2,), [0.998, 1.0])
    """
    out = {}
    for key in keys:
        if key not in obs:
            raise ValueError(f"the observation has no {key!r}; it has {sorted(obs)}")
        x = float_array(key, obs[key])
        if x.ndim not in (1, 2) or x.shape[-1] <= joint or (x.ndim == 2 and x.shape[0] == 0):
            raise ValueError(f"{key} must have shape (dof,) or (K, dof) with dof > {joint}, got {x.shape}")
        col = x[..., joint].reshape(-1)
        if not np.all(np.isfinite(col)):
            raise ValueError(f"{key} must be finite, got {col.tolist()}")
        out[key] = col
    lengths = {k: v.size for k, v in out.items()}
    if len(set(lengths.values())) > 1:
        raise ValueError(f"the streams must have equal lengths, got {lengths}")
    k = next(iter(lengths.values()))
    t = step_time(info)
    return out, t - (k - 1 - np.arange(k)) / sample_rate_hz


def run_start(levels: NDArray[np.float64], times: NDArray[np.float64], previous: float | None) -> float | None:
    """When the run of ``levels >= 1`` that ends the new samples began; None when the last is below 1.

    Args:
        levels: the new samples' ``|signal| / threshold``, oldest first.
        times: their times, s.
        previous: the start of the run the samples before them ended in (None: none).

    >>> run_start(np.array([0.5, 1.2, 1.5]), np.array([1.0, 2.0, 3.0]), None)
    2.0
    >>> run_start(np.array([1.2, 1.5]), np.array([4.0, 5.0]), 2.0)
    2.0
    """
    if levels[-1] < 1.0:
        return None
    below = np.flatnonzero(levels < 1.0)
    if below.size:
        return float(times[below[-1] + 1])
    return float(times[0]) if previous is None else previous

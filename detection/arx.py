"""The externally-dependent AR model of a joint's torque, its order selection, and its collision detector.

The fuzzy/time-series paper (section 2.2, eqs. 3-5) models the measured joint torque of a single
joint as an autoregression whose coefficients depend on the joint position::

    tau[t] = -sum_{i=1..na} a_i(q[t]) tau[t-i] + w[t],     a_i(q) = sum_{k=0..pa} a_{i,k} q^k / k!

with ``q`` the joint position normalised to [0, 1] over the training range and ``w`` white. The
projection parameters ``a_{i,k}`` minimise the one-step-ahead prediction error ``e[t]`` (least
squares); the orders come from the Bayesian information criterion over ``na = 1..20`` and
``pa = 1..10`` on torque and position decimated to 100 Hz, trained on contact-free motion only
(section 3.2; the paper lands on AR(19)5). A contact shows as a large prediction error: the detector
declares a collision while ``|e| >= threshold``, the threshold being the largest ``|e|`` on the
contact-free training data (section 4).

- :func:`decimate`: block means, the anti-alias filter and decimation of both training and detection.
- :class:`ExternallyDependentAR`: one fitted model (``fit``, ``errors``, ``coefficients``).
- :func:`select_order`: the BIC over a grid of orders, one QR per ``pa`` (:class:`OrderSelection`), or
  the held-out one-step prediction error of blocked cross-validation on the same training series
  (``criterion="held_out"``: the BIC is an in-sample measure, and on a chirp a high ``pa`` fits
  the position dependence of one stretch of frequencies that the next stretch does not share).
- :class:`MeshRegressors`: an extension beyond the paper (off by default; the paper's model is unchanged
  without it): exogenous regressors ``sin(h N q)``, ``cos(h N q)`` at a strain-wave gear's mesh harmonics
  (``N`` the gear ratio from the robot's datasheet, ``h = 2`` the two-lobe wave generator), computed at the
  raw rate and block-averaged with the torque, and ``lags`` of them: an ARX whose exogenous part follows
  the joint mode's filtered response to the gear's kinematic error (position-dependent torque ripple).
- :class:`ARDetector`: the streaming detector (a :class:`detection.base.Detector`); with
  ``every_sample=True`` the 100 Hz model is evaluated at every raw sample, on the block means that
  end there (the decimation's ``factor`` phases interleaved), so a detection waits for no block to
  complete.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from detection.base import COLLISION, Detection
from detection.streams import joint_samples, run_start
from envs.validate import check_bool, check_int, check_number, check_positive

__all__ = [
    "ORDER_CRITERIA",
    "ARDetector",
    "ExternallyDependentAR",
    "MeshRegressors",
    "OrderSelection",
    "decimate",
    "select_order",
]

MODEL_RATE_HZ = 100.0  # the paper's down-sampling of torque and angle for the AR model (section 3.2)
NA_RANGE = (1, 20)  # the AR orders the paper's BIC searches (section 3.2)
PA_RANGE = (1, 10)  # the power-series orders it searches
# How select_order ranks the orders: the paper's BIC, or the one-step prediction error on held-out
# contiguous blocks of the training series (blocked cross-validation; fitted on the other blocks).
ORDER_CRITERIA = ("bic", "held_out")


def decimate(x: ArrayLike, factor: int) -> NDArray[np.float64]:
    """Means of consecutive blocks of ``factor`` samples along axis 0 (an incomplete last block is dropped).

    >>> decimate([1.0, 3.0, 5.0, 7.0, 9.0], 2).tolist()
    [2.0, 6.0]
    """
    factor = check_int("factor", factor, lo=1)
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0] // factor
    return x[: n * factor].reshape(n, factor, *x.shape[1:]).mean(axis=1)


def _check_series(q: ArrayLike, tau: ArrayLike, min_len: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    q, tau = np.asarray(q, dtype=np.float64), np.asarray(tau, dtype=np.float64)
    if q.ndim != 1 or q.shape != tau.shape:
        raise ValueError(f"q and tau must be 1-D series of equal length, got shapes {q.shape} and {tau.shape}")
    if q.size < min_len:
        raise ValueError(f"the series need at least {min_len} samples, got {q.size}")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(tau))):
        raise ValueError("q and tau must be finite")
    return q, tau


def _powers(qn: NDArray[np.float64], pa: int) -> NDArray[np.float64]:
    """``q^k / k!`` for k = 0..pa, shape (N, pa + 1)."""
    k = np.arange(pa + 1)
    return qn[:, None] ** k / np.array([math.factorial(int(j)) for j in k])


def _regressors(qn: NDArray[np.float64], tau: NDArray[np.float64], na: int, pa: int, start: int) -> NDArray[np.float64]:
    """The regressors of ``tau[t]`` for t = start..N-1: ``-tau[t-i] q[t]^k / k!``, columns lag-major (i, then k)."""
    n = tau.size
    lags = np.stack([tau[start - i : n - i] for i in range(1, na + 1)], axis=1)  # (T, na)
    return -(lags[:, :, None] * _powers(qn[start:], pa)[:, None, :]).reshape(n - start, na * (pa + 1))


@dataclass(frozen=True, kw_only=True)
class MeshRegressors:
    """Exogenous regressors of a strain-wave gear's mesh tone: ``sin(h N q)``, ``cos(h N q)`` and their lags.

    A harmonic drive's kinematic error is a known function of the joint angle, ``a sin(2 N q + phase)``
    for the two-lobe wave generator (Tuttle & Seering 1996), and position-dependent torque ripple is
    compensated by a Fourier series in the angle at the datasheet's ratio. On a link-side torque sensor
    the tone is the joint mode's filtered response to that error, so its amplitude and phase change with
    the speed (its frequency ``h N |dq| / 2 pi``); lags of the regressors (an FIR in the tone's phase
    increment per model sample) carry that, fitted by the same least squares.

    The model runs on block means of ``factor`` raw samples; at speed the tone reaches the 100 Hz
    model's Nyquist frequency of 50 Hz and beyond (25 / 51 / 102 Hz at 0.5 / 1 / 2 rad/s for N = 160,
    h = 2), and the block
    mean of ``sin(h N q)`` is not ``sin(h N`` (block mean of ``q``)). So the regressors are computed at
    the raw rate and block-averaged like the torque: a linear relation between the raw tone and the raw
    regressors stays linear between their block means.

    The tone's response also depends on the speed in a way a few lags cannot follow where the tone
    sweeps through a lightly damped joint mode; ``speed_order`` > 0 makes each regressor's coefficient a
    power series in the speed (as the paper's AR coefficients are in the position): the regressors
    ``sin(h N q) v^k``, ``cos(h N q) v^k`` for k = 0..speed_order, ``v`` the raw position's backward
    difference over ``speed_scale_radps`` (the first sample of a series: v = 0).

    Attributes:
        ratio: the gear ratio ``N`` (the robot's datasheet value, ``envs.model.robots``), > 0.
        harmonics: the harmonics ``h`` of ``N q`` (default ``(2,)``: the two-lobe harmonic drive), distinct ints >= 1.
        lags: the model samples of each regressor used, ``u[t], u[t-1], ..., u[t-lags+1]``, >= 1.
        speed_order: the power series' order in the speed (0: constant coefficients), >= 0.
        speed_scale_radps: the speed that maps to ``v = 1``, rad/s.
        sample_rate_hz: the raw samples' rate (for the backward difference), Hz.
    """

    ratio: float
    harmonics: tuple[int, ...] = (2,)
    lags: int = 3
    speed_order: int = 0
    speed_scale_radps: float = 2.0
    sample_rate_hz: float = 500.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "ratio", check_positive("ratio", self.ratio))
        h = self.harmonics
        if isinstance(h, (str, bytes)) or not isinstance(h, (tuple, list)) or not h:
            raise ValueError(f"harmonics must be a non-empty sequence of distinct ints >= 1, got {h!r}")
        h = tuple(check_int(f"harmonics[{i}]", v, lo=1) for i, v in enumerate(h))
        if len(set(h)) != len(h):
            raise ValueError(f"harmonics must be distinct, got {h!r}")
        object.__setattr__(self, "harmonics", h)
        object.__setattr__(self, "lags", check_int("lags", self.lags, lo=1))
        object.__setattr__(self, "speed_order", check_int("speed_order", self.speed_order, lo=0, hi=12))
        object.__setattr__(
            self, "speed_scale_radps", check_positive("speed_scale_radps", self.speed_scale_radps, unit="rad/s")
        )
        object.__setattr__(self, "sample_rate_hz", check_positive("sample_rate_hz", self.sample_rate_hz, unit="Hz"))

    @property
    def n_inputs(self) -> int:
        """The regressor series (a sine and a cosine per harmonic and speed power)."""
        return 2 * len(self.harmonics) * (self.speed_order + 1)

    @property
    def n_params(self) -> int:
        """The model's exogenous parameters: ``n_inputs * lags``."""
        return self.n_inputs * self.lags

    def raw(self, q_rad: ArrayLike, previous_rad: float | None = None) -> NDArray[np.float64]:
        """The regressors at each raw sample, (N, n_inputs): per harmonic, then per speed power, a sine and a cosine.

        ``previous_rad``: the raw position before ``q_rad[0]`` (streaming; None: the series starts there, v = 0).
        """
        q = np.asarray(q_rad, dtype=np.float64)
        angle = q[:, None] * (self.ratio * np.asarray(self.harmonics, dtype=float))
        tone = np.stack([np.sin(angle), np.cos(angle)], axis=2)  # (N, H, 2)
        if self.speed_order == 0:
            return tone.reshape(q.size, -1)
        v = np.diff(q, prepend=q[0] if previous_rad is None else previous_rad)
        v *= self.sample_rate_hz / self.speed_scale_radps
        powers = v[:, None] ** np.arange(self.speed_order + 1)  # (N, K + 1)
        return (tone[:, :, None, :] * powers[:, None, :, None]).reshape(q.size, -1)


def _exo_lags(u: NDArray[np.float64], lags: int, start: int) -> NDArray[np.float64]:
    """The exogenous regressors of rows t = start..N-1: ``u[t-j]`` for j = 0..lags-1, columns lag-major."""
    n = u.shape[0]
    return np.concatenate([u[start - j : n - j] for j in range(lags)], axis=1)


@dataclass(frozen=True, kw_only=True, eq=False)  # array fields: identity, not elementwise, equality
class ExternallyDependentAR:
    """A fitted externally-dependent AR(na)pa model of a torque series (the paper's eqs. 3-4).

    Attributes:
        na: AR order (lags of the torque).
        pa: order of the power series in the normalised position (``pa + 1`` terms per lag).
        projection: the projection parameters ``a_{i,k}``, shape (na, pa + 1).
        q_range_rad: the position range that maps to [0, 1], rad (positions outside are clipped).
        sigma_nm: standard deviation of the training prediction error, Nm (the paper's ``sigma_w``).
        max_error_nm: largest ``|e|`` on the training data, Nm (the paper's threshold).
        mesh: the mesh-tone regressors (an ARX, :class:`MeshRegressors`; an extension beyond the paper), or
            None (default: the paper's model).
        mesh_coefficients: their parameters ``b``, shape (mesh.lags, mesh.n_inputs): the model adds
            ``sum_j b_j . u[t-j]``, ``u`` the block-averaged regressors (None without ``mesh``).
    """

    na: int
    pa: int
    projection: NDArray[np.float64]
    q_range_rad: tuple[float, float]
    sigma_nm: float
    max_error_nm: float
    mesh: MeshRegressors | None = None
    mesh_coefficients: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        check_int("na", self.na, lo=1)
        check_int("pa", self.pa, lo=0)
        p = np.asarray(self.projection, dtype=np.float64)
        if p.shape != (self.na, self.pa + 1) or not np.all(np.isfinite(p)):
            raise ValueError(f"projection must be {self.na} x {self.pa + 1} finite numbers, got shape {p.shape}")
        lo, hi = (float(v) for v in self.q_range_rad)
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
            raise ValueError(f"q_range_rad must be two finite positions, low < high, got {self.q_range_rad!r}")
        p = p.copy()
        p.setflags(write=False)
        object.__setattr__(self, "projection", p)
        object.__setattr__(self, "q_range_rad", (lo, hi))
        if self.mesh is None:
            if self.mesh_coefficients is not None:
                raise ValueError("mesh_coefficients need a mesh (MeshRegressors), got mesh=None")
            return
        if not isinstance(self.mesh, MeshRegressors):
            raise ValueError(f"mesh must be a MeshRegressors or None, got {self.mesh!r}")
        b = np.asarray(self.mesh_coefficients, dtype=np.float64)
        shape = (self.mesh.lags, self.mesh.n_inputs)
        if b.shape != shape or not np.all(np.isfinite(b)):
            raise ValueError(f"mesh_coefficients must be {shape[0]} x {shape[1]} finite numbers, got shape {b.shape}")
        b = b.copy()
        b.setflags(write=False)
        object.__setattr__(self, "mesh_coefficients", b)

    @property
    def history(self) -> int:
        """The model samples before ``t`` that its prediction of ``tau[t]`` reads: ``max(na, mesh.lags - 1)``."""
        return self.na if self.mesh is None else max(self.na, self.mesh.lags - 1)

    @classmethod
    def fit(
        cls,
        q_rad: ArrayLike,
        tau_nm: ArrayLike,
        *,
        na: int,
        pa: int,
        q_range_rad: tuple[float, float] | None = None,
        mesh: MeshRegressors | None = None,
        mesh_inputs: ArrayLike | None = None,
    ) -> ExternallyDependentAR:
        """Least-squares projection parameters of AR(na)pa on a position and torque series (at the model's rate).

        Args:
            q_rad: joint position series, rad.
            tau_nm: joint torque series, Nm.
            na: AR order, >= 1.
            pa: power-series order, >= 0.
            q_range_rad: the normalisation range; None: the series' min and max.
            mesh: the mesh-tone regressors (an ARX; None: the paper's AR).
            mesh_inputs: with ``mesh``: its regressors at the model's rate, shape (N, mesh.n_inputs), the
                block means of ``mesh.raw`` over the same blocks as the series (:meth:`ARDetector.train`
                makes them).

        Raises:
            ValueError: bad orders, series of unequal length, too short or not finite, a constant
                position without ``q_range_rad``, ``mesh`` without ``mesh_inputs`` or of another shape.
        """
        na, pa = check_int("na", na, lo=1), check_int("pa", pa, lo=0)
        n_x = 0 if mesh is None else mesh.n_params
        q, tau = _check_series(q_rad, tau_nm, na + na * (pa + 1) + n_x + 1)
        rng = (float(q.min()), float(q.max())) if q_range_rad is None else q_range_rad
        if not rng[1] > rng[0]:
            raise ValueError(f"the position range must not be empty, got {rng!r} (pass q_range_rad)")
        qn = np.clip((q - rng[0]) / (rng[1] - rng[0]), 0.0, 1.0)
        if mesh is None:
            phi = _regressors(qn, tau, na, pa, na)
            theta, *_ = np.linalg.lstsq(phi, tau[na:], rcond=None)
            e = tau[na:] - phi @ theta
            b = None
        else:
            u = _check_mesh_inputs(mesh, mesh_inputs, tau.size)
            start = max(na, mesh.lags - 1)
            phi = np.concatenate([_exo_lags(u, mesh.lags, start), _regressors(qn, tau, na, pa, start)], axis=1)
            sol, *_ = np.linalg.lstsq(phi, tau[start:], rcond=None)
            e = tau[start:] - phi @ sol
            b, theta = sol[:n_x].reshape(mesh.lags, mesh.n_inputs), sol[n_x:]
        return cls(
            na=na,
            pa=pa,
            projection=theta.reshape(na, pa + 1),
            q_range_rad=rng,
            sigma_nm=float(np.std(e)),
            max_error_nm=float(np.max(np.abs(e))),
            mesh=mesh,
            mesh_coefficients=b,
        )

    def normalise(self, q_rad: ArrayLike) -> NDArray[np.float64]:
        """Positions mapped to [0, 1] over ``q_range_rad`` (clipped)."""
        lo, hi = self.q_range_rad
        return np.clip((np.asarray(q_rad, dtype=np.float64) - lo) / (hi - lo), 0.0, 1.0)

    def coefficients(self, q_rad: ArrayLike) -> NDArray[np.float64]:
        """The AR coefficients ``a_i(q)`` at positions ``q_rad``, shape (N, na)."""
        qn = np.atleast_1d(self.normalise(q_rad))
        return _powers(qn, self.pa) @ self.projection.T

    def errors(self, q_rad: ArrayLike, tau_nm: ArrayLike, mesh_inputs: ArrayLike | None = None) -> NDArray[np.float64]:
        """One-step-ahead prediction errors ``e[t]`` for t = history..N-1 (eq. 5), Nm.

        ``mesh_inputs``: with a ``mesh``, its regressors at the model's rate (as in :meth:`fit`).
        """
        h = self.history
        q, tau = _check_series(q_rad, tau_nm, h + 1)
        e = tau[h:] - _regressors(self.normalise(q), tau, self.na, self.pa, h) @ self.projection.ravel()
        if self.mesh is not None:
            u = _check_mesh_inputs(self.mesh, mesh_inputs, tau.size)
            e = e - _exo_lags(u, self.mesh.lags, h) @ self.mesh_coefficients.ravel()
        return e


def _check_mesh_inputs(mesh: MeshRegressors, u: ArrayLike | None, n: int) -> NDArray[np.float64]:
    if u is None:
        raise ValueError("a model with mesh regressors needs mesh_inputs (their block means at the model's rate)")
    u = np.asarray(u, dtype=np.float64)
    if u.shape != (n, mesh.n_inputs) or not np.all(np.isfinite(u)):
        raise ValueError(f"mesh_inputs must be {n} x {mesh.n_inputs} finite numbers, got shape {u.shape}")
    return u


@dataclass(frozen=True, kw_only=True, eq=False)  # array fields: identity, not elementwise, equality
class OrderSelection:
    """The BIC of every searched order pair, and the best.

    Attributes:
        na_values: the AR orders searched.
        pa_values: the power-series orders searched.
        bic: the BIC, shape (len(na_values), len(pa_values)): ``N ln(RSS / N) + n_params ln N`` on
            the same N equations (those after the largest ``na``).
        held_out_rss: None, or (with ``criterion="held_out"``) the summed squared one-step
            prediction error on each held-out block of the model fitted on the other blocks, same
            shape as ``bic``, Nm^2.
        criterion: which table chose ``na`` and ``pa`` (a name of :data:`ORDER_CRITERIA`).
        na: the AR order of the smallest criterion.
        pa: its power-series order.
    """

    na_values: tuple[int, ...]
    pa_values: tuple[int, ...]
    bic: NDArray[np.float64]
    na: int
    pa: int
    held_out_rss: NDArray[np.float64] | None = None
    criterion: str = "bic"


def select_order(
    q_rad: ArrayLike,
    tau_nm: ArrayLike,
    *,
    na_range: tuple[int, int] = NA_RANGE,
    pa_range: tuple[int, int] = PA_RANGE,
    q_range_rad: tuple[float, float] | None = None,
    criterion: str = "bic",
    folds: int = 2,
    mesh: MeshRegressors | None = None,
    mesh_inputs: ArrayLike | None = None,
) -> OrderSelection:
    """The orders of smallest BIC (Fassois & Sakellariou 2009, as the paper's section 3.2), or of held-out error.

    One Householder QR of the largest model's regressors and the torque reduces every sub-model to
    a small problem on its triangular factor; there, for each ``pa``, a QR of the columns of that
    ``pa`` (lag-major) gives the residual sum of squares of every ``na`` as a tail of the last column.

    Args:
        q_rad: joint position series at the model's rate, rad.
        tau_nm: joint torque series at the model's rate, Nm.
        na_range: the smallest and largest AR order, inclusive.
        pa_range: the smallest and largest power-series order, inclusive.
        q_range_rad: the normalisation range; None: the series' min and max.
        criterion: "bic" (the paper's) or "held_out": the smallest summed one-step prediction error
            over ``folds`` contiguous blocks of the equations, each predicted by the model fitted on
            the others (the BIC table is computed either way).
        folds: the held-out criterion's blocks, >= 2.
        mesh: the mesh-tone regressors, in every model searched (an ARX; None: the paper's AR); their
            ``mesh.n_params`` count in each model's parameters (the BIC's penalty).
        mesh_inputs: with ``mesh``: its regressors at the model's rate, (N, mesh.n_inputs).

    Raises:
        ValueError: bad ranges, criterion or folds, or series too short for the largest model.
    """
    if criterion not in ORDER_CRITERIA:
        raise ValueError(f"criterion must be one of {ORDER_CRITERIA}, got {criterion!r}")
    folds = check_int("folds", folds, lo=2)
    na_lo, na_hi = (check_int("na_range", v, lo=1) for v in na_range)
    pa_lo, pa_hi = (check_int("pa_range", v, lo=0) for v in pa_range)
    if na_lo > na_hi or pa_lo > pa_hi:
        raise ValueError(f"na_range and pa_range must be (low, high) with low <= high, got {na_range} and {pa_range}")
    n_x = 0 if mesh is None else mesh.n_params
    q, tau = _check_series(q_rad, tau_nm, na_hi + 2 * na_hi * (pa_hi + 1) + 2 * n_x)
    rng = (float(q.min()), float(q.max())) if q_range_rad is None else q_range_rad
    if not rng[1] > rng[0]:
        raise ValueError(f"the position range must not be empty, got {rng!r} (pass q_range_rad)")
    qn = np.clip((q - rng[0]) / (rng[1] - rng[0]), 0.0, 1.0)
    start = na_hi if mesh is None else max(na_hi, mesh.lags - 1)
    y = tau[start:]
    n = y.size
    phi = _regressors(qn, tau, na_hi, pa_hi, start)
    if mesh is not None:  # the exogenous columns first: in every model, so each model is a leading block
        phi = np.concatenate([_exo_lags(_check_mesh_inputs(mesh, mesh_inputs, tau.size), mesh.lags, start), phi], 1)
    # One QR of the largest model's regressors and the torque, [Phi y] = Q R: every sub-model's least
    # squares on the N equations is the same problem on R's rows (Q is orthogonal), a small one.
    r_full = np.linalg.qr(np.column_stack([phi, y]), mode="r")
    power = np.arange(na_hi * (pa_hi + 1)) % (pa_hi + 1)
    na_values, pa_values = tuple(range(na_lo, na_hi + 1)), tuple(range(pa_lo, pa_hi + 1))
    bic = np.empty((len(na_values), len(pa_values)))
    for j, pa in enumerate(pa_values):
        cols = _model_columns(power, pa, n_x)  # lag-major: the first n_x + na * (pa + 1) of them are model na
        r = np.linalg.qr(r_full[:, np.append(cols, r_full.shape[1] - 1)], mode="r")
        tail = np.cumsum(r[::-1, -1] ** 2)[::-1]  # tail[p] = RSS of the first p regressors
        p = n_x + np.asarray(na_values) * (pa + 1)
        rss = np.maximum(tail[p], np.finfo(float).tiny)
        bic[:, j] = n * np.log(rss / n) + p * np.log(n)
    held = None
    if criterion == "held_out":
        held = _held_out_rss(phi, y, power, na_values, pa_values, folds, n_x)
    table = bic if held is None else held
    i, j = np.unravel_index(int(np.argmin(table)), table.shape)
    return OrderSelection(
        na_values=na_values,
        pa_values=pa_values,
        bic=bic,
        na=na_values[i],
        pa=pa_values[j],
        held_out_rss=held,
        criterion=criterion,
    )


def _model_columns(power: NDArray[np.int_], pa: int, n_x: int) -> NDArray[np.intp]:
    """The columns of the models of power-series order ``pa``: the ``n_x`` exogenous ones, then the AR's."""
    cols = np.flatnonzero(power <= pa)
    return cols if n_x == 0 else np.concatenate([np.arange(n_x), n_x + cols])


def _held_out_rss(
    phi: NDArray[np.float64],
    y: NDArray[np.float64],
    power: NDArray[np.int_],
    na_values: tuple[int, ...],
    pa_values: tuple[int, ...],
    folds: int,
    n_x: int = 0,
) -> NDArray[np.float64]:
    """Blocked cross-validation: per (na, pa), the summed squared error on each block of the model fitted on the rest.

    For each ``pa`` and each fold, one reduced QR of the training rows' columns of that ``pa``
    (lag-major) gives every ``na``'s least squares as a triangular solve on its leading block.
    """
    import scipy.linalg

    edges = np.linspace(0, y.size, folds + 1).round().astype(int)
    if np.diff(edges).min() <= phi.shape[1]:
        raise ValueError(f"the series are too short for {folds} held-out blocks of the largest model")
    out = np.zeros((len(na_values), len(pa_values)))
    for j, pa in enumerate(pa_values):
        cols = _model_columns(power, pa, n_x)
        for f in range(folds):
            test = np.zeros(y.size, bool)
            test[edges[f] : edges[f + 1]] = True
            q_mat, r_mat = np.linalg.qr(phi[~test][:, cols])
            z = q_mat.T @ y[~test]
            held_phi, held_y = phi[test][:, cols], y[test]
            for i, na in enumerate(na_values):
                p = n_x + na * (pa + 1)
                diag = np.abs(np.diag(r_mat[:p, :p]))
                if diag.min() <= 1e-12 * diag.max():  # rank-deficient: not a usable model
                    out[i, j] = np.inf
                    continue
                theta = scipy.linalg.solve_triangular(r_mat[:p, :p], z[:p], check_finite=False)
                e = held_y - held_phi[:, :p] @ theta
                out[i, j] += float(e @ e)
    return out


class ARDetector:
    """Collision detection on the prediction error of an externally-dependent AR torque model (a Detector).

    Args:
        model: the fitted :class:`ExternallyDependentAR` (at ``model_rate_hz``).
        threshold_nm: the detection threshold on ``|e|``, Nm (the paper: ``model.max_error_nm``).
        joint: the modelled joint's index in the joint streams.
        sample_rate_hz: the rate of the observation's joint streams, Hz.
        model_rate_hz: the model's rate, Hz; ``sample_rate_hz / model_rate_hz`` must be an integer
            (the decimation factor: block means of that many samples).
        every_sample: False: one model sample per completed block (the paper's decimated series, a
            detection at most one block late); True: the model at every raw sample, its sample the
            mean of the ``factor`` raw samples ending there and its lags the means ending ``factor``,
            ``2 factor``, ... samples before. Each of the ``factor`` decimation phases is then a
            series at ``model_rate_hz`` as the model was trained on, so the model is the same; only
            the instants at which its prediction error is read differ.

    Observation keys: ``joint_pos`` (rad) and ``joint_torque`` (link-side, Nm), each ``(dof,)`` (one
    sample at ``info["time_s"]``) or ``(K, dof)`` (K samples at ``sample_rate_hz``, newest last); info:
    ``time_s``.

    Each completed block of samples gives one model sample (``every_sample``: each raw sample); the
    first ``na`` of an episode (``every_sample``: its first ``(na + 1) factor - 1`` raw samples) fill
    the history. ``update`` returns ``Detection(label="collision")`` while the latest model sample's
    ``|e|`` reaches the threshold (confidence 0.5 at the threshold, 1 at twice it), else None.
    ``error_nm`` holds the latest ``e``, ``errors_nm`` the errors of the model samples the latest
    update completed (none, one or more), ``error_times_s`` their times, ``level`` the latest ``|e| / threshold``, and
    ``first_exceed_s`` the time of the model sample (its block's last raw sample) at which the current
    run at or above the threshold began (None below it).

    Raises:
        ValueError: a bad threshold, joint or rate.
    """

    def __init__(
        self,
        model: ExternallyDependentAR,
        *,
        threshold_nm: float,
        joint: int = 0,
        sample_rate_hz: float = 500.0,
        model_rate_hz: float = MODEL_RATE_HZ,
        every_sample: bool = False,
    ) -> None:
        if not isinstance(model, ExternallyDependentAR):
            raise ValueError(f"model must be an ExternallyDependentAR, got {type(model).__name__}")
        self.model = model
        self.threshold_nm = check_positive("threshold_nm", threshold_nm, unit="Nm")
        self.joint = check_int("joint", joint, lo=0)
        self.sample_rate_hz = check_positive("sample_rate_hz", sample_rate_hz, unit="Hz")
        self.model_rate_hz = check_number("model_rate_hz", model_rate_hz, lo=0.0, hi=self.sample_rate_hz, lo_open=True)
        ratio = self.sample_rate_hz / self.model_rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"sample_rate_hz / model_rate_hz must be an integer, got {self.sample_rate_hz} / {self.model_rate_hz}"
            )
        self.factor = round(ratio)
        self.every_sample = check_bool("every_sample", every_sample)
        self._theta = model.projection.T  # (pa + 1, na)
        self._n_cols = 2 if model.mesh is None else 2 + model.mesh.n_inputs  # raw columns: q, tau (, mesh regressors)
        self.selection: OrderSelection | None = None
        self.reset()

    @classmethod
    def train(
        cls,
        q_rad: ArrayLike,
        tau_nm: ArrayLike,
        *,
        joint: int = 0,
        sample_rate_hz: float = 500.0,
        model_rate_hz: float = MODEL_RATE_HZ,
        na: int | None = None,
        pa: int | None = None,
        na_range: tuple[int, int] = NA_RANGE,
        pa_range: tuple[int, int] = PA_RANGE,
        criterion: str = "bic",
        every_sample: bool = False,
        mesh_ratio: float | None = None,
        mesh_harmonics: tuple[int, ...] = (2,),
        mesh_lags: int = 3,
        mesh_speed_order: int = 0,
    ) -> ARDetector:
        """The paper's training on contact-free motion: decimate, BIC orders, least squares, threshold = max |e|.

        Args:
            q_rad: the joint's contact-free position series at ``sample_rate_hz``, rad.
            tau_nm: its torque series, Nm.
            joint: the joint's index in the observations the detector will see.
            sample_rate_hz: the series' (and the observations') rate, Hz.
            model_rate_hz: the model's rate, Hz.
            na: a fixed AR order (with ``pa``); None: chosen by BIC over ``na_range`` x ``pa_range``.
            pa: a fixed power-series order; None: chosen by BIC.
            na_range: the AR orders searched.
            pa_range: the power-series orders searched.
            criterion: how the orders are chosen: "bic" (the paper's) or "held_out" (blocked
                two-fold cross-validation of the one-step prediction error; :func:`select_order`).
            every_sample: the detector's mode (:class:`ARDetector`). The orders and the projection
                parameters come from the series decimated from the first sample either way; with
                ``every_sample`` the threshold is the largest ``|e|`` over every raw sample of the
                training series (all ``factor`` decimation phases), the detector's own largest
                contact-free training error.
            mesh_ratio: None (default): the paper's AR model. A gear ratio ``N`` (the robot's datasheet
                value, never a simulator's drawn phase): an ARX with the mesh-tone regressors
                ``sin(h N q)``, ``cos(h N q)`` (:class:`MeshRegressors`), computed from the raw position
                and block-averaged like the torque, in every model the orders are chosen among (their
                count in the BIC's penalty). An extension beyond the paper.
            mesh_harmonics: the harmonics ``h`` (default ``(2,)``, the two-lobe wave generator).
            mesh_lags: the model samples of each mesh regressor, ``u[t] .. u[t - mesh_lags + 1]``.
            mesh_speed_order: the mesh coefficients' power series in the speed (:class:`MeshRegressors`).

        The BIC table, when searched, is kept as ``selection``.
        """
        if (na is None) != (pa is None):
            raise ValueError(f"na and pa are given together or not at all, got na={na!r}, pa={pa!r}")
        if criterion not in ORDER_CRITERIA:
            raise ValueError(f"criterion must be one of {ORDER_CRITERIA}, got {criterion!r}")
        fs = check_positive("sample_rate_hz", sample_rate_hz, unit="Hz")
        ratio = fs / check_number("model_rate_hz", model_rate_hz, lo=0.0, hi=fs, lo_open=True)
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(f"sample_rate_hz / model_rate_hz must be an integer, got {fs} / {model_rate_hz}")
        q_raw, tau_raw = _check_series(q_rad, tau_nm, 2)
        q, tau = (decimate(x, round(ratio)) for x in (q_raw, tau_raw))
        mesh = None
        if mesh_ratio is not None:
            mesh = MeshRegressors(
                ratio=mesh_ratio,
                harmonics=mesh_harmonics,
                lags=mesh_lags,
                speed_order=mesh_speed_order,
                sample_rate_hz=fs,
            )
        exo = {} if mesh is None else {"mesh": mesh, "mesh_inputs": decimate(mesh.raw(q_raw), round(ratio))}
        selection = None
        if na is None:
            selection = select_order(q, tau, na_range=na_range, pa_range=pa_range, criterion=criterion, **exo)
            na, pa = selection.na, selection.pa
        model = ExternallyDependentAR.fit(q, tau, na=na, pa=pa, **exo)
        threshold = model.max_error_nm
        if check_bool("every_sample", every_sample):
            errors = _every_sample_errors(model, q_raw, tau_raw, round(ratio))
            if errors.size:
                threshold = max(threshold, float(np.max(np.abs(errors))))
        detector = cls(
            model,
            threshold_nm=threshold,
            joint=joint,
            sample_rate_hz=fs,
            model_rate_hz=model_rate_hz,
            every_sample=every_sample,
        )
        detector.selection = selection
        return detector

    def reset(self) -> None:
        """Forget the episode: the history and the partial block."""
        self._raw = np.empty((0, self._n_cols))  # every_sample: the raw (q, tau[, u]) samples the lags reach back to
        self._last_q: float | None = None  # with mesh: the latest raw position (the next sample's speed)
        self._tau_hist = np.empty(0)
        self._block_hist = np.empty((0, self._n_cols))  # with mesh: the latest model samples (q, tau, u)
        self._pending = np.empty((0, self._n_cols))  # raw (q, tau[, u]) samples of the incomplete block
        self._pending_t = np.empty(0)
        self.error_nm = 0.0
        self.errors_nm = np.empty(0)
        self.error_times_s = np.empty(0)
        self.level = 0.0
        self.first_exceed_s: float | None = None

    def update(self, obs: Mapping[str, Any], info: Mapping[str, Any]) -> Detection | None:
        """Take this step's samples; a Detection while the latest prediction error reaches the threshold."""
        s, times = joint_samples(
            obs, info, ("joint_pos", "joint_torque"), joint=self.joint, sample_rate_hz=self.sample_rate_hz
        )
        if self.every_sample:
            new = np.column_stack([s["joint_pos"], s["joint_torque"]])
            if self.model.mesh is not None:  # the regressors computed as the samples arrive (their speeds too)
                new = np.column_stack([new, self.model.mesh.raw(s["joint_pos"], self._last_q)])
                self._last_q = float(s["joint_pos"][-1])
            self._advance_every_sample(new, times)
            if self.level < 1.0:
                return None
            return Detection(time_s=float(info["time_s"]), label=COLLISION, confidence=min(1.0, 0.5 * self.level))
        new = np.column_stack([s["joint_pos"], s["joint_torque"]])
        if self.model.mesh is not None:
            new = np.column_stack([new, self.model.mesh.raw(s["joint_pos"], self._last_q)])
            self._last_q = float(s["joint_pos"][-1])
        raw = np.concatenate([self._pending, new])
        raw_t = np.concatenate([self._pending_t, times])
        m = raw.shape[0] // self.factor
        self.errors_nm, self.error_times_s = np.empty(0), np.empty(0)
        self._pending, self._pending_t = raw[m * self.factor :], raw_t[m * self.factor :]
        if m:
            block = decimate(raw[: m * self.factor], self.factor)
            block_t = raw_t[self.factor - 1 : m * self.factor : self.factor]
            if self.model.mesh is None:
                self._advance(block[:, 0], block[:, 1], block_t)
            else:
                self._advance_mesh(block, block_t)
        if self.level < 1.0:
            return None
        return Detection(time_s=float(info["time_s"]), label=COLLISION, confidence=min(1.0, 0.5 * self.level))

    def _advance(self, q: NDArray[np.float64], tau: NDArray[np.float64], t: NDArray[np.float64]) -> None:
        """Prediction errors of the new model samples (vectorised over them), and the state after them."""
        na = self.model.na
        full = np.concatenate([self._tau_hist, tau])
        self._tau_hist = full[-na:]
        start = max(na, full.size - tau.size)  # the first new sample with a full history
        if start >= full.size:
            return
        lags = np.lib.stride_tricks.sliding_window_view(full, na)[start - na : full.size - na, ::-1]  # tau[t-1..t-na]
        a = _powers(self.model.normalise(q[tau.size - (full.size - start) :]), self.model.pa) @ self._theta
        e = full[start:] + np.sum(a * lags, axis=1)
        levels = np.abs(e) / self.threshold_nm
        t = t[t.size - e.size :]
        self.first_exceed_s = run_start(levels, t, self.first_exceed_s)
        self.error_nm, self.level = float(e[-1]), float(levels[-1])
        self.errors_nm, self.error_times_s = e, t

    def _advance_mesh(self, block: NDArray[np.float64], t: NDArray[np.float64]) -> None:
        """As :meth:`_advance`, for a model with mesh regressors: ``block`` the new model samples (q, tau, u)."""
        full = np.concatenate([self._block_hist, block])
        h = self.model.history
        self._block_hist = full[-h:]
        if full.shape[0] <= h:
            return
        e = self.model.errors(full[:, 0], full[:, 1], full[:, 2:])[-block.shape[0] :]
        levels = np.abs(e) / self.threshold_nm
        t = t[t.size - e.size :]
        self.first_exceed_s = run_start(levels, t, self.first_exceed_s)
        self.error_nm, self.level = float(e[-1]), float(levels[-1])
        self.errors_nm, self.error_times_s = e, t

    def _advance_every_sample(self, new: NDArray[np.float64], t: NDArray[np.float64]) -> None:
        """Prediction errors at each new raw sample (``every_sample``), vectorised over them; the state after."""
        raw = np.concatenate([self._raw, new])
        keep = (self.model.history + 1) * self.factor - 1  # the raw samples the next sample's oldest lag reaches
        u = raw[:, 2:] if self.model.mesh is not None else None
        e = _every_sample_errors(self.model, raw[:, 0], raw[:, 1], self.factor, u)
        self._raw = raw[-keep:] if keep else raw[:0]
        self.errors_nm, self.error_times_s = np.empty(0), np.empty(0)
        e = e[max(e.size - new.shape[0], 0) :]  # the errors at the new samples (the older ones were answered)
        if e.size == 0:
            return
        levels = np.abs(e) / self.threshold_nm
        t = t[t.size - e.size :]
        self.first_exceed_s = run_start(levels, t, self.first_exceed_s)
        self.error_nm, self.level = float(e[-1]), float(levels[-1])
        self.errors_nm, self.error_times_s = e, t


def _every_sample_errors(
    model: ExternallyDependentAR,
    q_raw: NDArray[np.float64],
    tau_raw: NDArray[np.float64],
    factor: int,
    u_raw: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """The model's one-step prediction error at every raw sample that has a full history, oldest first.

    The model sample at raw sample ``j`` is the mean of the ``factor`` raw samples ending at ``j``, its
    lags the means ending at ``j - factor``, ..., ``j - na factor``: the errors of the ``factor``
    decimation phases of the series, interleaved. The first is at ``j = (h + 1) factor - 1``, ``h`` the
    model's ``history`` (``na`` without mesh regressors; theirs are the means of ``mesh.raw`` likewise).
    """
    na, h = model.na, model.history
    if q_raw.size < factor:
        return np.empty(0)
    win = np.lib.stride_tricks.sliding_window_view
    means = np.stack([win(q_raw, factor).mean(axis=1), win(tau_raw, factor).mean(axis=1)], axis=1)  # at j >= f - 1
    n = means.shape[0] - h * factor  # samples with every lag
    if n <= 0:
        return np.empty(0)
    lags = np.stack([means[h * factor - i * factor : h * factor - i * factor + n, 1] for i in range(1, na + 1)], 1)
    a = _powers(model.normalise(means[h * factor :, 0]), model.pa) @ model.projection.T  # (n, na)
    e = means[h * factor :, 1] + np.sum(a * lags, axis=1)
    if model.mesh is not None:
        u_raw = model.mesh.raw(q_raw) if u_raw is None else u_raw  # the raw regressors (given: as streamed)
        u = win(u_raw, factor, axis=0).mean(axis=-1)  # (M, n_inputs), the same windows
        b = model.mesh_coefficients
        e = e - sum(u[h * factor - j * factor : h * factor - j * factor + n] @ b[j] for j in range(model.mesh.lags))
    return e

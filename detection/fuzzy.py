"""Takagi-Sugeno fuzzy identification of the external joint torque, and its collision detector.

The fuzzy/time-series paper (section 2.1) estimates the external torque on a single joint from
three proprioceptive signals, the position error ``q_e`` of the position controller, the commanded
velocity ``dq_cmd`` and the measured joint torque ``tau``, with a first-order Takagi-Sugeno system:
three triangular membership functions per input on a grid partition (3^3 = 27 rules), rule ``r``
firing with the product of its memberships ``w_r`` and proposing the linear consequent
``g_r = a_r0 + a_r1 q_e + a_r2 dq_cmd + a_r3 tau``; the output is ``sum_r w_r g_r / sum_r w_r``.

Training is Jang's hybrid rule (ANFIS, Jang 1993): each epoch a least-squares estimate of the
consequents with the premises fixed (the output is linear in them), then a gradient step on the
premises (the triangles' feet and peaks) with the consequents fixed, its step resilient (a step
size per parameter, adapted to the gradient's sign, as RPROP), keeping the best epoch. The
targets are the external torques a force sensor measured, on motions with and without contact; the
detection threshold is the largest estimation error on the contact-free motion (section 3.1: 0.4 Nm).
:meth:`FuzzyDetector.train` keeps the epoch of least squared error, or (``epoch_selection="detection"``)
the epoch that detects the training touches soonest at its own such threshold.

- :class:`TakagiSugeno`: the fuzzy system (any number of inputs and of membership functions per
  input), :meth:`TakagiSugeno.fit` the hybrid training, :meth:`TakagiSugeno.predict`.
- :class:`FuzzyDetector`: the streaming detector on one joint (a :class:`detection.base.Detector`).

An extension beyond the paper (off by default; the paper's system unchanged without it): extra
consequent regressors ``z`` (``TakagiSugeno.fit(X, y, Z)``), in every rule's linear consequent but not in
the premises (still 27 rules): ``g_r = a_r0 + a_r . u + c_r . z``. :meth:`FuzzyDetector.train` with
``mesh_ratio`` uses the strain-wave gear's mesh harmonics ``sin(h N q)``, ``cos(h N q)``
(:class:`detection.arx.MeshRegressors`) of the joint position, so each rule can cancel the mesh tone
the torque input carries, with an amplitude and phase that the rules blend over the commanded velocity.
"""

from __future__ import annotations

import itertools
import math
import string
from collections.abc import Mapping
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from detection.arx import MeshRegressors
from detection.base import COLLISION, Detection
from detection.streams import joint_samples, run_start
from envs.validate import check_choice, check_int, check_positive

__all__ = ["EPOCH_SELECTIONS", "FUZZY_OBS_KEYS", "FuzzyDetector", "TakagiSugeno", "grid_premises"]

# The observation keys the detector reads: measured position and torque, and the position
# controller's commanded position and velocity (the paper's inputs q_e = q_cmd - q, dq_cmd, tau).
FUZZY_OBS_KEYS = ("joint_pos", "joint_torque", "joint_pos_cmd", "joint_vel_cmd")
MIN_WIDTH = 1e-3  # smallest half-width of a triangle, in normalised input units (keeps the slopes finite)
MAX_STEP = 0.03  # largest premise step per epoch, in normalised input units
PATIENCE = 10  # epochs without a relative improvement of tol before the training stops
# Which of the hybrid training's epochs FuzzyDetector.train keeps: the least squared error (Jang's),
# or the one that detects the training touches soonest at its own threshold.
EPOCH_SELECTIONS = ("loss", "detection")


def grid_premises(n_inputs: int, n_mfs: int = 3) -> NDArray[np.float64]:
    """Evenly spaced triangles on [0, 1] per input, each a partition of unity: shape (n_inputs, n_mfs, 3).

    Triangle ``j`` of an input has its peak at ``j / (n_mfs - 1)`` and its feet at its neighbours'
    peaks (the outer ones one spacing beyond the range), so the memberships of a point in [0, 1]
    sum to 1.

    >>> grid_premises(1)[0].tolist()
    [[-0.5, 0.0, 0.5], [0.0, 0.5, 1.0], [0.5, 1.0, 1.5]]
    """
    n_inputs, n_mfs = check_int("n_inputs", n_inputs, lo=1), check_int("n_mfs", n_mfs, lo=2)
    peaks = np.linspace(0.0, 1.0, n_mfs)
    step = peaks[1] - peaks[0]
    one = np.stack([peaks - step, peaks, peaks + step], axis=1)
    return np.broadcast_to(one, (n_inputs, n_mfs, 3)).copy()


def _memberships(u: NDArray[np.float64], premises: NDArray[np.float64]) -> NDArray[np.float64]:
    """Triangular memberships of normalised inputs ``u`` (N, n) in ``premises`` (n, m, 3): (N, n, m)."""
    a, b, c = (premises[None, :, :, i] for i in range(3))
    x = u[:, :, None]
    return np.clip(np.minimum((x - a) / (b - a), (c - x) / (c - b)), 0.0, None)


def _rule_strengths(mu: NDArray[np.float64]) -> NDArray[np.float64]:
    """The grid's rule firing strengths, products of one membership per input: (N, m^n), input 0 slowest."""
    w = mu[:, 0, :]
    for i in range(1, mu.shape[1]):
        w = (w[:, :, None] * mu[:, i, None, :]).reshape(mu.shape[0], -1)
    return w


class TakagiSugeno:
    """A first-order Takagi-Sugeno fuzzy system with triangular memberships on a grid partition.

    Args:
        n_mfs: membership functions per input (the paper: 3).
        epochs: at most this many hybrid epochs in :meth:`fit` (0: least squares on the grid only).
        tol: stop when ten epochs in a row lower the best mean squared error by less than this fraction.
        step: the first gradient step of each premise parameter, in normalised input units (then
            resilient: 1.2 times while its gradient keeps its sign, halved when it turns, at most
            :data:`MAX_STEP`).

    Inputs are normalised to [0, 1] over the training data's range (and clipped to it when
    predicting), so the premises are in normalised units and the consequents act on normalised
    inputs. After :meth:`fit`: ``premises_`` (n_inputs, n_mfs, 3) the triangles' (left foot, peak,
    right foot), ``consequents_`` (n_rules, n_inputs + 1) the rules' ``a_r0, a_r1, ...``,
    ``input_range_`` (n_inputs, 2) the normalisation, ``loss_history_`` the mean squared error
    after each epoch's least squares (the fitted system is the epoch of the smallest), and
    ``epochs_`` each epoch's ``(premises, consequents)`` (:meth:`use_epoch` makes one of them the
    fitted system).

    Raises:
        ValueError: a bad setting.
    """

    def __init__(self, *, n_mfs: int = 3, epochs: int = 100, tol: float = 1e-4, step: float = 0.01) -> None:
        self.n_mfs = check_int("n_mfs", n_mfs, lo=2)
        self.epochs = check_int("epochs", epochs, lo=0)
        self.tol = check_positive("tol", tol)
        self.step = check_positive("step", step)
        self.premises_: NDArray[np.float64] | None = None

    def _normalise(self, x: ArrayLike) -> NDArray[np.float64]:
        x = np.asarray(x, dtype=np.float64)
        lo, hi = self.input_range_[:, 0], self.input_range_[:, 1]
        if x.ndim != 2 or x.shape[1] != lo.size:
            raise ValueError(f"X must have shape (N, {lo.size}), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("X must be finite")
        return np.clip((x - lo) / (hi - lo), 0.0, 1.0)

    def _design(
        self, u: NDArray[np.float64], premises: NDArray[np.float64], z: NDArray[np.float64] | None = None
    ) -> tuple[NDArray, NDArray, NDArray]:
        """Memberships (N, n, m), normalised strengths (N, R) and the consequents' regressors (N, R, n + 1 [+ n_z])."""
        mu = _memberships(u, premises)
        w = _rule_strengths(mu)
        wbar = w / (w.sum(axis=1, keepdims=True) + 1e-300)
        x1 = np.column_stack([np.ones(u.shape[0]), u] if z is None else [np.ones(u.shape[0]), u, z])
        return mu, wbar, wbar[:, :, None] * x1[:, None, :]

    def _extra(self, Z: ArrayLike | None, n: int) -> NDArray[np.float64] | None:
        """The consequent-only regressors, checked against the fitted system's count (None: none)."""
        want = getattr(self, "n_consequent_regressors_", 0)
        if Z is None:
            if want:
                raise ValueError(
                    f"this system was fitted with {want} consequent regressors; pass Z of shape (N, {want})"
                )
            return None
        z = np.asarray(Z, dtype=np.float64)
        if z.ndim != 2 or z.shape != (n, want) or not np.all(np.isfinite(z)):
            raise ValueError(f"Z must be {n} x {want} finite numbers (the consequent regressors), got shape {z.shape}")
        return z

    def fit(self, X: ArrayLike, y: ArrayLike, Z: ArrayLike | None = None) -> TakagiSugeno:
        """Hybrid training (least squares for the consequents, gradient descent for the premises).

        Args:
            X: inputs, shape (N, n_inputs).
            y: targets, shape (N,).
            Z: optional consequent-only regressors, shape (N, n_z): in every rule's linear consequent, not
                in the premises (not normalised; e.g. a tone's sine and cosine). None: the paper's system.

        Raises:
            ValueError: shapes that do not match, values not finite, an input that is constant.
        """
        x = np.asarray(X, dtype=np.float64)
        t = np.asarray(y, dtype=np.float64)
        if x.ndim != 2 or t.shape != (x.shape[0],) or x.shape[0] < 2:
            raise ValueError(f"X must be (N, n_inputs) and y (N,) with N >= 2, got {x.shape} and {t.shape}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(t))):
            raise ValueError("X and y must be finite")
        lo, hi = x.min(axis=0), x.max(axis=0)
        if np.any(hi <= lo):
            raise ValueError(f"every input must vary over the training data; constant: {np.flatnonzero(hi <= lo)}")
        z = None
        if Z is not None:  # checked before the fitted state changes (a failed refit leaves the system as it was)
            z = np.asarray(Z, dtype=np.float64)
            if z.ndim != 2 or z.shape[0] != x.shape[0] or not np.all(np.isfinite(z)):
                raise ValueError(
                    f"Z must be {x.shape[0]} x n_z finite numbers (the consequent regressors), got shape {z.shape}"
                )
        self.n_consequent_regressors_ = 0 if z is None else z.shape[1]
        self.input_range_ = np.column_stack([lo, hi])
        u = self._normalise(x)
        premises = grid_premises(x.shape[1], self.n_mfs)
        delta = np.full(premises.shape, self.step)
        last_grad = np.zeros(premises.shape)
        history, best, stall = [], (np.inf, premises, None), 0
        self.epochs_: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []
        for _ in range(self.epochs + 1):
            consequents, loss = self._least_squares(u, t, premises, z)  # forward pass: the consequents
            history.append(loss)
            self.epochs_.append((premises, consequents))
            if loss < best[0]:
                stall = stall + 1 if loss > best[0] * (1.0 - self.tol) else 0
                best = (loss, premises, consequents)
            else:
                stall += 1
            if stall >= PATIENCE or loss == 0.0:
                break
            # backward pass: a resilient gradient step on the premises (Riedmiller & Braun 1993, RPROP-)
            grad = self._premise_gradient(u, t, premises, consequents, z)
            turn = np.sign(grad * last_grad)
            delta = np.where(turn > 0, np.minimum(1.2 * delta, MAX_STEP), np.where(turn < 0, 0.5 * delta, delta))
            grad = np.where(turn < 0, 0.0, grad)
            premises = _ordered(premises - np.sign(grad) * delta)
            last_grad = grad
        self.premises_, self.consequents_ = best[1], best[2]
        self.loss_history_ = np.array(history)
        return self

    def use_epoch(self, epoch: int) -> TakagiSugeno:
        """Make the system of ``epoch`` (an index into ``epochs_`` and ``loss_history_``) the fitted one.

        Raises:
            ValueError: not fitted, or no such epoch.
        """
        if self.premises_ is None:
            raise ValueError("this TakagiSugeno is not fitted; call fit(X, y) first")
        check_int("epoch", epoch, lo=0, hi=len(self.epochs_) - 1)
        self.premises_, self.consequents_ = self.epochs_[epoch]
        return self

    def _least_squares(
        self,
        u: NDArray[np.float64],
        t: NDArray[np.float64],
        premises: NDArray[np.float64],
        z: NDArray[np.float64] | None = None,
    ) -> tuple[NDArray[np.float64], float]:
        _, _, design = self._design(u, premises, z)
        d = design.reshape(u.shape[0], -1)
        # Normal equations (N x 108 -> 108 x 108), solved for the minimum-norm solution: the
        # consequents of a grid are not unique (two rules' linear terms blend into one quadratic per cell).
        # Two steps of iterative refinement on the residual recover the accuracy the normal equations lose.
        gram = d.T @ d
        theta = np.zeros(d.shape[1])
        for _ in range(3):
            theta = theta + scipy.linalg.lstsq(gram, d.T @ (t - d @ theta), cond=1e-13, check_finite=False)[0]
        return theta.reshape(design.shape[1], -1), float(np.mean((d @ theta - t) ** 2))

    def _loss(self, u, t, premises, consequents, z=None) -> float:
        _, _, design = self._design(u, premises, z)
        return float(np.mean((np.einsum("nrc,rc->n", design, consequents) - t) ** 2))

    def _premise_gradient(
        self,
        u: NDArray[np.float64],
        t: NDArray[np.float64],
        premises: NDArray[np.float64],
        consequents: NDArray,
        z: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """d(mean squared error)/d(premises), (n, m, 3): back-propagated through the normalised strengths."""
        n_in, m = premises.shape[:2]
        mu = _memberships(u, premises)
        w = _rule_strengths(mu)
        s = w.sum(axis=1) + 1e-300
        x1 = np.column_stack([np.ones(u.shape[0]), u] if z is None else [np.ones(u.shape[0]), u, z])
        f = x1 @ consequents.T  # (N, R) rule outputs
        out = np.sum(w * f, axis=1) / s
        d_w = (2.0 * (out - t) / u.shape[0] / s)[:, None] * (f - out[:, None])  # dE/dw_r
        d_w = d_w.reshape((u.shape[0],) + (m,) * n_in)
        letters = string.ascii_letters[:n_in]
        grad = np.empty_like(premises)
        for i in range(n_in):  # dE/dmu_i,j: the other inputs' memberships summed out
            others = [k for k in range(n_in) if k != i]
            spec = f"Z{letters}," + ",".join(f"Z{letters[k]}" for k in others) + f"->Z{letters[i]}"
            d_mu = np.einsum(spec, d_w, *(mu[:, k, :] for k in others))  # (N, m)
            a, b, c = premises[i, :, 0], premises[i, :, 1], premises[i, :, 2]
            x = u[:, i, None]
            left = (x > a) & (x <= b)
            right = (x > b) & (x < c)
            da = np.where(left, (x - b) / (b - a) ** 2, 0.0)
            db = np.where(left, -(x - a) / (b - a) ** 2, 0.0) + np.where(right, (c - x) / (c - b) ** 2, 0.0)
            dc = np.where(right, (x - b) / (c - b) ** 2, 0.0)
            grad[i] = np.stack([(d_mu * da).sum(0), (d_mu * db).sum(0), (d_mu * dc).sum(0)], axis=1)
        return grad

    def predict(self, X: ArrayLike, Z: ArrayLike | None = None) -> NDArray[np.float64]:
        """The system's output for inputs ``X`` (N, n_inputs) (and its consequent regressors ``Z``, as fitted);
        inputs outside the training range are clipped."""
        if self.premises_ is None:
            raise ValueError("this TakagiSugeno is not fitted; call fit(X, y) first")
        u = self._normalise(X)
        _, _, design = self._design(u, self.premises_, self._extra(Z, u.shape[0]))
        return np.einsum("nrc,rc->n", design, self.consequents_)


def _epoch_row(
    model: TakagiSugeno,
    epoch: int,
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    free: NDArray[np.bool_],
    onsets: NDArray[np.intp],
    window: int,
    sample_rate_hz: float,
    z: NDArray[np.float64] | None = None,
) -> dict[str, Any]:
    """One epoch's threshold (largest contact-free error) and its detection delays of the touches at ``onsets``."""
    est = model.predict(x, z)
    thr = float(np.max(np.abs(est[free] - y[free])))
    above = np.abs(est) >= thr
    ends = np.minimum(onsets + window + 1, est.size)
    first = [int(np.argmax(above[i:j])) if above[i:j].any() else -1 for i, j in zip(onsets, ends, strict=True)]
    delays = np.array([d for d in first if d >= 0], dtype=np.float64) / sample_rate_hz
    return {
        "epoch": epoch,
        "loss": float(model.loss_history_[epoch]),
        "threshold_nm": thr,
        "detected": int(delays.size),
        "touches": int(onsets.size),
        "median_delay_ms": float(1000.0 * np.median(delays)) if delays.size else math.inf,
    }


def _ordered(premises: NDArray[np.float64]) -> NDArray[np.float64]:
    """Each triangle's (foot, peak, foot) sorted, with half-widths of at least MIN_WIDTH."""
    p = np.sort(premises, axis=-1)
    p[..., 0] = np.minimum(p[..., 0], p[..., 1] - MIN_WIDTH)
    p[..., 2] = np.maximum(p[..., 2], p[..., 1] + MIN_WIDTH)
    return p


class FuzzyDetector:
    """Collision detection on a Takagi-Sugeno estimate of one joint's external torque (a Detector).

    Args:
        model: a fitted :class:`TakagiSugeno` on the inputs (position error ``q_cmd - q`` in rad,
            commanded velocity in rad/s, measured torque in Nm), in that order.
        threshold_nm: the detection threshold on the estimated ``|tau_ext|``, Nm (the paper: the
            largest estimation error on contact-free training data, :meth:`train`).
        joint: the joint's index in the joint streams.
        sample_rate_hz: the streams' sample rate, Hz (the spacing of a block's samples).
        mesh: the mesh-tone consequent regressors the model was fitted with (``TakagiSugeno.fit``'s ``Z``:
            ``mesh.raw`` of the joint position; an extension beyond the paper), or None (the paper's system).

    Observation keys (:data:`FUZZY_OBS_KEYS`): ``joint_pos`` (rad), ``joint_torque`` (link-side,
    Nm), ``joint_pos_cmd`` and ``joint_vel_cmd`` (the position controller's commanded position, rad,
    and velocity, rad/s), each ``(dof,)`` (one sample at ``info["time_s"]``) or ``(K, dof)`` (K samples,
    newest last); info: ``time_s``.

    ``update`` returns ``Detection(label="collision")`` while the latest sample's estimate reaches the
    threshold (confidence 0.5 at the threshold, 1 at twice it), else None. ``estimate_nm`` holds the
    latest estimate, ``estimates_nm`` the estimates of the latest update's samples, ``level`` the
    latest ``|estimate| / threshold`` and ``first_exceed_s`` the time of the sample at which the current
    run at or above the threshold began (None below it).

    Raises:
        ValueError: a model that is not fitted or not on three inputs, a bad threshold, joint or rate.
    """

    def __init__(
        self,
        model: TakagiSugeno,
        *,
        threshold_nm: float,
        joint: int = 0,
        sample_rate_hz: float = 500.0,
        mesh: MeshRegressors | None = None,
    ) -> None:
        if not isinstance(model, TakagiSugeno) or model.premises_ is None or model.premises_.shape[0] != 3:
            raise ValueError(f"model must be a TakagiSugeno fitted on 3 inputs, got {model!r}")
        if mesh is not None and not isinstance(mesh, MeshRegressors):
            raise ValueError(f"mesh must be a MeshRegressors or None, got {mesh!r}")
        want = getattr(model, "n_consequent_regressors_", 0)
        if (0 if mesh is None else mesh.n_inputs) != want:
            raise ValueError(f"the model has {want} consequent regressors, the mesh {mesh!r} gives another count")
        self.mesh = mesh
        self.model = model
        self.threshold_nm = check_positive("threshold_nm", threshold_nm, unit="Nm")
        self.joint = check_int("joint", joint, lo=0)
        self.sample_rate_hz = check_positive("sample_rate_hz", sample_rate_hz, unit="Hz")
        self.epoch_table: list[dict[str, Any]] | None = None  # train(epoch_selection="detection")'s table
        self.epoch: int | None = None  # the kept epoch of the model's hybrid training (set by train)
        self.reset()

    @classmethod
    def train(
        cls,
        position_error_rad: ArrayLike,
        commanded_velocity_rad_per_s: ArrayLike,
        torque_nm: ArrayLike,
        external_torque_nm: ArrayLike,
        *,
        contact_free: ArrayLike,
        joint: int = 0,
        sample_rate_hz: float = 500.0,
        model: TakagiSugeno | None = None,
        epoch_selection: str = "loss",
        detection_window_s: float = 0.3,
        joint_position_rad: ArrayLike | None = None,
        mesh_ratio: float | None = None,
        mesh_harmonics: tuple[int, ...] = (2,),
        mesh_speed_order: int = 0,
        series_starts: ArrayLike | None = None,
    ) -> FuzzyDetector:
        """The paper's training: fit on motion with and without contact, threshold = max contact-free error.

        Args:
            position_error_rad: ``q_cmd - q`` of the joint, one sample per entry, rad.
            commanded_velocity_rad_per_s: the commanded joint velocity, rad/s.
            torque_nm: the measured link-side joint torque, Nm.
            external_torque_nm: the target: the external torque a force sensor measured, Nm.
            contact_free: a boolean mask of the samples of the contact-free motion (their largest
                estimation error is the threshold); at least one sample.
            joint: the joint's index in the observations the detector will see.
            sample_rate_hz: the observations' sample rate, Hz.
            model: the (unfitted) system to train; None: ``TakagiSugeno()``.
            epoch_selection: which epoch of the hybrid training is kept (:data:`EPOCH_SELECTIONS`):
                "loss", the smallest mean squared error over all samples (Jang's), or "detection":
                for each epoch its threshold (its largest contact-free error) and the delay from
                each touch's first non-zero target sample to its estimate's first sample at that
                threshold (within ``detection_window_s``); kept is the epoch that detects the most
                touches, then the one of the smallest median delay, then the smaller loss. The
                squared error weighs the touches' large errors (the paper's Fig. 4a) against the
                contact-free ones, and the largest contact-free error, the threshold, moves by a
                factor of two between epochs of nearly equal loss; this picks the epoch by what the
                detector is for, on the training data alone. Without touches (no non-zero target
                outside ``contact_free``) it falls back to "loss".
            detection_window_s: a touch not detected this long after its onset counts as missed, s.
            joint_position_rad: the joint's measured position, rad (needed with ``mesh_ratio``; the series
                joined as the others are).
            mesh_ratio: None (default): the paper's system. A gear ratio ``N`` (the robot's datasheet
                value): the mesh harmonics ``sin(h N q)``, ``cos(h N q)`` (:class:`detection.arx.MeshRegressors`)
                as consequent-only regressors in every rule (an extension beyond the paper; still 27 rules).
            mesh_harmonics: the harmonics ``h`` (default ``(2,)``, the two-lobe wave generator).
            mesh_speed_order: their coefficients' power series in the speed (:class:`MeshRegressors`).
            series_starts: where the joined series' runs start (sample indices; 0 is always one): the speed's
                backward difference starts afresh there (v = 0 at a run's first sample), not across the join.
                None: one run.

        The epoch table is kept as ``epoch_table`` (None with "loss"): per epoch ``epoch``,
        ``loss``, ``threshold_nm``, ``detected``, ``touches`` and ``median_delay_ms``; and
        ``epoch`` the kept one.

        Raises:
            ValueError: series of unequal length, a mask that is not boolean or selects nothing, a
                bad ``epoch_selection`` or window.
        """
        x = np.column_stack(
            [
                np.asarray(v, dtype=np.float64).ravel()
                for v in (position_error_rad, commanded_velocity_rad_per_s, torque_nm)
            ]
        )
        y = np.asarray(external_torque_nm, dtype=np.float64).ravel()
        free = np.asarray(contact_free)
        if free.dtype != bool or free.shape != y.shape or not free.any():
            raise ValueError(f"contact_free must be a boolean mask of {y.size} samples, some True, got {free!r}")
        check_choice("epoch_selection", epoch_selection, EPOCH_SELECTIONS)
        fs = check_positive("sample_rate_hz", sample_rate_hz, unit="Hz")
        window = round(check_positive("detection_window_s", detection_window_s, unit="s") * fs)
        mesh, z = None, None
        if mesh_ratio is not None:
            mesh = MeshRegressors(
                ratio=mesh_ratio, harmonics=mesh_harmonics, lags=1, speed_order=mesh_speed_order, sample_rate_hz=fs
            )
            if joint_position_rad is None:
                raise ValueError("mesh_ratio needs joint_position_rad (the joint's measured position series)")
            q = np.asarray(joint_position_rad, dtype=np.float64).ravel()
            if q.shape != y.shape or not np.all(np.isfinite(q)):
                raise ValueError(f"joint_position_rad must be {y.size} finite positions, got shape {q.shape}")
            starts = np.unique(np.concatenate([[0], np.asarray([] if series_starts is None else series_starts)]))
            ok = starts.dtype.kind in "iuf" and np.all(starts == np.round(starts))
            if not ok or starts[0] < 0 or starts[-1] >= q.size:
                raise ValueError(f"series_starts must be sample indices in [0, {q.size}), got {series_starts!r}")
            bounds = [*starts.astype(int).tolist(), q.size]
            z = np.concatenate([mesh.raw(q[a:b]) for a, b in itertools.pairwise(bounds)])
        fitted = (TakagiSugeno() if model is None else model).fit(x, y, z)
        table = None
        touched = y != 0.0
        onsets = np.flatnonzero(touched & ~np.concatenate([[False], touched[:-1]]) & ~free)
        if epoch_selection == "detection" and onsets.size:
            table = [
                _epoch_row(fitted.use_epoch(k), k, x, y, free, onsets, window, fs, z)
                for k in range(len(fitted.epochs_))
            ]
            best = min(table, key=lambda r: (-r["detected"], r["median_delay_ms"], r["loss"]))
            fitted.use_epoch(best["epoch"])
        error = np.abs(fitted.predict(x[free], None if z is None else z[free]) - y[free])
        detector = cls(fitted, threshold_nm=float(error.max()), joint=joint, sample_rate_hz=sample_rate_hz, mesh=mesh)
        detector.epoch_table = table
        kept = [k for k, (p, _) in enumerate(fitted.epochs_) if p is fitted.premises_]
        detector.epoch = kept[-1] if kept else None
        return detector

    def reset(self) -> None:
        """Forget the episode."""
        self.estimate_nm = 0.0
        self.estimates_nm = np.empty(0)
        self.level = 0.0
        self.first_exceed_s: float | None = None
        self._last_q: float | None = None  # with mesh: the latest position (the next sample's speed)

    def update(self, obs: Mapping[str, Any], info: Mapping[str, Any]) -> Detection | None:
        """Estimate this step's external torques; a Detection while the latest reaches the threshold."""
        s, times = joint_samples(obs, info, FUZZY_OBS_KEYS, joint=self.joint, sample_rate_hz=self.sample_rate_hz)
        x = np.column_stack([s["joint_pos_cmd"] - s["joint_pos"], s["joint_vel_cmd"], s["joint_torque"]])
        z = None
        if self.mesh is not None:
            z = self.mesh.raw(s["joint_pos"], self._last_q)
            self._last_q = float(s["joint_pos"][-1])
        est = self.model.predict(x, z)
        levels = np.abs(est) / self.threshold_nm
        self.first_exceed_s = run_start(levels, times, self.first_exceed_s)
        self.estimates_nm, self.estimate_nm, self.level = est, float(est[-1]), float(levels[-1])
        if self.level < 1.0:
            return None
        return Detection(time_s=float(info["time_s"]), label=COLLISION, confidence=min(1.0, 0.5 * self.level))

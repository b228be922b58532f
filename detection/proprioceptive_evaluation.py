"""The fuzzy/time-series paper's evaluation (sections 3-4, Tab. 1, Figs. 7-9) on ``ImpactGym/SingleJointSine-v0``.

The protocol, as the paper's:

1. **Data.** Two training runs of the sine chirp (0.05-0.3 Hz, up to 2 rad/s), one contact-free
   and one with the hand touching at random (:func:`record_run`; by default two such pairs,
   ``training_pairs``, a deviation: every threshold then the largest error over both contact-free
   chirps); for the evaluation, one
   constant-velocity pass with one collision at each of 0.5 and 1.0 rad/s, and ``free_eval_s`` of
   contact-free constant-velocity passes at each speed (the false alarms and the acceleration
   phases). Joint 1's torque is tared on each run's rest at its start (its axis is vertical, so at
   rest the sensor reads only its bias, drawn per episode by the sensor model). The touches are
   the paper's by default (``touch="push"``: the hand presses the moving link, the torque rising
   and falling over 0.3-0.6 s, Figs. 5 and 8), and the position controller feeds the reference
   acceleration forward through the robot's model (``feedforward``); with
   ``impact_collisions`` the detectors also meet one ISO/TS 15066 transient impact per speed
   (detection times only).
2. **Training.** The Takagi-Sugeno system on both training runs (target: the force sensor's
   torque), the externally-dependent AR model on the contact-free one (orders over the paper's
   grid by the held-out prediction error of the run's two halves, or by the paper's BIC), the
   momentum observer exact and with a stated model error; each threshold is the largest error on
   the contact-free training run (section 3.1: the fuzzy system's estimate, section 3.2: the AR
   prediction error, and for the observers their residual). With ``threshold_rule="extreme_value"``
   (a stated deviation, :func:`extreme_value_factor`) every method's largest contact-free error is
   scaled by the same closed-form factor, so that it bounds the noise of hours of motion, not of the
   70 s it was measured on.
3. **Scoring.** Each trained detector streams the recorded runs offline, as the paper's did
   (section 4: "we record the data ... and provide them to the trained systems"): a collision is
   detected at the first sample at or above the threshold after the force sensor's first non-zero
   sample; the detection time is the difference (Tab. 1). False alarms are threshold crossings on
   the contact-free evaluation runs, per minute. The observers' and the fuzzy system's largest
   ``|estimate|`` during the acceleration phases of the contact-free runs is the paper's false
   torque during acceleration (section 4: 1.2 Nm of the model-based estimate, none of the fuzzy).
4. **Torque windows.** :func:`torque_windows` records ImpactProtocol-v0 impacts (hard: metal,
   wood, plastic; soft: foam, cardboard; body: hand, lower arm, upper arm) and cuts a window of the
   link-side joint torques around each onset; :func:`window_accuracy` is the
   :class:`detection.TorqueWindowClassifier`'s 5-fold cross-validated accuracy on the three classes.

:func:`evaluate` runs it all and answers the JSON-simple result; :func:`save_plots` draws Figs. 7-9.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

import envs
from detection.arx import ORDER_CRITERIA, ARDetector, MeshRegressors
from detection.fuzzy import EPOCH_SELECTIONS, FuzzyDetector, TakagiSugeno
from detection.observer import ModelMismatch, MomentumObserver
from detection.torque_window import TorqueWindowClassifier
from envs.model.robots import ROBOTS
from envs.physics.friction import IIWA_FRICTION
from envs.tasks.single_joint import TOUCHES
from envs.validate import check_bool, check_choice, check_int, check_number, check_seed
from envs.world.structure import StructureSpec, structure_spec

__all__ = [
    "MATERIAL_CLASSES",
    "MESH_METHODS",
    "METHODS",
    "OBSERVER_GAINS_PER_S",
    "THRESHOLD_RULES",
    "EvaluationSettings",
    "Run",
    "Scores",
    "TrainedDetectors",
    "choose_observer_gain",
    "detection_time_s",
    "detection_times_ms",
    "evaluate",
    "extreme_value_factor",
    "false_alarms",
    "first_order_ramp_delay_s",
    "record_run",
    "save_plots",
    "series",
    "torque_windows",
    "train_detectors",
    "window_accuracy",
]

ENV_ID = "ImpactGym/SingleJointSine-v0"
METHODS = ("fuzzy", "time_series", "model_based", "model_based_exact")
# The extension beyond the paper (EvaluationSettings.mesh_regressors): the learned torque models again, with the
# gears' mesh harmonics as regressors (detection.arx.MeshRegressors), scored beside the paper's methods.
MESH_METHODS = ("fuzzy_mesh", "time_series_mesh")
# Tab. 1 of the paper: threshold (Nm) and detection time (ms) at 0.5 / 1.0 rad/s.
PAPER_TABLE = {
    "fuzzy": {"threshold_nm": 0.4, "detection_time_ms": {"0.5": 28.0, "1.0": 16.0}},
    "time_series": {"threshold_nm": 1.3, "detection_time_ms": {"0.5": 26.0, "1.0": 32.0}},
    "model_based": {"threshold_nm": 1.2, "detection_time_ms": {"0.5": 42.0, "1.0": 28.0}},
}
# The torque-window classes: the IMU paper's materials grouped by what they are [D].
MATERIAL_CLASSES = {
    "metal": "hard",
    "wood": "hard",
    "plastic": "hard",
    "foam": "soft",
    "cardboard": "soft",
    "hand": "body",
    "lower_arm": "body",
    "upper_arm": "body",
}
# The IMU spectrum classifier's measured figures beside which the torque-window accuracy is read (README,
# "Measured on this machine": evaluate_spectrum on the 1944-run training grid's test repetitions, 9 classes).
IMU_CLASSIFIER_REFERENCE = {
    "lowest_test_precision_pct": 57.0,
    "lowest_class": "foam",
    "other_classes_test_precision_pct": "92.2-99.8",
    "classes": 9,
    "source": "README.md, Measured on this machine (scripts.evaluate_spectrum)",
}
DETECTION_WINDOW_S = 0.3  # a crossing this long after the onset still detects the collision; after it, a miss
# The observer gains K_O (1/s) that train_detectors chooses from on the training runs (observer_gain_per_s=None).
OBSERVER_GAINS_PER_S = (25.0, 50.0, 100.0, 200.0)
# How each threshold is set from the contact-free training run: "max", the paper's (section 4: the maximum
# training error), or "extreme_value", that maximum times extreme_value_factor (a stated deviation).
THRESHOLD_RULES = ("max", "extreme_value")


def extreme_value_factor(n_train: int, *, sample_rate_hz: float, operation_h: float) -> float:
    """The factor that scales a largest training error of ``n_train`` samples to ``operation_h`` hours of motion.

    The paper's threshold, the largest of ``n`` contact-free errors, is itself a random variable: for
    errors that are Gaussian with standard deviation ``sigma`` it sits near ``z_n sigma`` with
    ``z_n = Q^-1(1 / (2 n))`` (``Q`` the normal tail; the level that ``|e|`` exceeds about once in ``n``
    samples). Another run of as many samples exceeds it about half the time, and a run of ``m`` samples
    with probability ``m / (n + m)``: 63 % for the evaluation's 2 min against one 70 s training run. The
    level exceeded about once in ``operation_h`` hours at ``sample_rate_hz`` is ``z_op sigma`` with
    ``z_op = Q^-1(1 / (2 * 3600 operation_h * sample_rate_hz))``; so ``z_op / z_n`` times the largest
    training error bounds that long a motion's noise, whatever ``sigma`` is (no estimate of it needed).
    For 35 000 samples at 500 Hz and 8 h it is 1.289. It is conservative where the largest error is
    deterministic (an inexact model's inertia error, which does not grow with the motion's length).

    Raises:
        ValueError: ``n_train`` < 2 or a rate or duration that is not positive.
    """
    from scipy.stats import norm

    n = check_int("n_train", n_train, lo=2)
    fs = check_number("sample_rate_hz", sample_rate_hz, lo=0.0, lo_open=True, unit="Hz")
    hours = check_number("operation_h", operation_h, lo=0.0, lo_open=True, unit="h")
    z_op = float(norm.isf(0.5 / (3600.0 * hours * fs)))
    z_n = float(norm.isf(0.5 / n))
    return max(1.0, z_op / z_n)


def first_order_ramp_delay_s(threshold: float, gain_per_s: float, rise_nm_per_s: float) -> float:
    """When a ramp of ``rise_nm_per_s`` from zero, through ``K / (s + K)``, reaches ``threshold``, s.

    The exact observer's residual is the external torque through that filter (``K`` = ``K_O``), so this
    is its noise-free detection time on a push that rises at that rate: the response
    ``rise (t - (1 - exp(-K t)) / K)`` solved for ``threshold``. For ``K t`` small it is
    ``sqrt(2 threshold / (K rise))``; since the threshold is ``c K M sigma_v`` for a residual whose
    noise is the velocity sensor's through ``K M``, that is ``sqrt(2 c M sigma_v / rise)`` whatever
    ``K`` is (docs/proprioceptive_detection.md).

    Raises:
        ValueError: a value that is not positive.
    """
    from scipy.optimize import brentq

    thr = check_number("threshold", threshold, lo=0.0, lo_open=True, unit="Nm")
    k = check_number("gain_per_s", gain_per_s, lo=0.0, lo_open=True, unit="1/s")
    rise = check_number("rise_nm_per_s", rise_nm_per_s, lo=0.0, lo_open=True, unit="Nm/s")
    f = lambda t: rise * (t - (-math.expm1(-k * t)) / k) - thr
    hi = thr / rise + 1.0 / k  # the ramp's response is at least rise (t - 1/K)
    return float(brentq(f, 0.0, hi + 1e-12, xtol=1e-9))


@dataclass(frozen=True, kw_only=True)
class EvaluationSettings:
    """What :func:`evaluate` runs.

    Attributes:
        seed: the first episode seed (the others follow it).
        train_s: each training run's length (contact-free and with touches), s; 70 s gives the
            paper's 70 000 samples at 500 Hz over both.
        training_pairs: how many pairs of training runs (one contact-free, one with touches) are
            recorded: 1, the paper's; more (a deviation, 2 by default) trains the fuzzy system on all
            of them and takes every method's threshold as the largest error over all the
            contact-free ones. The largest error of a fitted model on the one run it was fitted to
            is not a bound on other motion: the fuzzy system's, set by the chirp's fast end, was
            0.38 and 1.43 Nm on seeds 100 and 0 with one pair, and seed 100's evaluation
            speed-ups exceeded it 21 times a minute; with two pairs it was 0.84 and 1.00 Nm
            (docs/proprioceptive_detection.md).
        free_eval_s: the contact-free constant-velocity motion at each speed, s (>= 60 for the
            false-alarm rate the paper's Tab. 1 implies).
        speeds_radps: the evaluation speeds (the paper's 0.5 and 1.0 rad/s).
        model_error: the inexact observer's model (masses, inertias and friction off by stated
            percentages).
        observer_gain_per_s: the observers' gain ``K_O``, 1/s; None: each observer's own, chosen on
            the training runs from :data:`OBSERVER_GAINS_PER_S` (:func:`choose_observer_gain`).
        fuzzy_epochs: the hybrid training's epochs (at most; it stops earlier when it stalls).
        fuzzy_epoch_selection: which epoch the fuzzy system keeps: "loss" (the least squared error,
            Jang's) or "detection" (the one that detects the touched training run's touches soonest
            at its own threshold; :meth:`detection.FuzzyDetector.train`). Not "detection" by
            default: chosen for its low largest training error, that threshold is optimistic (seed
            100: 0.41 Nm instead of 0.61, and 2 false alarms in the minute at 1.0 rad/s).
        ar_order: a fixed ``(na, pa)`` of the AR model; None: chosen by ``ar_criterion``.
        ar_criterion: how the AR orders are chosen over the paper's grid (na 1-20, pa 1-10) on the
            contact-free training run: "held_out" (the one-step prediction error on each half of
            the run, fitted on the other half) or "bic" (the paper's; in-sample).
        ar_every_sample: the AR model (at 100 Hz) is evaluated at every 500 Hz sample, on the
            block means that end there, instead of once per completed 10 ms block
            (:class:`detection.ARDetector`, ``every_sample``); its threshold is then the largest
            error over every sample of the contact-free training run.
        touch: how the hand touches in the runs with collisions: "push" (the paper's: a press of
            the moving link, rising and falling over 0.3-0.6 s) or "impact" (the ISO/TS 15066
            surrogate's 8 ms transient contact).
        impact_collisions: also score each speed on a collision of the other kind than ``touch``
            ("impact" when ``touch`` is "push"): detection times only, beside the table.
        feedforward: whether the position controller adds ``M(q) ddq_ref`` (the reference
            acceleration through the robot's model), so that the position error carries friction
            and contact but not the link's inertia.
        threshold_rule: how each method's threshold comes from its errors on the contact-free
            training run (:data:`THRESHOLD_RULES`): "max", the paper's (the largest), or
            "extreme_value", the largest times :func:`extreme_value_factor` for ``operation_h`` (a
            deviation from the paper, the same factor for every method; the result then also holds
            the paper's rule's figures, ``paper_rule``).
        operation_h: the motion the "extreme_value" threshold is to bound, h (8: one shift).
        windows_per_material: ImpactProtocol impacts per material for the torque windows.
        structure: the envs' ``structure`` make kwarg (a :class:`envs.world.structure.StructureSpec` or a
            mapping of its fields; kept as the spec) for every run, the torque windows' included; None: the
            defaults (the gears' kinematic error on, the link side's readings). ``{"gear_error": False}``
            takes the error out.
        window_before_s, window_after_s: the torque window around the onset, s.
        folds: the cross-validation's folds.
        mesh_regressors: an extension beyond the paper (off by default): also train and score the fuzzy
            system and the AR model with the iiwa's gears' mesh harmonics as regressors (``fuzzy_mesh``,
            ``time_series_mesh``; the paper's four methods are unchanged beside them): ``sin(h N q)``,
            ``cos(h N q)`` at the harmonics ``mesh_harmonics`` of the datasheet's gear ratio ``N``
            (``envs.model.robots``, never the simulator's drawn phases), in the AR model as an ARX's
            exogenous regressors (:class:`detection.arx.MeshRegressors`), in the fuzzy system as
            consequent-only regressors. They can only help where the gears' phases stay the same from
            training to test: one robot instance (``structure={"instance_seed": ...}``: its gears and its
            structural frequencies the same every episode).
        mesh_harmonics: the harmonics ``h`` (``(2,)``: the two-lobe wave generator's ``2 N q``).
        mesh_lags: the ARX's lags of each mesh regressor (at 100 Hz).
        mesh_speed_order: the ARX's mesh coefficients' power series in the speed.
        fuzzy_mesh_speed_order: the fuzzy consequents' mesh regressors' power series in the speed.
    """

    seed: int = 0
    train_s: float = 70.0
    training_pairs: int = 2
    free_eval_s: float = 60.0
    speeds_radps: tuple[float, ...] = (0.5, 1.0)
    model_error: ModelMismatch = field(
        default_factory=lambda: ModelMismatch(mass_pct=25.0, inertia_pct=25.0, friction_pct=-30.0)
    )
    observer_gain_per_s: float | None = None
    fuzzy_epochs: int = 30
    fuzzy_epoch_selection: str = "loss"
    ar_order: tuple[int, int] | None = None
    ar_criterion: str = "held_out"
    ar_every_sample: bool = True
    touch: str = "push"
    feedforward: bool = True
    impact_collisions: bool = True
    threshold_rule: str = "max"
    operation_h: float = 8.0
    windows_per_material: int = 15
    structure: StructureSpec | Mapping[str, Any] | None = None
    window_before_s: float = 0.02
    window_after_s: float = 0.1
    folds: int = 5
    mesh_regressors: bool = False
    mesh_harmonics: tuple[int, ...] = (2,)
    mesh_lags: int = 6
    mesh_speed_order: int = 6
    fuzzy_mesh_speed_order: int = 0

    def __post_init__(self) -> None:
        check_seed(self.seed)
        check_number("train_s", self.train_s, lo=2.0, hi=3600.0, unit="s")
        check_int("training_pairs", self.training_pairs, lo=1, hi=4)  # seeds seed + 2k, + 2k + 1 stay below + 10
        check_number("free_eval_s", self.free_eval_s, lo=1.0, hi=3600.0, unit="s")
        if not self.speeds_radps or not all(0.0 < float(v) <= 2.0 for v in self.speeds_radps):
            raise ValueError(f"speeds_radps must be speeds in (0, 2] rad/s, got {self.speeds_radps!r}")
        if not isinstance(self.model_error, ModelMismatch):
            raise ValueError(f"model_error must be a ModelMismatch, got {self.model_error!r}")
        if self.observer_gain_per_s is not None:
            check_number("observer_gain_per_s", self.observer_gain_per_s, lo=0.0, hi=200.0, lo_open=True, unit="1/s")
        check_int("fuzzy_epochs", self.fuzzy_epochs, lo=1)
        check_choice("fuzzy_epoch_selection", self.fuzzy_epoch_selection, EPOCH_SELECTIONS)
        check_choice("ar_criterion", self.ar_criterion, ORDER_CRITERIA)
        check_bool("ar_every_sample", self.ar_every_sample)
        check_choice("touch", self.touch, TOUCHES)
        check_bool("feedforward", self.feedforward)
        check_bool("impact_collisions", self.impact_collisions)
        check_choice("threshold_rule", self.threshold_rule, THRESHOLD_RULES)
        check_number("operation_h", self.operation_h, lo=0.0, hi=1e5, lo_open=True, unit="h")
        check_int("windows_per_material", self.windows_per_material, lo=0)
        # Checked here and kept as the (frozen, hashable) spec itself, which the envs take as well.
        object.__setattr__(self, "structure", structure_spec(self.structure, where="structure"))
        check_number("window_before_s", self.window_before_s, lo=0.0, hi=1.0, unit="s")
        check_number("window_after_s", self.window_after_s, lo=0.02, hi=1.0, unit="s")
        check_int("folds", self.folds, lo=2)
        check_bool("mesh_regressors", self.mesh_regressors)
        # the mesh settings checked by MeshRegressors' rules, the message naming this class's field
        for name, kwargs in (
            ("mesh_harmonics", {"harmonics": self.mesh_harmonics}),
            ("mesh_lags", {"lags": self.mesh_lags}),
            ("mesh_speed_order", {"speed_order": self.mesh_speed_order}),
        ):
            try:
                MeshRegressors(ratio=1.0, **kwargs)
            except ValueError as exc:
                raise ValueError(f"{name}: {exc}") from None
        check_int("fuzzy_mesh_speed_order", self.fuzzy_mesh_speed_order, lo=0, hi=12)
        object.__setattr__(self, "mesh_harmonics", tuple(int(h) for h in self.mesh_harmonics))

    @property
    def methods(self) -> tuple[str, ...]:
        """The methods scored: the paper's (:data:`METHODS`), and with ``mesh_regressors`` :data:`MESH_METHODS`."""
        return METHODS + (MESH_METHODS if self.mesh_regressors else ())


@dataclass(frozen=True, kw_only=True)
class Run:
    """One recorded episode of the single-joint bed, joint 1's torque tared.

    Attributes:
        name: what it is ("train_free", "eval_0.5", ...).
        time_s: (N,) the samples' times, s.
        joint_pos, joint_vel, joint_torque, joint_pos_cmd, joint_vel_cmd: (N, 7) the observation's streams.
        tau_ext_nm: (N,) the force sensor's torque on joint 1, Nm.
        accel_radps2: (N,) joint 1's reference acceleration (non-zero: an acceleration phase), rad/s^2.
        touch_times_s: the touches' start times, s.
        sample_rate_hz: the streams' rate, Hz.
        tare_nm: joint 1's tare (its mean reading over the rest at the start), Nm.
    """

    name: str
    time_s: NDArray[np.float64]
    joint_pos: NDArray[np.float64]
    joint_vel: NDArray[np.float64]
    joint_torque: NDArray[np.float64]
    joint_pos_cmd: NDArray[np.float64]
    joint_vel_cmd: NDArray[np.float64]
    tau_ext_nm: NDArray[np.float64]
    accel_radps2: NDArray[np.float64]
    touch_times_s: tuple[float, ...]
    sample_rate_hz: float
    tare_nm: float

    @property
    def duration_s(self) -> float:
        """The run's length, s."""
        return float(self.time_s[-1] - self.time_s[0] + 1.0 / self.sample_rate_hz)

    @property
    def onsets_s(self) -> NDArray[np.float64]:
        """The force sensor's detections: the first sample of each contact with a non-zero torque, s."""
        on = np.abs(self.tau_ext_nm) > 0.0
        starts = np.flatnonzero(on & ~np.concatenate([[False], on[:-1]]))
        return self.time_s[starts]

    def obs(self) -> dict[str, NDArray[np.float64]]:
        """The run as one observation block (K = N samples, newest last)."""
        return {
            "joint_pos": self.joint_pos,
            "joint_vel": self.joint_vel,
            "joint_torque": self.joint_torque,
            "joint_pos_cmd": self.joint_pos_cmd,
            "joint_vel_cmd": self.joint_vel_cmd,
        }


def record_run(
    name: str,
    *,
    motion: str,
    collisions: bool,
    seed: int,
    speed_radps: float = 0.5,
    episode_s: float | None = None,
    touch: str = "push",
    feedforward: bool = False,
    structure: Mapping[str, Any] | None = None,
) -> Run:
    """Record one episode of ``ImpactGym/SingleJointSine-v0`` with a zero action (the profile alone).

    Joint 1's torque is tared on the mean of the samples of the rest at the start (its first
    ``rest_s``), the sensor's per-episode bias.
    """
    env = gym.make(
        ENV_ID,
        motion=motion,
        collisions=collisions,
        speed_radps=speed_radps,
        episode_s=episode_s,
        touch=touch,
        feedforward=feedforward,
        structure=structure,
    )
    try:
        obs, info = env.reset(seed=seed)
        task = env.unwrapped.task
        keys = ("joint_pos", "joint_vel", "joint_torque", "joint_pos_cmd", "joint_vel_cmd")
        rows: dict[str, list] = {k: [] for k in keys}
        times, tau_ext = [], []
        action = np.zeros(1, dtype=np.float32)
        truncated = terminated = False
        while not (truncated or terminated):
            obs, _, terminated, truncated, info = env.step(action)
            for k in keys:
                rows[k].append(obs[k])
            times.append(info["time_s"])
            tau_ext.append(info["tau_ext_nm"])
        t = np.asarray(times, dtype=np.float64)
        arrays = {k: np.asarray(v, dtype=np.float64) for k, v in rows.items()}
        rest = t < task.profile.rest_s - 1e-9
        tare = float(arrays["joint_torque"][rest, 0].mean()) if rest.any() else 0.0
        arrays["joint_torque"][:, 0] -= tare
        accel = task.profile.at(t)[2]
        touches = tuple(float(e["time_s"]) for e in task.drive.events)
        return Run(
            name=name,
            time_s=t,
            tau_ext_nm=np.asarray(tau_ext, dtype=np.float64),
            accel_radps2=np.asarray(accel, dtype=np.float64),
            touch_times_s=touches,
            sample_rate_hz=float(env.unwrapped.sample_rate_hz),
            tare_nm=tare,
            **arrays,
        )
    finally:
        env.close()


@dataclass
class TrainedDetectors:
    """The four detectors of Tab. 1, trained (thresholds set)."""

    fuzzy: FuzzyDetector
    time_series: ARDetector
    model_based: MomentumObserver
    model_based_exact: MomentumObserver
    train_s: dict[str, float]
    observer_gains: dict[str, Any] = field(default_factory=dict)
    # each method's threshold by the paper's rule (its largest contact-free training error), Nm, and the factor
    # the thresholds in force are that times (1 with threshold_rule="max")
    paper_thresholds_nm: dict[str, float] = field(default_factory=dict)
    threshold_factor: float = 1.0
    # the extension (EvaluationSettings.mesh_regressors): the learned models with the mesh harmonics, or None
    fuzzy_mesh: FuzzyDetector | None = None
    time_series_mesh: ARDetector | None = None

    @property
    def methods(self) -> tuple[str, ...]:
        """The methods trained: :data:`METHODS`, then those of :data:`MESH_METHODS` that were."""
        return METHODS + tuple(m for m in MESH_METHODS if getattr(self, m) is not None)

    def get(self, method: str) -> Any:
        """The detector of ``method`` (a name of :attr:`methods`)."""
        return getattr(self, method)


def _observer(gain: float, threshold: float, model_error: ModelMismatch | None) -> MomentumObserver:
    return MomentumObserver(
        "iiwa",
        gain_per_s=gain,
        threshold_nm=threshold,
        friction=IIWA_FRICTION.torque,
        model_error=model_error,
        joints=[0],
    )


def series(detector: Any, run: Run) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A detector's signal on a run: ``(times (M,), values (M,))`` in Nm.

    The fuzzy system's estimate and the AR model's prediction error (10 ms samples) from one block
    of the whole run; the observer's joint-1 residual sample by sample (it keeps only its latest).
    """
    detector.reset()
    info = {"time_s": float(run.time_s[-1])}
    if isinstance(detector, FuzzyDetector):
        detector.update(run.obs(), info)
        return run.time_s, detector.estimates_nm.copy()
    if isinstance(detector, ARDetector):
        detector.update(run.obs(), info)
        return detector.error_times_s.copy(), detector.errors_nm.copy()
    out = np.empty(run.time_s.size)
    q, dq, tau = run.joint_pos, run.joint_vel, run.joint_torque
    for i, t in enumerate(run.time_s):
        detector.update({"joint_pos": q[i], "joint_vel": dq[i], "joint_torque": tau[i]}, {"time_s": float(t)})
        out[i] = detector.residual[detector.joints[0]]
    return run.time_s, out


def _runs(runs: Run | Sequence[Run]) -> tuple[Run, ...]:
    out = (runs,) if isinstance(runs, Run) else tuple(runs)
    if not out or not all(isinstance(r, Run) for r in out):
        raise ValueError(f"expected a Run or a non-empty sequence of Runs, got {runs!r}")
    return out


def train_detectors(
    free: Run | Sequence[Run],
    touched: Run | Sequence[Run],
    settings: EvaluationSettings,
    *,
    log: Callable[[str], None] | None = None,
) -> TrainedDetectors:
    """The paper's training: the fuzzy system on all runs, the AR model on the (first) contact-free one,
    each threshold the largest error on the contact-free runs (the observers': their residual's).

    With several contact-free runs (``free`` a sequence) every method's threshold is its largest error
    over all of them, the AR model's included (it is fitted on the first only).
    """
    say = log or (lambda _m: None)
    frees, toucheds = _runs(free), _runs(touched)
    times: dict[str, float] = {}
    factor = 1.0
    if settings.threshold_rule == "extreme_value":
        factor = extreme_value_factor(
            sum(r.time_s.size for r in frees), sample_rate_hz=frees[0].sample_rate_hz, operation_h=settings.operation_h
        )
    paper: dict[str, float] = {}
    learned: dict[str, Any] = {}
    ratio = ROBOTS["iiwa"].gear_ratio  # the datasheet's gear ratio (the bed's robot), never a drawn phase
    with threadpool_limits(1):
        both = [np.concatenate(parts) for parts in zip(*(_fuzzy_inputs(r) for r in frees + toucheds), strict=True)]
        mask = np.concatenate([np.full(r.time_s.size, i < len(frees)) for i, r in enumerate(frees + toucheds)])
        q_all = np.concatenate([r.joint_pos[:, 0] for r in frees + toucheds])
        for name in ("fuzzy", "fuzzy_mesh"):
            if name == "fuzzy_mesh" and not settings.mesh_regressors:
                continue
            t0 = time.perf_counter()
            mesh = {}
            if name == "fuzzy_mesh":
                mesh = {
                    "joint_position_rad": q_all,
                    "mesh_ratio": ratio,
                    "mesh_harmonics": settings.mesh_harmonics,
                    "mesh_speed_order": settings.fuzzy_mesh_speed_order,
                    "series_starts": np.cumsum([0] + [r.time_s.size for r in frees + toucheds])[:-1],
                }
            fuzzy = FuzzyDetector.train(
                *both,
                contact_free=mask,
                joint=0,
                sample_rate_hz=frees[0].sample_rate_hz,
                model=TakagiSugeno(epochs=settings.fuzzy_epochs),
                epoch_selection=settings.fuzzy_epoch_selection,
                **mesh,
            )
            paper[name] = fuzzy.threshold_nm
            fuzzy.threshold_nm = factor * fuzzy.threshold_nm
            times[name] = time.perf_counter() - t0
            learned[name] = fuzzy
            say(f"{name}: threshold {fuzzy.threshold_nm:.3f} Nm ({times[name]:.1f} s)")
        na, pa = (None, None) if settings.ar_order is None else settings.ar_order
        for name in ("time_series", "time_series_mesh"):
            if name == "time_series_mesh" and not settings.mesh_regressors:
                continue
            t0 = time.perf_counter()
            mesh = {}
            if name == "time_series_mesh":
                mesh = {
                    "mesh_ratio": ratio,
                    "mesh_harmonics": settings.mesh_harmonics,
                    "mesh_lags": settings.mesh_lags,
                    "mesh_speed_order": settings.mesh_speed_order,
                }
            ar = ARDetector.train(
                frees[0].joint_pos[:, 0],
                frees[0].joint_torque[:, 0],
                joint=0,
                sample_rate_hz=frees[0].sample_rate_hz,
                na=na,
                pa=pa,
                criterion=settings.ar_criterion,
                every_sample=settings.ar_every_sample,
                **mesh,
            )
            for run in frees[1:]:
                ar.threshold_nm = max(ar.threshold_nm, float(np.abs(series(ar, run)[1]).max()))
            paper[name] = ar.threshold_nm
            ar.threshold_nm = factor * ar.threshold_nm
            times[name] = time.perf_counter() - t0
            learned[name] = ar
            say(f"{name}: AR({ar.model.na}){ar.model.pa}, threshold {ar.threshold_nm:.3f} Nm")
    observers, gains = {}, {}
    for name, error in (("model_based", settings.model_error), ("model_based_exact", None)):
        t0 = time.perf_counter()
        if settings.observer_gain_per_s is None:
            observers[name], gains[name] = choose_observer_gain(frees, toucheds, error, threshold_factor=factor)
        else:
            observers[name] = _trained_observer(settings.observer_gain_per_s, frees, error, factor)
            gains[name] = {"gain_per_s": settings.observer_gain_per_s, "chosen_by": "fixed"}
        paper[name] = _threshold(observers[name]) / factor
        times[name] = time.perf_counter() - t0
        say(f"{name}: K_O {observers[name].gain_per_s:g} /s, threshold {observers[name].threshold_nm[0]:.3f} Nm")
    return TrainedDetectors(
        **learned,
        train_s=times,
        observer_gains=gains,
        paper_thresholds_nm=paper,
        threshold_factor=factor,
        **observers,
    )


def _trained_observer(
    gain: float, free: Run | Sequence[Run], model_error: ModelMismatch | None, threshold_factor: float = 1.0
) -> MomentumObserver:
    """The observer at ``gain``, its threshold its largest ``|r|`` on the contact-free training run(s) (times
    ``threshold_factor``)."""
    probe = _observer(gain, 1e6, model_error)
    largest = max(float(np.abs(series(probe, run)[1]).max()) for run in _runs(free))
    return _observer(gain, threshold_factor * largest, model_error)


def choose_observer_gain(
    free: Run | Sequence[Run],
    touched: Run | Sequence[Run],
    model_error: ModelMismatch | None,
    gains: Sequence[float] = OBSERVER_GAINS_PER_S,
    *,
    threshold_factor: float = 1.0,
) -> tuple[MomentumObserver, dict[str, Any]]:
    """The observer's gain ``K_O`` chosen on the training runs alone, and the table it was chosen from.

    A higher ``K_O`` follows a contact faster (the residual is the external torque through
    ``K_O / (s + K_O)``) but passes more of the velocity sensor's noise (``r`` holds ``K_O M dq``),
    and so needs a higher threshold. For each gain the threshold is the largest ``|r|`` on the
    contact-free training run (the paper's rule; times ``threshold_factor``, the evaluation's
    ``threshold_rule``), and the gain kept is the one that detects the
    most of the touched training run's touches within :data:`DETECTION_WINDOW_S`, then the one of
    the smallest median detection time (ties: the smaller gain). The test runs play no part. With
    several runs (sequences), the threshold is the largest ``|r|`` over the contact-free ones and the
    touches are those of every touched one.

    Returns:
        The observer with its threshold, and ``{"gain_per_s", "chosen_by", "candidates": [{gain,
        threshold_nm, detected, touches, median_detection_ms}, ...]}``.
    """
    toucheds = _runs(touched)
    rows, best, best_key = [], None, None
    for gain in gains:
        det = _trained_observer(float(gain), free, model_error, threshold_factor)
        thr = _threshold(det)
        dts_list = []
        for run in toucheds:
            t, v = series(det, run)
            dts_list += [detection_time_s(t, v, thr, float(o)) for o in run.onsets_s]
        dts = np.array(dts_list)
        hit = np.isfinite(dts)
        median = float(np.median(dts[hit])) if hit.any() else math.inf
        rows.append(
            {
                "gain_per_s": float(gain),
                "threshold_nm": thr,
                "detected": int(hit.sum()),
                "touches": int(dts.size),
                "median_detection_ms": None if math.isinf(median) else round(1000.0 * median, 1),
            }
        )
        key = (-int(hit.sum()), round(median, 6))
        if best_key is None or key < best_key:
            best, best_key = det, key
    assert best is not None
    return best, {"gain_per_s": best.gain_per_s, "chosen_by": "training touches", "candidates": rows}


def _fuzzy_inputs(run: Run) -> tuple[NDArray[np.float64], ...]:
    """The fuzzy system's inputs and target on joint 1: ``q_cmd - q``, ``dq_cmd``, ``tau``, ``tau_ext``."""
    return (
        run.joint_pos_cmd[:, 0] - run.joint_pos[:, 0],
        run.joint_vel_cmd[:, 0],
        run.joint_torque[:, 0],
        run.tau_ext_nm,
    )


def _threshold(detector: Any) -> float:
    thr = detector.threshold_nm
    return float(thr[detector.joints[0]]) if isinstance(detector, MomentumObserver) else float(thr)


def detection_time_s(
    times: NDArray[np.float64], values: NDArray[np.float64], threshold: float, onset_s: float
) -> float:
    """The time from ``onset_s`` to the first sample at or after it with ``|value| >= threshold``, s
    (inf: none within :data:`DETECTION_WINDOW_S`)."""
    after = (times >= onset_s - 1e-9) & (times <= onset_s + DETECTION_WINDOW_S)
    hit = np.flatnonzero(after & (np.abs(values) >= threshold))
    return float(times[hit[0]] - onset_s) if hit.size else math.inf


def false_alarms(values: NDArray[np.float64], threshold: float, keep: NDArray[np.bool_] | None = None) -> int:
    """How many runs of ``|value| >= threshold`` start (optionally only where ``keep``)."""
    above = np.abs(values) >= threshold
    if keep is not None:
        above &= keep
    return int(np.count_nonzero(above & ~np.concatenate([[False], above[:-1]])))


@dataclass
class Scores:
    """What :func:`score` measured (JSON-simple via :meth:`as_dict`)."""

    table: dict[str, Any]
    false_alarms_per_min: dict[str, Any]
    peak_false_torque_accel_nm: dict[str, float]
    traces: dict[str, Any]
    model_error_part_accel_nm: float | None = None
    paper_rule: dict[str, Any] | None = None


def detection_times_ms(
    detectors: TrainedDetectors, collision_runs: Sequence[Run]
) -> dict[str, dict[str, float | None]]:
    """Each method's detection time of each run's first collision, ms (None: missed), keyed by the run's speed."""
    out: dict[str, dict[str, float | None]] = {}
    for method in detectors.methods:
        det = detectors.get(method)
        thr = _threshold(det)
        out[method] = {}
        for run in collision_runs:
            t, v = series(det, run)
            onsets = run.onsets_s
            dt = detection_time_s(t, v, thr, float(onsets[0])) if onsets.size else math.inf
            out[method][run.name.rsplit("_", 1)[-1]] = None if math.isinf(dt) else round(1000.0 * dt, 1)
    return out


def score(detectors: TrainedDetectors, collision_runs: Sequence[Run], free_runs: Sequence[Run]) -> Scores:
    """Tab. 1 (thresholds, detection times), false alarms per minute and the false torque during acceleration."""
    table: dict[str, Any] = {}
    alarms: dict[str, Any] = {}
    accel_peak: dict[str, float] = {}
    traces: dict[str, Any] = {}
    for method in detectors.methods:
        det = detectors.get(method)
        thr = _threshold(det)
        entry: dict[str, Any] = {
            "threshold_nm": thr,
            "detection_time_ms": {},
            "detected": {},
            "force_sensor_at_threshold_ms": {},
            "lag_ms": {},
            "joint_torque_moved_by_threshold_ms": {},
        }
        for run in collision_runs:
            key = run.name.removeprefix("eval_")
            t, v = series(det, run)
            traces[f"{method}/{run.name}"] = (t, v)
            onsets = run.onsets_s
            dt = detection_time_s(t, v, thr, float(onsets[0])) if onsets.size else math.inf
            entry["detection_time_ms"][key] = None if math.isinf(dt) else round(1000.0 * dt, 1)
            entry["detected"][key] = not math.isinf(dt)
            # The part of the detection time that no detector of this threshold can remove: the force
            # sensor's own torque reaching the threshold. What is left is the detector's lag.
            floor = detection_time_s(run.time_s, run.tau_ext_nm, thr, float(onsets[0])) if onsets.size else math.inf
            entry["force_sensor_at_threshold_ms"][key] = None if math.isinf(floor) else round(1000.0 * floor, 1)
            entry["lag_ms"][key] = None if math.isinf(dt) or math.isinf(floor) else round(1000.0 * (dt - floor), 1)
            # When joint 1's torque sensor itself had moved by the threshold from its level before the
            # onset: the torque-only AR model and the fuzzy system see the contact through this signal.
            moved = _torque_moved_s(run, thr) if onsets.size else math.inf
            entry["joint_torque_moved_by_threshold_ms"][key] = None if math.isinf(moved) else round(1000.0 * moved, 1)
            before = t < (onsets[0] if onsets.size else math.inf) - 1e-9
            entry.setdefault("false_alarms_before_collision", {})[key] = false_alarms(v, thr, before)
        table[method] = entry
        count, minutes, peak = 0, 0.0, 0.0
        per_speed = {}
        for run in free_runs:
            t, v = series(det, run)
            traces[f"{method}/{run.name}"] = (t, v)
            n = false_alarms(v, thr)
            per_speed[run.name.removeprefix("free_")] = n / (run.duration_s / 60.0)
            count += n
            minutes += run.duration_s / 60.0
            accel = np.interp(t, run.time_s, np.abs(run.accel_radps2)) > 0.0
            if accel.any():
                peak = max(peak, float(np.abs(v[accel]).max()))
        alarms[method] = {"all": count / minutes, "per_speed": per_speed, "minutes": minutes}
        accel_peak[method] = peak
    exact = table["model_based_exact"]
    gain = detectors.model_based_exact.gain_per_s
    exact["filter_on_ramp_ms"] = {}  # the exact observer's noise-free time on a ramp of the push's first 20 ms
    for run in collision_runs:
        rise = _rise_rate(run)
        delay = first_order_ramp_delay_s(exact["threshold_nm"], gain, rise) if rise else None
        exact["filter_on_ramp_ms"][run.name.removeprefix("eval_")] = None if delay is None else round(1000 * delay, 1)
    return Scores(
        table=table,
        false_alarms_per_min=alarms,
        peak_false_torque_accel_nm=accel_peak,
        traces=traces,
        model_error_part_accel_nm=_model_error_part(detectors, free_runs, traces),
        paper_rule=_paper_rule(detectors, collision_runs, free_runs, traces),
    )


def _model_error_part(detectors: TrainedDetectors, free_runs: Sequence[Run], traces: dict[str, Any]) -> float | None:
    """The largest false torque in the acceleration phases that the model error itself makes, Nm: the inexact
    observer's residual less the exact model's at the same ``K_O`` on the same samples (both observers filter
    the same measurements, so the difference is ``K_O / (s + K_O)`` of the model's errors alone, no noise)."""
    if not free_runs:
        return None
    exact = _observer(detectors.model_based.gain_per_s, 1e6, None)
    peak = 0.0
    for run in free_runs:
        t, r_exact = series(exact, run)
        r_error = traces[f"model_based/{run.name}"][1]
        accel = np.interp(t, run.time_s, np.abs(run.accel_radps2)) > 0.0
        if accel.any():
            peak = max(peak, float(np.abs(r_error - r_exact)[accel].max()))
    return peak


def _paper_rule(
    detectors: TrainedDetectors, collision_runs: Sequence[Run], free_runs: Sequence[Run], traces: dict[str, Any]
) -> dict[str, Any] | None:
    """With a threshold rule other than the paper's: each method's threshold by the paper's rule (its largest
    contact-free training error), with its detection times (ms) and false alarms per minute on the same runs."""
    if detectors.threshold_factor == 1.0:
        return None
    out: dict[str, Any] = {}
    for method in detectors.methods:
        thr = detectors.paper_thresholds_nm[method]
        times, count, minutes = {}, 0, 0.0
        for run in collision_runs:
            t, v = traces[f"{method}/{run.name}"]
            dt = detection_time_s(t, v, thr, float(run.onsets_s[0])) if run.onsets_s.size else math.inf
            times[run.name.removeprefix("eval_")] = None if math.isinf(dt) else round(1000.0 * dt, 1)
        for run in free_runs:
            count += false_alarms(traces[f"{method}/{run.name}"][1], thr)
            minutes += run.duration_s / 60.0
        out[method] = {
            "threshold_nm": thr,
            "detection_time_ms": times,
            "false_alarms_per_min": count / minutes if minutes else None,
        }
    return out


def torque_windows(
    settings: EvaluationSettings, *, log: Callable[[str], None] | None = None
) -> tuple[NDArray[np.float64], NDArray[np.str_], NDArray[np.str_]]:
    """Windows of the Panda's link-side joint torques around ImpactProtocol-v0 impacts.

    Each material of :data:`MATERIAL_CLASSES` is struck ``windows_per_material`` times (drawn
    location C2/C3, direction 30-90 deg and speed 0.05-0.45 m/s, a specimen per episode) under
    :class:`envs.ProtocolController`; the window runs from ``window_before_s`` before the onset to
    ``window_after_s`` after it (1 kHz samples, all 7 joints).

    Returns:
        ``(X (n, samples, 7), classes (n,), materials (n,))``.
    """
    say = log or (lambda _m: None)
    rng = np.random.default_rng(settings.seed + 7919)
    xs, classes, materials = [], [], []
    before_n = round(settings.window_before_s * 1000.0)
    after_n = round(settings.window_after_s * 1000.0)
    for material, cls in MATERIAL_CLASSES.items():
        env = gym.make("ImpactGym/ImpactProtocol-v0", material=material, structure=settings.structure)
        try:
            got = 0
            for _ in range(3 * settings.windows_per_material):
                if got >= settings.windows_per_material:
                    break
                options = {
                    "location": str(rng.choice(["C2", "C3"])),
                    "direction_deg": float(rng.uniform(30.0, 90.0)),
                    "speed_mps": float(rng.uniform(0.05, 0.45)),
                    "seed": int(rng.integers(2**31)),
                }
                obs, info = env.reset(options=options)
                controller = envs.ProtocolController(env)
                torques, times = [], []
                onset_i, done = None, False
                while not done:
                    obs, _, term, trunc, info = env.step(controller.act(obs, info))
                    torques.append(obs["joint_torque"])
                    times.append(info["time_s"])
                    if onset_i is None and math.isfinite(info["onset_time_s"]):
                        onset_i = int(np.searchsorted(np.asarray(times), info["onset_time_s"] - 1e-9))
                    done = term or trunc or (onset_i is not None and len(torques) >= onset_i + after_n)
                if onset_i is None or onset_i < before_n or len(torques) < onset_i + after_n:
                    continue
                xs.append(np.asarray(torques[onset_i - before_n : onset_i + after_n], dtype=np.float64))
                classes.append(cls)
                materials.append(material)
                got += 1
            say(f"windows: {material} {got}")
        finally:
            env.close()
    return np.stack(xs), np.asarray(classes), np.asarray(materials)


def window_accuracy(x: NDArray[np.float64], y: NDArray[np.str_], *, folds: int, seed: int) -> dict[str, Any]:
    """The torque-window classifier's stratified ``folds``-fold cross-validated accuracy."""
    from sklearn.model_selection import StratifiedKFold, cross_val_score

    with threadpool_limits(1):
        cv = StratifiedKFold(n_splits=folds, shuffle=True, random_state=seed)
        scores = cross_val_score(TorqueWindowClassifier(random_state=seed), x, y, cv=cv)
    labels, counts = np.unique(y, return_counts=True)
    return {
        "accuracy": float(scores.mean()),
        "fold_accuracies": [float(s) for s in scores],
        "folds": folds,
        "windows": len(y),
        "per_class": {str(c): int(n) for c, n in zip(labels, counts, strict=True)},
        "window_samples": int(x.shape[1]),
    }


def evaluate(settings: EvaluationSettings, *, log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Record, train and score everything (module docstring); the JSON-simple result and the runs for plots."""
    say = log or (lambda _m: None)
    wall: dict[str, float] = {}
    t0 = time.perf_counter()
    seed = settings.seed
    bed = {"touch": settings.touch, "feedforward": settings.feedforward, "structure": settings.structure}
    frees, toucheds = [], []
    for k in range(settings.training_pairs):
        suffix = "" if k == 0 else f"_{k + 1}"
        frees.append(
            record_run(
                f"train_free{suffix}",
                motion="sine",
                collisions=False,
                seed=seed + 2 * k,
                episode_s=settings.train_s,
                **bed,
            )
        )
        toucheds.append(
            record_run(
                f"train_touched{suffix}",
                motion="sine",
                collisions=True,
                seed=seed + 2 * k + 1,
                episode_s=settings.train_s,
                **bed,
            )
        )
    free, touched = frees[0], toucheds[0]
    collision_runs, free_runs = [], []
    for i, v in enumerate(settings.speeds_radps):
        collision_runs.append(
            record_run(f"eval_{v:.1f}", motion="constant", collisions=True, seed=seed + 10 + i, speed_radps=v, **bed)
        )
        free_runs.append(
            record_run(
                f"free_{v:.1f}",
                motion="constant",
                collisions=False,
                seed=seed + 20 + i,
                speed_radps=v,
                episode_s=settings.free_eval_s,
                **bed,
            )
        )
    other = "impact" if settings.touch == "push" else "push"
    other_runs = []
    if settings.impact_collisions:
        for i, v in enumerate(settings.speeds_radps):
            other_runs.append(
                record_run(
                    f"{other}_{v:.1f}",
                    motion="constant",
                    collisions=True,
                    seed=seed + 30 + i,
                    speed_radps=v,
                    touch=other,
                    feedforward=settings.feedforward,
                    structure=settings.structure,
                )
            )
    wall["simulation"] = time.perf_counter() - t0
    say(f"simulated {wall['simulation']:.0f} s")
    t0 = time.perf_counter()
    detectors = train_detectors(frees, toucheds, settings, log=say)
    wall["training"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    scores = score(detectors, collision_runs, free_runs)
    other_times = detection_times_ms(detectors, other_runs) if other_runs else {}
    wall["scoring"] = time.perf_counter() - t0
    windows: dict[str, Any] = {"skipped": True}
    if settings.windows_per_material > 0:
        t0 = time.perf_counter()
        x, y, _ = torque_windows(settings, log=say)
        wall["windows_simulation"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        windows = window_accuracy(
            x, y, folds=min(settings.folds, int(np.unique(y, return_counts=True)[1].min())), seed=seed
        )
        wall["windows_cv"] = time.perf_counter() - t0
    ar = detectors.time_series
    me = settings.model_error
    result = {
        "table": scores.table,
        "paper_table": PAPER_TABLE,
        "false_alarms_per_min": scores.false_alarms_per_min,
        "peak_false_torque_accel_nm": {
            "model_based": scores.peak_false_torque_accel_nm["model_based"],
            "model_based_exact": scores.peak_false_torque_accel_nm["model_based_exact"],
            "fuzzy": scores.peak_false_torque_accel_nm["fuzzy"],
            "time_series": scores.peak_false_torque_accel_nm["time_series"],
        }
        | {m: scores.peak_false_torque_accel_nm[m] for m in detectors.methods if m in MESH_METHODS},
        "model_error_pct": {"mass": me.mass_pct, "inertia": me.inertia_pct, "friction": me.friction_pct},
        "model_error_part_accel_nm": scores.model_error_part_accel_nm,
        "threshold_rule": {
            "rule": settings.threshold_rule,
            "factor": detectors.threshold_factor,
            "operation_h": settings.operation_h if settings.threshold_rule == "extreme_value" else None,
        },
        "paper_rule": scores.paper_rule,
        "ar_order": _ar_order(ar, settings),
        **(
            {"ar_order_mesh": _ar_order(detectors.time_series_mesh, settings)}
            if detectors.time_series_mesh is not None
            else {}
        ),
        "bed": {
            "touch": settings.touch,
            "feedforward": settings.feedforward,
            "ar_criterion": settings.ar_criterion,
            "ar_every_sample": settings.ar_every_sample,
            "structure": asdict(settings.structure),
            **(
                {
                    "mesh_regressors": {
                        "gear_ratio": ROBOTS["iiwa"].gear_ratio,
                        "harmonics": list(settings.mesh_harmonics),
                        "ar_lags": settings.mesh_lags,
                        "ar_speed_order": settings.mesh_speed_order,
                        "fuzzy_speed_order": settings.fuzzy_mesh_speed_order,
                    }
                }
                if settings.mesh_regressors
                else {}
            ),
        },
        f"{other}_detection_time_ms": other_times,
        f"{other}_collisions": {
            run.name: {
                "onset_s": float(run.onsets_s[0]) if run.onsets_s.size else None,
                "peak_tau_ext_nm": float(np.abs(run.tau_ext_nm).max()),
            }
            for run in other_runs
        },
        "collisions": {
            run.name: {
                "onset_s": float(run.onsets_s[0]) if run.onsets_s.size else None,
                "peak_tau_ext_nm": float(np.abs(run.tau_ext_nm).max()),
                "rise_nm_per_s": _rise_rate(run),
            }
            for run in collision_runs
        },
        "observer_gains": detectors.observer_gains,
        "fuzzy_training": _fuzzy_training(detectors.fuzzy, settings),
        "training_samples": int(sum(r.time_s.size for r in frees + toucheds)),
        "training_pairs": settings.training_pairs,
        "free_eval_minutes": float(sum(r.duration_s for r in free_runs) / 60.0),
        "torque_window_classifier": windows,
        "imu_classifier_reference": IMU_CLASSIFIER_REFERENCE,
        "wall_time_s": wall | {"training_per_method": detectors.train_s},
    }
    result["_runs"] = {"free": free, "touched": touched, "collision": collision_runs, "free_eval": free_runs}
    result["_detectors"] = detectors
    result["_traces"] = scores.traces
    return result


def _fuzzy_training(fuzzy: FuzzyDetector, settings: EvaluationSettings) -> dict[str, Any]:
    """The fuzzy system's kept epoch, and (with "detection") the least-loss epoch beside it."""
    model = fuzzy.model
    out: dict[str, Any] = {
        "epoch_selection": settings.fuzzy_epoch_selection,
        "epochs_run": len(model.loss_history_) - 1,
        "epoch": fuzzy.epoch,
        "loss_nm2": float(model.loss_history_[fuzzy.epoch]) if fuzzy.epoch is not None else None,
    }
    table = fuzzy.epoch_table
    if table:
        least = min(table, key=lambda r: r["loss"])
        kept = table[fuzzy.epoch]
        for name, row in (("kept", kept), ("least_loss", least)):
            out[name] = {
                "epoch": row["epoch"],
                "loss_nm2": row["loss"],
                "threshold_nm": row["threshold_nm"],
                "training_touches_detected": row["detected"],
                "training_touches": row["touches"],
                "median_training_delay_ms": None if math.isinf(row["median_delay_ms"]) else row["median_delay_ms"],
            }
    return out


def _torque_moved_s(run: Run, threshold: float, before_s: float = 0.02) -> float:
    """From the onset to the first sample at which joint 1's measured torque is ``threshold`` away from its
    mean over the ``before_s`` before the onset, s (inf: not within :data:`DETECTION_WINDOW_S`)."""
    on = float(run.onsets_s[0])
    tau = run.joint_torque[:, 0]
    level = float(tau[(run.time_s >= on - before_s - 1e-9) & (run.time_s < on - 1e-9)].mean())
    return detection_time_s(run.time_s, tau - level, threshold, on)


def _rise_rate(run: Run, span_s: float = 0.02) -> float | None:
    """How fast the force sensor's torque rises over its first ``span_s`` after the onset, Nm/s (None: no touch)."""
    if not run.onsets_s.size:
        return None
    on = float(run.onsets_s[0])
    i = np.searchsorted(run.time_s, [on - 1e-9, on + span_s - 1e-9])
    return float(abs(run.tau_ext_nm[i[1]] - run.tau_ext_nm[i[0]]) / (run.time_s[i[1]] - run.time_s[i[0]]))


def _ar_order(ar: ARDetector, settings: EvaluationSettings) -> dict[str, Any]:
    """The AR model's orders, and (when searched) the BIC's own choice beside the criterion's."""
    out: dict[str, Any] = {
        "na": ar.model.na,
        "pa": ar.model.pa,
        "sigma_nm": ar.model.sigma_nm,
        "criterion": "fixed" if settings.ar_order is not None else settings.ar_criterion,
    }
    sel = ar.selection
    if sel is not None:
        i, j = np.unravel_index(int(np.argmin(sel.bic)), sel.bic.shape)
        out["bic_choice"] = {"na": sel.na_values[i], "pa": sel.pa_values[j]}
        if sel.held_out_rss is not None:
            out["held_out_rss_nm2"] = {
                "chosen": float(sel.held_out_rss.min()),
                "bic_choice": float(sel.held_out_rss[i, j]),
            }
    return out


def save_plots(result: dict[str, Any], out_dir: str) -> list[str]:
    """Figs. 7-9 of the paper from :func:`evaluate`'s result, as PNG files in ``out_dir``; their paths."""
    import matplotlib

    matplotlib.use("Agg")
    from pathlib import Path

    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs, det, traces = result["_runs"], result["_detectors"], result["_traces"]
    paths = []
    # Fig. 7: the AR model on the training data with contact (actual and predicted external torque).
    touched = runs["touched"]
    t, e = series(det.time_series, touched)
    fig, ax = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    ax[0].plot(touched.time_s, touched.tau_ext_nm, label="actual (force sensor)")
    ax[0].plot(t, e, label="AR prediction error")
    ax[0].set_ylabel("torque [Nm]")
    ax[0].legend(loc="lower right")
    tf, ef = series(det.time_series, runs["free"])
    ax[1].plot(tf, ef, lw=0.6)
    ax[1].axhline(det.time_series.threshold_nm, ls="--", c="k")
    ax[1].axhline(-det.time_series.threshold_nm, ls="--", c="k")
    ax[1].set_ylabel("contact-free error [Nm]")
    ax[1].set_xlabel("time [s]")
    fig.suptitle(
        f"Fig. 7: externally-dependent AR({det.time_series.model.na}){det.time_series.model.pa}, training data"
    )
    paths.append(_save(fig, out / "fig7_ar_training.png"))
    for fig_name, methods in (("fig8_fuzzy_model", ("fuzzy", "model_based")), ("fig9_time_series", ("time_series",))):
        runs_c = runs["collision"]
        fig, axes = plt.subplots(len(runs_c), 1, figsize=(8, 3 * len(runs_c)))
        for ax, run in zip(np.atleast_1d(axes), runs_c, strict=True):
            ax.plot(run.time_s, run.tau_ext_nm, c="k", lw=1.0, label="actual (force sensor)")
            for m in methods:
                tt, vv = traces[f"{m}/{run.name}"]
                line = ax.plot(
                    tt,
                    vv,
                    lw=0.9,
                    label={
                        "fuzzy": "fuzzy estimate",
                        "model_based": "model-based (model error)",
                        "time_series": "AR prediction error",
                    }[m],
                )[0]
                thr = _threshold(det.get(m))
                ax.axhline(thr, ls="--", c=line.get_color(), lw=0.7)
                ax.axhline(-thr, ls="--", c=line.get_color(), lw=0.7)
            ax.set_title(f"speed {run.name.removeprefix('eval_')} rad/s")
            ax.set_ylabel("collision torque [Nm]")
            ax.legend(loc="lower left", fontsize=8)
        np.atleast_1d(axes)[-1].set_xlabel("time [s]")
        paths.append(_save(fig, out / f"{fig_name}.png"))
    paths.append(_onset_plot(runs["collision"], det, traces, out / "fig_onset.png"))
    return paths


ONSET_LABELS = {
    "fuzzy": "fuzzy estimate",
    "time_series": "AR prediction error",
    "model_based": "observer, model error",
    "model_based_exact": "observer, exact model",
}


def _onset_plot(runs_c: Sequence[Run], det: TrainedDetectors, traces: dict[str, Any], path: Any) -> str:
    """Where each detection time goes: each method's ``|signal| / threshold`` from 20 ms before the onset to
    150 ms after it, beside the force sensor's torque over each threshold and joint 1's torque change."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(runs_c), 1, figsize=(8, 3.2 * len(runs_c)), squeeze=False)
    for ax, run in zip(axes[:, 0], runs_c, strict=True):
        if not run.onsets_s.size:
            continue
        on = float(run.onsets_s[0])
        ms = 1000.0 * (run.time_s - on)
        near = (ms >= -20.0) & (ms <= 150.0)
        before = (run.time_s >= on - 0.02 - 1e-9) & (run.time_s < on - 1e-9)
        dtau = np.abs(run.joint_torque[:, 0] - run.joint_torque[before, 0].mean())
        for method in METHODS:
            thr = _threshold(det.get(method))
            t, v = traces[f"{method}/{run.name}"]
            tm = 1000.0 * (t - on)
            keep = (tm >= -20.0) & (tm <= 150.0)
            line = ax.plot(tm[keep], np.abs(v[keep]) / thr, lw=1.0, label=f"{ONSET_LABELS[method]} ({thr:.2f} Nm)")[0]
            ax.plot(ms[near], np.abs(run.tau_ext_nm[near]) / thr, lw=0.7, ls=":", c=line.get_color())
            ax.plot(ms[near], dtau[near] / thr, lw=0.7, ls="--", c=line.get_color())
        ax.axhline(1.0, c="k", lw=0.8)
        ax.set_ylim(0.0, 3.0)
        ax.set_title(
            f"speed {run.name.removeprefix('eval_')} rad/s: solid the detector, dotted the force sensor, "
            "dashed joint 1's torque change, each over its threshold",
            fontsize=8,
        )
        ax.set_ylabel("|signal| / threshold")
        ax.legend(loc="upper left", fontsize=7)
    axes[-1, 0].set_xlabel("time from the force sensor's onset [ms]")
    return _save(fig, path)


def _save(fig: Any, path: Any) -> str:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)

"""The momentum observer against a Pinocchio-integrated arm with a known external torque, and on env data."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pinocchio as pin
import pytest

import envs
from detection import JointFriction, ModelMismatch, MomentumObserver

DT = 1e-3


def _arm_with_external_torque(tau_ext: np.ndarray, onset_s: float, duration_s: float):
    """The Panda model under gravity compensation, with ``tau_ext`` from ``onset_s``.

    Yields the observer's inputs each millisecond (the measured torque is the drive's, not the external one).
    """
    obs = MomentumObserver("panda")
    model, data = obs.model, obs.data
    q = np.array(envs.model.robots.check_robot("panda").seed_q, dtype=float)
    dq = np.zeros(model.nv)
    for k in range(round(duration_s / DT) + 1):
        t = k * DT
        tau = pin.computeGeneralizedGravity(model, data, q)  # held over the millisecond, as a drive does
        ext = tau_ext if t >= onset_s else np.zeros(model.nv)
        yield t, {"joint_pos": q.copy(), "joint_vel": dq.copy(), "joint_torque": tau.copy()}
        for _ in range(10):  # fine integration of the "true" arm
            ddq = pin.aba(model, data, q, dq, tau + ext)
            dq = dq + ddq * DT / 10
            q = pin.integrate(model, q, dq * DT / 10)


def test_the_residual_follows_a_known_external_torque_through_a_first_order_lag():
    tau_ext = np.array([0.0, 6.0, 0.0, -4.0, 0.0, 1.5, 0.0])
    obs = MomentumObserver("panda", gain_per_s=50.0, threshold_nm=2.0)
    before, after, first = [], None, None
    for t, o in _arm_with_external_torque(tau_ext, onset_s=0.2, duration_s=0.4):
        d = obs.update(o, {"time_s": t})
        if t < 0.2:
            before.append(np.abs(obs.residual).max())
            assert d is None
        elif d is not None and first is None:
            first = t
            assert d.label == "collision" and 0.5 < d.confidence <= 1.0
        if abs(t - 0.3) < 1e-9:  # five time constants after the onset
            after = obs.residual.copy()
    assert max(before) < 0.05
    np.testing.assert_allclose(after, tau_ext, atol=0.1)
    # |r| of joint 2 reaches 2 Nm at 1 - exp(-50 t) = 1/3: 8 ms after the onset.
    assert first is not None and 0.2 < first <= 0.2 + 0.012
    # The lag is the filter's: 63 % of the step one time constant (20 ms) after the onset.
    obs.reset()
    for t, o in _arm_with_external_torque(tau_ext, onset_s=0.0, duration_s=0.02):
        obs.update(o, {"time_s": t})
    assert obs.residual[1] == pytest.approx(6.0 * (1.0 - math.exp(-1.0)), rel=0.05)


def test_on_env_data_it_is_quiet_in_free_motion_and_fires_at_the_impact():
    with gym.make("ImpactGym/ImpactProtocol-v0", material="hand", speed_mps=0.2) as env:
        obs, info = env.reset(seed=3)
        ctrl = envs.ProtocolController(env)
        mo = MomentumObserver("panda", threshold_nm=2.0)
        mo.check_env(env)
        assert mo.update(obs, info) is None
        fired, quiet_max = None, 0.0
        while True:
            obs, _, _, truncated, info = env.step(ctrl.act(obs, info))
            d = mo.update(obs, info)
            if math.isinf(info["onset_time_s"]) or math.isnan(info["onset_time_s"]):
                quiet_max = max(quiet_max, float(np.abs(mo.residual).max()))
            elif d is not None and fired is None:
                fired = info["time_s"]
            if truncated or fired is not None:
                break
    assert quiet_max < 1.0  # accelerating and cruising at 0.2 m/s: model, noise and bias only
    assert fired is not None and fired - info["onset_time_s"] < 0.005


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="gain_per_s"):
        MomentumObserver("panda", gain_per_s=0.0)
    with pytest.raises(ValueError, match="threshold_nm"):
        MomentumObserver("panda", threshold_nm=[1.0, -1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="unknown robot 'ur5'"):
        MomentumObserver("ur5")
    mo = MomentumObserver("panda")
    good = {"joint_pos": np.zeros(7), "joint_vel": np.zeros(7), "joint_torque": np.zeros(7)}
    with pytest.raises(ValueError, match=r"joint_vel must have shape \(7,\)"):
        mo.update({**good, "joint_vel": np.zeros(6)}, {"time_s": 0.0})
    with pytest.raises(ValueError, match="joint_torque must be finite"):
        mo.update({**good, "joint_torque": np.full(7, np.nan)}, {"time_s": 0.0})
    mo.update(good, {"time_s": 0.0})
    with pytest.raises(ValueError, match="time_s must increase"):
        mo.update(good, {"time_s": 0.0})


def test_the_momentum_observer_reports_its_level():
    # 3 Nm on joint 2 against a 5 Nm threshold: the level settles at 0.6 with no detection.
    mo = MomentumObserver("panda", threshold_nm=5.0)
    assert mo.level == 0.0
    tau_ext = np.array([0.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    for t, o in _arm_with_external_torque(tau_ext, onset_s=0.0, duration_s=0.2):
        assert mo.update(o, {"time_s": t}) is None
    assert mo.level == pytest.approx(float(np.max(np.abs(mo.residual)) / 5.0))
    assert mo.level == pytest.approx(0.6, abs=0.02)
    mo.reset()
    assert mo.level == 0.0


# Kinematically exact streams: q(t), dq(t), ddq(t) given, the measured torque from the true model's
# inverse dynamics (RNEA), so the only errors are the observer's discretisation and what a test adds.


def _streams(robot: str, q_of_t, dq_of_t, ddq_of_t, times, *, tau_extra=None, noise_nm=0.0, seed=0):
    """Samples of the observer's inputs for a prescribed motion of the true (URDF) arm."""
    model = pin.buildModelFromXML(envs.model.robots.urdf_path(envs.model.robots.check_robot(robot))[0])
    data = model.createData()
    rng = np.random.default_rng(seed)
    for t in times:
        q, dq, ddq = q_of_t(t), dq_of_t(t), ddq_of_t(t)
        tau = pin.rnea(model, data, q, dq, ddq) + (0.0 if tau_extra is None else tau_extra(t, dq))
        tau = tau + noise_nm * rng.standard_normal(model.nv)
        yield t, {"joint_pos": q, "joint_vel": dq, "joint_torque": tau}


def _iiwa_q0() -> np.ndarray:
    return np.array(envs.model.robots.check_robot("iiwa").seed_q, dtype=float)


def test_the_residual_stays_within_the_noise_on_a_contact_free_trajectory():
    # A chirp-like sine on joint 1 and a slower one on joint 4, 2 s at 1 kHz, torque noise 0.1 Nm.
    # White noise of std s at period dt through the observer's first-order lag of bandwidth K has
    # std s * sqrt(K dt / (2 - K dt)); the residual stays within 5 of those.
    q0, e1, e4 = _iiwa_q0(), np.eye(7)[0], np.eye(7)[3]
    w1, w4, a1, a4 = 2 * np.pi * 0.3, 2 * np.pi * 0.2, 1.0, 0.3
    q = lambda t: q0 + a1 * np.sin(w1 * t) * e1 + a4 * np.sin(w4 * t) * e4
    dq = lambda t: a1 * w1 * np.cos(w1 * t) * e1 + a4 * w4 * np.cos(w4 * t) * e4
    ddq = lambda t: -a1 * w1**2 * np.sin(w1 * t) * e1 - a4 * w4**2 * np.sin(w4 * t) * e4
    noise, gain = 0.1, 50.0
    mo = MomentumObserver("iiwa", gain_per_s=gain, threshold_nm=1.0)
    worst, detections = 0.0, 0
    for t, o in _streams("iiwa", q, dq, ddq, np.arange(2001) * DT, noise_nm=noise):
        detections += mo.update(o, {"time_s": t}) is not None
        if t > 0.1:  # after the start-up transient of five time constants
            worst = max(worst, float(np.abs(mo.residual).max()))
    std = noise * math.sqrt(gain * DT / (2.0 - gain * DT))
    assert detections == 0 and 0.5 * std < worst < 5.0 * std  # noise-sized, and not smaller than the noise


@pytest.mark.parametrize("gain", [20.0, 100.0])
def test_the_residual_converges_with_time_constant_one_over_the_gain(gain):
    # The arm held still while pushing against a known step of 3 Nm on joint 2 from 0.05 s: its
    # measured torque is g(q) - tau_ext. r(t) = tau_ext (1 - exp(-K_O (t - t0))); the explicit update
    # of r makes the discrete pole 1 - K_O dt, which the test holds to 1e-9 and the continuous
    # time constant to 6 % (K_O dt / 2 at K_O = 100).
    q0, step, onset = _iiwa_q0(), np.array([0.0, 3.0, 0, 0, 0, 0, 0]), 0.05
    zero = lambda t: np.zeros(7)
    push = lambda t, dq: -step if t >= onset - 1e-12 else np.zeros(7)
    mo = MomentumObserver("iiwa", gain_per_s=gain, threshold_nm=100.0)
    times, r = np.arange(round(0.3 / DT) + 1) * DT, []
    for t, o in _streams("iiwa", lambda t: q0, zero, zero, times, tau_extra=push):
        mo.update(o, {"time_s": t})
        r.append(mo.residual[1])
    r, n = np.array(r), np.round((times - onset) / DT)
    after = n >= 0
    # r_k = (1 - K dt) r_(k-1) + K dt tau_ext; the step enters the onset's trapezoid at half weight.
    a, b = 1.0 - gain * DT, gain * DT
    np.testing.assert_allclose(r[after], 3.0 * (1.0 - a ** n[after] * (1.0 - 0.5 * b)), atol=1e-6)
    assert np.abs(r[~after]).max() < 1e-6
    # time constant from the slope of log(1 - r / tau_ext) over the first three time constants
    window = after & (times - onset < 3.0 / gain)
    slope = np.polyfit(times[window] - onset, np.log(1.0 - r[window] / 3.0), 1)[0]
    assert -1.0 / slope == pytest.approx(1.0 / gain, rel=0.06)


def test_a_model_error_shows_a_false_torque_while_the_joint_accelerates():
    # Joint 1 (vertical axis) accelerates from rest at 2 rad/s^2 for 0.4 s, the others held. Scaling
    # every body's mass and inertia by 1.1 scales M(q) by 1.1 (it is linear in them), and with one
    # joint moving about a vertical axis C dq and g(q) of joint 1 vanish: the residual of joint 1
    # settles at 0.1 M_11 ddq, with the exact model at zero.
    q0, e1, acc = _iiwa_q0(), np.eye(7)[0], 2.0
    q = lambda t: q0 + 0.5 * acc * t**2 * e1
    dq = lambda t: acc * t * e1
    ddq = lambda t: acc * e1
    exact = MomentumObserver("iiwa", joints=[0], threshold_nm=0.2)
    wrong = MomentumObserver(
        "iiwa", joints=[0], threshold_nm=0.2, model_error=ModelMismatch(mass_pct=10, inertia_pct=10)
    )
    fired = {"exact": 0, "wrong": 0}
    for t, o in _streams("iiwa", q, dq, ddq, np.arange(401) * DT):
        fired["exact"] += exact.update(o, {"time_s": t}) is not None
        fired["wrong"] += wrong.update(o, {"time_s": t}) is not None
    m11 = pin.crba(exact.model, exact.data, q0)[0, 0]
    assert wrong.residual[0] == pytest.approx(0.1 * m11 * acc, rel=0.01)
    assert abs(exact.residual[0]) < 1e-6 and fired["exact"] == 0
    assert fired["wrong"] > 0 and 0.1 * m11 * acc > 0.2  # the false torque (0.31 Nm) crosses a 0.2 Nm threshold
    # per-joint percentages: an error on body 7 alone changes M_11 by less than the whole arm's
    tip = MomentumObserver("iiwa", joints=[0], model_error=ModelMismatch(mass_pct=(0, 0, 0, 0, 0, 0, 10)))
    for t, o in _streams("iiwa", q, dq, ddq, np.arange(401) * DT):
        tip.update(o, {"time_s": t})
    assert 0.0 < tip.residual[0] < 0.5 * wrong.residual[0]


def test_a_friction_error_shows_as_a_fraction_of_the_friction_at_constant_velocity():
    friction = JointFriction(coulomb_nm=(0.8,) * 7, viscous_nm_s_per_rad=(0.5,) * 7)
    q0, e1, v = _iiwa_q0(), np.eye(7)[0], 1.0
    true_friction = lambda t, dq: friction(dq)
    runs = {}
    for name, kw in (
        ("none", {}),
        ("exact", {"friction": friction}),
        ("plus_50", {"friction": friction, "model_error": ModelMismatch(friction_pct=50.0)}),
    ):
        mo = MomentumObserver("iiwa", **kw)
        for t, o in _streams(
            "iiwa",
            lambda t: q0 + v * t * e1,
            lambda t: v * e1,
            lambda t: np.zeros(7),
            np.arange(301) * DT,
            tau_extra=true_friction,
        ):
            mo.update(o, {"time_s": t})
        runs[name] = mo.residual[0]
    tau_f = 0.8 * math.tanh(v / 0.01) + 0.5 * v
    # r -> tau_ext_estimate = (scale - 1) tau_f: without a model the whole friction reads as contact
    assert runs["none"] == pytest.approx(-tau_f, rel=1e-3)
    assert abs(runs["exact"]) < 1e-6
    assert runs["plus_50"] == pytest.approx(0.5 * tau_f, rel=1e-3)
    with pytest.raises(ValueError, match=r"friction_pct=10\.0 needs a friction model"):
        MomentumObserver("iiwa", model_error=ModelMismatch(friction_pct=10.0))
    with pytest.raises(ValueError, match=r"mass_pct must be .* above -100.*-120"):
        ModelMismatch(mass_pct=-120.0)
    with pytest.raises(ValueError, match="inertia_pct must have one value or 7"):
        MomentumObserver("iiwa", model_error=ModelMismatch(inertia_pct=(1.0, 2.0)))
    with pytest.raises(ValueError, match="coulomb_nm"):
        JointFriction(coulomb_nm=(-1.0,), viscous_nm_s_per_rad=(0.0,))
    with pytest.raises(ValueError, match="joints must be None or joint indices"):
        MomentumObserver("iiwa", joints=[7])


def test_blocks_of_samples_give_the_same_residual_as_single_samples():
    tau_ext = np.array([0.0, 6.0, 0.0, -4.0, 0.0, 1.5, 0.0])
    steps = list(_arm_with_external_torque(tau_ext, onset_s=0.1, duration_s=0.2))[:200]  # 40 blocks of 5
    single = MomentumObserver("panda", threshold_nm=2.0)
    first_single = None
    for t, o in steps:
        if single.update(o, {"time_s": t}) is not None and first_single is None:
            first_single = t
    block = MomentumObserver("panda", threshold_nm=2.0, sample_rate_hz=1000.0)
    first_block = None
    for i in range(0, len(steps), 5):  # five samples a step, the newest last
        chunk = steps[i : i + 5]
        o = {k: np.stack([c[1][k] for c in chunk]) for k in chunk[0][1]}
        if block.update(o, {"time_s": chunk[-1][0]}) is not None and first_block is None:
            first_block = block.first_exceed_s
    np.testing.assert_allclose(block.residual, single.residual, atol=1e-9)
    assert first_block == pytest.approx(first_single)
    with pytest.raises(ValueError, match=r"joint_pos must have shape \(7,\) for panda"):
        single.update({k: np.zeros((5, 7)) for k in ("joint_pos", "joint_vel", "joint_torque")}, {"time_s": 1.0})


class _RobotEnv(gym.Env):
    """A stub env with a robot name that a reset option may change, and joint streams of its dof."""

    def __init__(self, robot_name: str | None = "panda", dof: int = 7) -> None:
        self.robot_name, self.dof = robot_name, dof
        box = gym.spaces.Box(-10.0, 10.0, (dof,), np.float32)
        self.observation_space = gym.spaces.Dict({k: box for k in ("joint_pos", "joint_vel", "joint_torque")})
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._t = 0.0

    def _obs(self):
        return {k: np.zeros(self.dof, np.float32) for k in ("joint_pos", "joint_vel", "joint_torque")}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if options and "robot" in options and self.robot_name is not None:
            self.robot_name = options["robot"]
        self._t = 0.0
        return self._obs(), {"time_s": 0.0}

    def step(self, action):
        self._t += DT
        return self._obs(), 0.0, False, False, {"time_s": self._t}


def test_the_observer_refuses_another_robots_env_by_name_and_the_wrapper_checks_after_each_reset():
    from detection import DetectionWrapper

    iiwa = MomentumObserver("iiwa")
    with pytest.raises(ValueError, match=r"models the iiwa; this env simulates the 'panda'"):
        iiwa.check_env(_RobotEnv("panda"))  # both have 7 joints: the count alone would accept it
    iiwa.check_env(_RobotEnv("iiwa"))
    iiwa.check_env(_RobotEnv(None, dof=7))  # no name: the joint count decides
    with pytest.raises(ValueError, match="this env has 6"):
        iiwa.check_env(_RobotEnv(None, dof=6))
    with pytest.raises(ValueError, match="simulates the 'panda'"):
        DetectionWrapper(_RobotEnv("panda"), MomentumObserver("iiwa"))
    env = DetectionWrapper(_RobotEnv("panda"), MomentumObserver("panda", threshold_nm=1.0))
    _, info = env.reset(seed=0)
    assert info["detection"] is None
    for _ in range(3):
        *_, info = env.step(np.zeros(1, np.float32))
    with pytest.raises(ValueError, match="simulates the 'iiwa'"):
        env.reset(options={"robot": "iiwa"})


class _ReplayEnv(gym.Env):
    """A stub env with no physics: it replays prepared joint streams of the Panda, one sample a step."""

    robot_name = "panda"

    def __init__(self, steps) -> None:
        self.steps = steps
        box = gym.spaces.Box(-100.0, 100.0, (7,), np.float64)
        self.observation_space = gym.spaces.Dict({k: box for k in ("joint_pos", "joint_vel", "joint_torque")})
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.k = 0
        return self.steps[0][1], {"time_s": self.steps[0][0]}

    def step(self, action):
        self.k += 1
        t, obs = self.steps[self.k]
        return obs, 0.0, False, self.k == len(self.steps) - 1, {"time_s": t}


def test_the_observer_runs_in_the_detection_wrapper_on_a_stub_episode():
    from detection import DetectionWrapper

    tau_ext = np.array([0.0, 6.0, 0.0, -4.0, 0.0, 1.5, 0.0])
    steps = list(_arm_with_external_torque(tau_ext, onset_s=0.1, duration_s=0.15))
    with DetectionWrapper(_ReplayEnv(steps), MomentumObserver("panda", threshold_nm=2.0)) as env:
        for _ in range(2):  # the second episode starts afresh (reset clears the integral)
            _, info = env.reset()
            first = None
            while True:
                *_, truncated, info = env.step(np.zeros(1, np.float32))
                if info["detection"] is not None and first is None:
                    first = info["time_s"]
                if truncated:
                    break
            assert first is not None and 0.1 < first <= 0.112  # 8 ms after the onset, as above

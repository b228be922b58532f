"""The momentum observer against a Pinocchio-integrated arm with a known external torque, on env data,
and the contact gate against stub detectors."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pinocchio as pin
import pytest

import envs
from detection import ContactGate, Detection, MomentumObserver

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


class _Stub:
    """A detector that answers from a script of times, and counts its resets."""

    def __init__(self, label: str, times: set[float]) -> None:
        self.label, self.times, self.resets, self.checked = label, times, 0, None
        self.settings = "stub settings"

    def reset(self) -> None:
        self.resets += 1

    def update(self, obs, info):
        t = round(float(info["time_s"]), 6)
        return Detection(time_s=t, label=self.label, confidence=0.9) if t in self.times else None

    def check_env(self, env) -> None:
        self.checked = env


def test_the_gate_passes_the_classifier_only_near_a_contact():
    classifier = _Stub("wood", {0.05, 0.12, 0.16, 0.40})
    observer = _Stub("collision", {0.02, 0.03})
    gate = ContactGate(classifier, observer, window_s=0.1)
    assert classifier.resets == observer.resets == 1
    out = {}
    for k in range(50):
        t = round(k * 0.01, 6)
        out[t] = gate.update({}, {"time_s": t})
    passed = {t for t, d in out.items() if d is not None}
    assert passed == {0.05, 0.12}  # within 0.1 s of the last contact at 0.03; 0.16 and 0.40 are not
    assert out[0.05].label == "wood" and gate.suppressed == 2 and gate.last_contact_s == pytest.approx(0.03)
    gate.check_env("the env")
    assert classifier.checked == observer.checked == "the env"
    assert gate.settings == "stub settings"  # the classifier's attributes show through
    gate.reset()
    assert gate.suppressed == 0 and math.isinf(gate.last_contact_s) and classifier.resets == 2
    with pytest.raises(ValueError, match="window_s"):
        ContactGate(classifier, observer, window_s=-1.0)


class _Level(_Stub):
    """An observer stub with a scripted ``level`` (max |r| / threshold), as MomentumObserver has."""

    def __init__(self, levels: dict[float, float]) -> None:
        super().__init__("collision", {t for t, v in levels.items() if v > 1.0})
        self.levels, self.level = levels, 0.0

    def update(self, obs, info):
        self.level = self.levels.get(round(float(info["time_s"]), 6), 0.0)
        return super().update(obs, info)


def test_priority_labels_pass_on_a_sub_threshold_contact_and_the_others_do_not():
    # A light tap: the observer's level reaches 0.6 of its threshold at 0.02 s, never 1.
    observer = _Level({0.02: 0.6, 0.03: 0.3})
    for label, passes in (("hand", True), ("plastic", False)):
        gate = ContactGate(_Stub(label, {0.05}), observer, window_s=0.1, priority_labels=("hand",), priority_level=0.5)
        out = [gate.update({}, {"time_s": round(k * 0.01, 6)}) for k in range(10)]
        assert (out[5] is not None) is passes and gate.suppressed == (0 if passes else 1)
        assert gate.last_near_s == pytest.approx(0.02) and math.isinf(gate.last_contact_s)
    low = _Level({0.02: 0.4})  # below the priority level: held back too
    gate = ContactGate(_Stub("hand", {0.05}), low, window_s=0.1, priority_labels=("hand",), priority_level=0.5)
    assert [gate.update({}, {"time_s": round(k * 0.01, 6)}) for k in range(10)][5] is None
    with pytest.raises(ValueError, match=r"priority_level.*1\.5"):
        ContactGate(_Stub("hand", set()), low, priority_labels=("hand",), priority_level=1.5)
    with pytest.raises(ValueError, match="level"):
        ContactGate(_Stub("hand", set()), _Stub("collision", set()), priority_labels=("hand",))
    with pytest.raises(ValueError, match="string"):
        ContactGate(_Stub("hand", set()), low, priority_labels="hand")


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


def test_an_unnamed_contact_is_reported_as_an_unknown_collision_after_unknown_after_s():
    # The observer sees contact from 0.10 s to 0.50 s; the classifier never names it.
    touching = {round(0.10 + k * 0.01, 6) for k in range(41)}
    gate = ContactGate(_Stub("foam", set()), _Stub("collision", touching), window_s=0.05, unknown_after_s=0.2)
    out = {round(k * 0.01, 6): gate.update({}, {"time_s": round(k * 0.01, 6)}) for k in range(80)}
    reported = sorted(t for t, d in out.items() if d is not None)
    assert reported[0] == pytest.approx(0.30) and reported[-1] == pytest.approx(0.55)  # held through window_s
    assert len({id(out[t]) for t in reported}) == 1  # one detection for the contact
    assert out[0.30].label == "collision" and out[0.30].time_s == pytest.approx(0.30)
    assert out[0.30].onset_s == pytest.approx(0.10)  # when the observer first saw the contact
    # a contact the classifier names is not unknown, even once the classifier falls silent
    gate = ContactGate(_Stub("foam", {0.15}), _Stub("collision", touching), window_s=0.05, unknown_after_s=0.2)
    out = [gate.update({}, {"time_s": round(k * 0.01, 6)}) for k in range(80)]
    assert [d.label for d in out if d is not None] == ["foam"]
    # off by default
    gate = ContactGate(_Stub("foam", set()), _Stub("collision", touching), window_s=0.05)
    assert all(gate.update({}, {"time_s": round(k * 0.01, 6)}) is None for k in range(80))
    with pytest.raises(ValueError, match=r"unknown_after_s.*-1\.0"):
        ContactGate(_Stub("foam", set()), _Stub("collision", set()), unknown_after_s=-1.0)


def test_a_fallback_names_the_contacts_the_classifier_cannot():
    touching = {round(0.10 + k * 0.01, 6) for k in range(41)}  # contact from 0.10 s to 0.50 s

    def run(gate):
        return {round(k * 0.01, 6): gate.update({}, {"time_s": round(k * 0.01, 6)}) for k in range(80)}

    def gate(primary, **kw):
        return ContactGate(primary, _Stub("collision", touching), window_s=0.05, unknown_after_s=0.3, **kw)

    # The classifier stays silent; the fallback says "foam" at 0.14 s: reported 0.2 s into the contact.
    fb = _Stub("foam", {0.14})
    g = gate(_Stub("wood", set()), fallback=fb, fallback_after_s=0.2)
    assert fb.resets == 1
    out = run(g)
    reported = sorted(t for t, d in out.items() if d is not None)
    assert reported[0] == pytest.approx(0.30) and len({id(out[t]) for t in reported}) == 1
    d = out[0.30]
    assert (d.label, d.confidence, d.time_s, d.onset_s) == ("foam", 0.9, pytest.approx(0.30), pytest.approx(0.10))
    # A label the fallback is not trusted with: the contact stays unknown ("collision" at 0.3 s after 0.1 s).
    fb = _Stub("upper_arm", {0.14})
    out = run(gate(_Stub("wood", set()), fallback=fb, fallback_labels=("foam",), fallback_after_s=0.2))
    assert out[0.30] is None and out[0.40].label == "collision" and out[0.40].onset_s == pytest.approx(0.10)
    # The classifier names the contact first: the fallback is never heard.
    fb = _Stub("foam", {0.14})
    out = run(gate(_Stub("wood", {0.12}), fallback=fb, fallback_after_s=0.2))
    assert [d.label for d in out.values() if d is not None] == ["wood"]
    # Away from any contact the fallback's detections are dropped.
    fb = _Stub("foam", {0.70})
    out = run(gate(_Stub("wood", set()), fallback=fb, fallback_after_s=0.2))
    assert {d.label for d in out.values() if d is not None} == {"collision"}
    with pytest.raises(ValueError, match="needs unknown_after_s"):
        ContactGate(_Stub("wood", set()), _Stub("collision", set()), fallback=fb)
    with pytest.raises(ValueError, match=r"fallback_after_s.*0\.5"):
        gate(_Stub("wood", set()), fallback=fb, fallback_after_s=0.5)
    with pytest.raises(ValueError, match="string"):
        gate(_Stub("wood", set()), fallback=fb, fallback_labels="foam")

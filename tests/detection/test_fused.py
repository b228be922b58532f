"""The fused classifier and the contact detector on synthetic signals with known onsets."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest
import torch

from detection.contact import ContactDetector, default_detector, fused_classifier
from detection.decision import DecisionSettings
from detection.features import amplitude_spectra
from detection.fused import (
    FusedClassifier,
    FusedModel,
    FusedSettings,
    load_fused_model,
    residual_features,
    save_fused_model,
)
from detection.gravity import GravityCompensation, magnitude
from detection.model import ModelError, SpectrumNet
from envs.contract import CLASSES, COLLISION
from envs.model.robots import check_robot, urdf_path

S = FusedSettings()
Q = np.array(check_robot("panda").seed_q)
GC = GravityCompensation("panda")
METAL, WOOD = CLASSES.index("metal"), CLASSES.index("wood")
R2 = S.spectrum.n_bins + 2  # the input that is joint 2's residual


def sign_model(*, gain: float = 4.0, flat: bool = False) -> FusedModel:
    """A hand-made network: "metal" while joint 2's residual is positive, "wood" while negative,
    "no collision" near zero; every class equal with ``flat``."""
    net = SpectrumNet(S.n_features, len(CLASSES), hidden=2)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.hidden.weight[0, R2], net.hidden.weight[1, R2] = gain, -gain
        net.hidden.bias[:] = -4.0  # softplus(gain |r| - 4): off below 1 Nm
        if not flat:
            net.out.weight[METAL, 0], net.out.weight[WOOD, 1] = 6.0, 6.0
            net.out.bias[0] = 2.0
    return FusedModel(settings=S, classes=CLASSES, net=net, metadata={"dataset": "hand-made"})


def joint_stream(n: int, onset_step: int | None, tau_ext_nm: float, joint: int = 2) -> list[dict]:
    """A resting Panda at its seed pose, an external torque step on one joint from ``onset_step``.

    At rest ``tau + tau_ext = g(q)``: the link-side torque sensor reads ``g - tau_ext``. The IMU reads
    the resting specific force (nothing vibrates), so only the residual tells anything.
    """
    model = pin.buildModelFromXML(urdf_path(check_robot("panda"))[0])
    g = pin.computeGeneralizedGravity(model, model.createData(), Q)
    rest = GC.gravity_reading(Q)
    out = []
    for k in range(n):
        tau = g.copy()
        if onset_step is not None and k >= onset_step:
            tau[joint] -= tau_ext_nm
        out.append(
            {
                "imu_acc": np.tile(rest, (10, 1)),
                "joint_pos": Q.copy(),
                "joint_vel": np.zeros(7),
                "joint_torque": tau,
            }
        )
    return out


def run(det, stream):
    det.reset()
    return [det.update(obs, {"time_s": k * 0.001}) for k, obs in enumerate(stream)]


def test_residual_features_are_the_value_and_its_changes():
    r = np.arange(30.0)[:, None] * np.array([1.0, -2.0])
    f = residual_features(r, np.array([0, 3, 25]), (5, 20))
    np.testing.assert_array_equal(f[:, :2], r[[0, 3, 25]])
    np.testing.assert_array_equal(f[:, 2:4], r[[0, 3, 25]] - r[[0, 0, 20]])
    np.testing.assert_array_equal(f[:, 4:6], r[[0, 3, 25]] - r[[0, 0, 5]])


def test_streaming_inputs_equal_the_recorded_ones():
    rng = np.random.default_rng(0)
    clf = FusedClassifier(sign_model())
    n = 450
    t = np.arange(n * 10) / 1e4
    rest = GC.gravity_reading(Q)
    acc = (
        rest
        + 0.3 * np.sin(2 * np.pi * 180 * t)[:, None] * np.array([1.0, 0.5, -0.2])
        + rng.normal(0, 0.01, (t.size, 3))
    )
    res = np.cumsum(rng.normal(0, 0.1, (n, 7)), axis=0)
    got = []
    for k in range(n):
        if clf.step({"imu_acc": acc[10 * k : 10 * k + 10], "joint_pos": Q}, res[k]):
            got.append(clf.features.copy())
    spec, ends = amplitude_spectra(magnitude(GC.compensate_record(acc, np.tile(Q, (n, 1)), 10)), S.spectrum)
    want = np.concatenate((S.spectrum_inputs(spec), residual_features(res, ends // 10, S.residual_lags_ms)), axis=1)
    assert len(got) == want.shape[0] == n - 409  # the 410th step completes the first window
    np.testing.assert_allclose(np.array(got), want, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize(("tau_ext", "label"), [(6.0, "metal"), (-6.0, "wood")])
def test_the_contact_detector_names_a_contact_from_its_start(tau_ext, label):
    onset = 600
    det = ContactDetector(FusedClassifier(sign_model()), decision=DecisionSettings(lookback_s=0.0))
    out = run(det, joint_stream(800, onset, tau_ext))
    first = next(k for k, d in enumerate(out) if d is not None)
    # the residual follows the step through its 50 /s lag: |r| = 6 (1 - exp(-50 t)) crosses 2 Nm at
    # t = ln(1.5) / 50 = 8.1 ms; the contact starts there
    crossing = onset + int(np.ceil(np.log(1.5) / 50.0 * 1000.0))
    assert all(d is None for d in out[:first])
    assert crossing - 1 <= round(out[first].onset_s * 1000) <= crossing + 1
    assert out[first].label == label
    assert first - crossing < 20  # the evidence wins within a few cycles of the start
    assert all(d is not None and d.label == label for d in out[first:])


def test_a_contact_no_class_wins_is_reported_unknown_and_a_free_stream_never_detects():
    det = ContactDetector(FusedClassifier(sign_model(flat=True)), decision=DecisionSettings(unknown_after_s=0.1))
    out = run(det, joint_stream(800, 600, 6.0))
    first = next(k for k, d in enumerate(out) if d is not None)
    assert out[first].label == COLLISION
    assert first == pytest.approx(round(out[first].onset_s * 1000) + 100, abs=1)
    det2 = ContactDetector(FusedClassifier(sign_model()))
    assert all(d is None for d in run(det2, joint_stream(700, None, 0.0)))


def test_the_model_file_round_trips_and_refuses_other_files(tmp_path):
    path = save_fused_model(sign_model(), tmp_path / "m.pt")
    m = load_fused_model(path)
    assert m.settings == S and m.classes == CLASSES and m.metadata == {"dataset": "hand-made"}
    x = np.random.default_rng(1).normal(size=(4, S.n_features)).astype(np.float32)
    np.testing.assert_allclose(m.predict_proba(x), sign_model().predict_proba(x), atol=1e-7)
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(ModelError, match="not an impactgym fused model"):
        load_fused_model(tmp_path / "other.pt")
    with pytest.raises(ModelError, match="no model file"):
        load_fused_model(tmp_path / "missing.pt")
    clf = fused_classifier(path)
    with pytest.raises(ModelError, match="iiwa"):
        clf.check_env(SimpleNamespace(unwrapped=SimpleNamespace(robot_name="iiwa")))
    with pytest.raises(ModelError, match="32000 Hz"):
        clf.check_env(SimpleNamespace(unwrapped=SimpleNamespace(imu_spec=SimpleNamespace(sample_rate_hz=32e3))))


def test_settings_are_checked():
    with pytest.raises(ValueError, match="residual_lags_ms"):
        FusedSettings(residual_lags_ms=(0,))
    with pytest.raises(ValueError, match="dof=6"):
        FusedSettings(dof=6)
    with pytest.raises(ValueError, match="unknown fused settings"):
        FusedSettings.from_dict({"lags": [1]})
    assert FusedSettings.from_dict(S.to_dict()) == S
    with pytest.raises(ValueError, match="no fused model is shipped for the iiwa"):
        default_detector("iiwa")


def test_default_detector_loads_and_runs_in_the_detection_wrapper():
    import gymnasium as gym

    import envs  # noqa: F401
    from detection import DetectionWrapper
    from envs.agents import ProtocolController

    det = default_detector("panda")
    assert det.classifier.model.metadata["labelling"] == "onset" and "decision" in det.classifier.model.metadata
    assert det.decision == DecisionSettings(**det.classifier.model.metadata["decision"])
    with DetectionWrapper(gym.make("ImpactGym/ImpactProtocol-v0", material="metal", episode_s=0.6), det) as env:
        obs, info = env.reset(seed=3)
        ctl = ProtocolController(env.unwrapped)
        seen = [info["detection"]]
        for _ in range(200):
            obs, _, term, trunc, info = env.step(ctl.act(obs, info))
            seen.append(info["detection"])
            if term or trunc:
                break
    assert all(d is None for d in seen)  # the arm is still approaching: no contact, nothing reported
    assert det.events.count == 0 and det.observer.residual.shape == (7,)
    with gym.make("ImpactGym/ImpactProtocol-v0", robot="iiwa") as env, pytest.raises(ValueError, match="iiwa"):
        DetectionWrapper(env, default_detector("panda"))


def test_default_detector_takes_the_event_start_and_table_saved_with_the_model(tmp_path):
    from detection.events import ContactEventSettings

    m = sign_model()
    meta = {"decision": {"default_margin_nats": 20.0, "margins_nats": {"metal": 5.0}}, "events": {"start_nm": 1.0}}
    path = save_fused_model(FusedModel(settings=S, classes=CLASSES, net=m.net, metadata=meta), tmp_path / "m.pt")
    det = default_detector("panda", model=path)
    assert det.events.settings == ContactEventSettings(start_nm=1.0)
    assert det.decision.margin("metal") == 5.0 and det.decision.margin("wood") == 20.0
    # given settings win over the saved ones; a model without them takes the defaults
    assert (
        default_detector("panda", model=path, events=ContactEventSettings(start_nm=3.0)).events.settings.start_nm == 3.0
    )
    bare = save_fused_model(sign_model(), tmp_path / "bare.pt")
    assert default_detector("panda", model=bare).events.settings == ContactEventSettings()


def test_precision_given_contact_leaves_out_the_no_collision_windows():
    from detection.fused_training import class_precision, class_precision_given_contact

    classes = ("no_collision", "foam", "metal")
    labels = np.array([0, 0, 0, 1, 1, 2, 2])
    # the free windows read as foam (argmax) but the materials among themselves are right, but one metal
    proba = np.array(
        [
            [0.3, 0.6, 0.1],
            [0.3, 0.6, 0.1],
            [0.9, 0.05, 0.05],
            [0.2, 0.7, 0.1],
            [0.5, 0.4, 0.1],
            [0.1, 0.2, 0.7],
            [0.1, 0.5, 0.4],
        ]
    )
    raw = class_precision(np.argmax(proba, axis=1), labels, classes)
    assert raw["foam"] == pytest.approx(1 / 4)  # 2 free windows and a metal read as foam
    given = class_precision_given_contact(proba, labels, classes)
    assert set(given) == {"foam", "metal"}
    assert given["foam"] == pytest.approx(2 / 3) and given["metal"] == 1.0


def test_a_decision_table_reads_from_text_and_names_a_bad_item():
    from detection.decision import decision_from_text

    d = decision_from_text("default=20, metal=5")
    assert d == {"default_margin_nats": 20.0, "margins_nats": {"metal": 5.0}}
    assert DecisionSettings(**d).margin("metal") == 5.0
    for bad in ("metal", "metal=fast", "=3", "wood=nan"):
        with pytest.raises(ValueError, match="LABEL=NATS"):
            decision_from_text(bad)

"""The observer's compiled path against its Pinocchio path (the reference): the model terms on random
states, and the residual, level and detections on recorded env streams of every robot."""

from __future__ import annotations

import functools
import math

import gymnasium as gym
import numpy as np
import pinocchio as pin
import pytest

import envs
from detection import JointFriction, ModelMismatch, MomentumObserver
from detection.observer import default_observer
from detection.observer_kernels import momentum_terms
from envs.model.rigid_body import RigidBodyChain

ROBOTS = ("panda", "iiwa", "xarm6")
KEYS = ("joint_pos", "joint_vel", "joint_torque")


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("mismatch", [None, ModelMismatch(mass_pct=12.0, inertia_pct=-20.0)])
def test_the_compiled_terms_equal_pinocchios_on_random_states(robot, mismatch):
    model = pin.buildModelFromXML(envs.model.robots.urdf_path(envs.model.robots.check_robot(robot))[0])
    if mismatch is not None:
        mismatch.apply(model)
    data, chain = model.createData(), RigidBodyChain(model)
    n = chain.dof
    vel, acc, p, ctdq, g = np.zeros((n, 6)), np.zeros((n, 6)), np.zeros(n), np.zeros(n), np.zeros(n)
    rng = np.random.default_rng(11)
    for _ in range(25):
        q, dq = rng.uniform(-np.pi, np.pi, n), rng.uniform(-3.0, 3.0, n)
        momentum_terms(q, dq, chain.args, vel, acc, p, ctdq, g)
        m = pin.crba(model, data, q)
        m = np.triu(m) + np.triu(m, 1).T
        c = pin.computeCoriolisMatrix(model, data, q, dq)
        for mine, ref in ((p, m @ dq), (ctdq, c.T @ dq), (g, pin.computeGeneralizedGravity(model, data, q))):
            np.testing.assert_allclose(mine, ref, rtol=0.0, atol=1e-9 * np.abs(ref).max())
        # and C^T dq is not C dq (the test would not tell them apart on a state where they agree)
        assert np.abs(c.T @ dq - c @ dq).max() > 1e-3 * np.abs(c @ dq).max()


@functools.cache
def _recording(robot: str) -> tuple[np.ndarray, dict[str, np.ndarray], float]:
    """A protocol episode of ``robot`` under its controller, through the impact: (times, streams, onset)."""
    rows: dict[str, list[np.ndarray]] = {k: [] for k in KEYS}
    times, onset = [], math.inf
    with gym.make("ImpactGym/ImpactProtocol-v0", robot=robot, material="wood", speed_mps=0.25) as env:
        obs, info = env.reset(seed=5)
        ctl = envs.ProtocolController(env.unwrapped)
        for _ in range(4000):
            for k in KEYS:
                rows[k].append(np.array(obs[k], dtype=np.float64))
            times.append(float(info["time_s"]))
            if math.isfinite(onset) and times[-1] > onset + 0.15:
                break
            obs, _, terminated, truncated, info = env.step(ctl.act(obs, info))
            if math.isfinite(float(info.get("onset_time_s", math.inf))):
                onset = float(info["onset_time_s"])
            if terminated or truncated:
                break
    return np.array(times), {k: np.stack(v) for k, v in rows.items()}, onset


def _run(observer: MomentumObserver, times, streams, block: int = 1):
    """Replay the streams (``block`` samples a step); each step's residual, level, first exceed and detection."""
    out = []
    for i in range(0, times.size - block + 1, block):
        obs = {k: (v[i] if block == 1 else v[i : i + block]) for k, v in streams.items()}
        d = observer.update(obs, {"time_s": float(times[i + block - 1])})
        out.append((observer.residual.copy(), observer.level, observer.first_exceed_s, d))
    return out


def _assert_same(compiled, reference):
    r_c = np.array([s[0] for s in compiled])
    r_p = np.array([s[0] for s in reference])
    scale = np.abs(r_p).max()
    assert scale > 0.5  # the episode's impact drives the residual (a test on a quiet residual could not fail)
    np.testing.assert_allclose(r_c, r_p, rtol=0.0, atol=1e-9 * scale)
    # and sample by sample, before the impact too (1e-9 of each sample's largest joint, or of 1 mNm)
    per_sample = 1e-9 * np.maximum(np.abs(r_p).max(axis=1, keepdims=True), 1e-3)
    assert np.all(np.abs(r_c - r_p) <= per_sample)
    np.testing.assert_allclose([s[1] for s in compiled], [s[1] for s in reference], rtol=1e-9, atol=1e-12)
    for (_, level, first_c, d_c), (_, _, first_p, d_p) in zip(compiled, reference, strict=True):
        if abs(level - 1.0) > 1e-6:  # away from the threshold, the same decisions
            assert (d_c is None) == (d_p is None)
            assert first_c == first_p or first_c == pytest.approx(first_p)
            if d_c is not None:
                assert d_c.confidence == pytest.approx(d_p.confidence, rel=1e-9)


@pytest.mark.parametrize("robot", ROBOTS)
def test_the_compiled_residual_equals_the_pinocchio_residual_on_an_env_episode(robot):
    times, streams, onset = _recording(robot)
    assert math.isfinite(onset)
    dof = streams["joint_pos"].shape[1]
    cases = [
        {"threshold_nm": 1.0},
        {"threshold_nm": 1.0, "model_error": ModelMismatch(mass_pct=10.0, inertia_pct=15.0), "joints": (1, 3)},
        {
            "threshold_nm": 1.5,
            "friction": JointFriction(coulomb_nm=(0.3,) * dof, viscous_nm_s_per_rad=(0.2,) * dof),
            "model_error": ModelMismatch(mass_pct=-5.0, friction_pct=20.0),
        },
    ]
    for kw in cases:
        compiled = _run(MomentumObserver(robot, **kw), times, streams)
        reference = _run(MomentumObserver(robot, backend="pinocchio", **kw), times, streams)
        _assert_same(compiled, reference)
    # the default detector's observer (the simulated robot's friction model where it has one)
    default = default_observer(robot)
    assert default.backend == "compiled"
    reference = MomentumObserver(robot, friction=default.friction, backend="pinocchio")
    _assert_same(_run(default, times, streams), _run(reference, times, streams))


def test_blocks_through_the_compiled_kernel_equal_the_pinocchio_path_sample_by_sample():
    times, streams, _ = _recording("panda")
    n = (times.size // 5) * 5
    times, streams = times[:n], {k: v[:n] for k, v in streams.items()}
    compiled = _run(MomentumObserver("panda", sample_rate_hz=1000.0), times, streams, block=5)
    reference = _run(MomentumObserver("panda", backend="pinocchio"), times, streams)
    np.testing.assert_allclose(compiled[-1][0], reference[-1][0], rtol=0.0, atol=1e-9 * np.abs(reference[-1][0]).max())
    np.testing.assert_allclose(
        [s[1] for s in compiled], [max(s[1] for s in reference[i : i + 5]) for i in range(0, n, 5)], rtol=1e-9
    )


def test_the_compiled_path_refuses_what_the_reference_refuses():
    for backend in MomentumObserver.BACKENDS:
        mo = MomentumObserver("panda", backend=backend)
        o = {k: np.zeros(7) for k in KEYS}
        mo.update(o, {"time_s": 1.0})
        with pytest.raises(ValueError, match=r"time_s must increase between updates, got 1.0 then 1.0"):
            mo.update(o, {"time_s": 1.0})
    with pytest.raises(ValueError, match=r"backend must be one of \('compiled', 'pinocchio'\), got 'numba'"):
        MomentumObserver("panda", backend="numba")
    bad = MomentumObserver("panda", friction=lambda dq: np.full_like(dq, np.nan))
    with pytest.raises(ValueError, match="friction model returned torques that are not finite"):
        bad.update({k: np.zeros(7) for k in KEYS}, {"time_s": 0.0})


def test_a_friction_callable_of_one_sample_only_is_called_per_sample():
    seen = []

    def per_sample(dq):
        if np.ndim(dq) != 1:
            raise ValueError("one sample at a time")
        seen.append(dq.copy())
        return 0.1 * dq

    mo = MomentumObserver("panda", friction=per_sample, sample_rate_hz=1000.0)
    ref = MomentumObserver("panda", friction=per_sample, backend="pinocchio")
    rng = np.random.default_rng(2)
    block = {k: rng.uniform(-0.5, 0.5, (4, 7)) for k in KEYS}
    mo.update(block, {"time_s": 0.003})
    for i in range(4):
        ref.update({k: v[i] for k, v in block.items()}, {"time_s": 0.001 * i})
    assert len(seen) == 8
    np.testing.assert_allclose(mo.residual, ref.residual, rtol=0.0, atol=1e-12)

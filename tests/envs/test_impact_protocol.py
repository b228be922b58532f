"""ImpactGym/ImpactProtocol-v0: API contracts, determinism, rest readings, impacts, bad input."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs.world.sensors import G0

ENV_ID = "ImpactGym/ImpactProtocol-v0"


def _run(env: gym.Env, seed: int, options: dict | None = None, steps: int | None = None) -> dict[str, list]:
    """Drive one protocol episode; return per-step obs and info streams."""
    obs, info = env.reset(seed=seed, options=options)
    ctrl = envs.ProtocolController(env)
    out: dict[str, list] = {"obs": [obs], "info": [info]}
    n = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(ctrl.act(obs, info))
        out["obs"].append(obs)
        out["info"].append(info)
        assert isinstance(reward, float) and isinstance(truncated, bool) and terminated is False
        n += 1
        if truncated or (steps is not None and n >= steps):
            return out


def test_import_registers_without_pybullet() -> None:
    import sys

    assert ENV_ID in gym.registry and ENV_ID in envs.ENV_IDS
    assert gym.registry[ENV_ID].entry_point == "envs.tasks.impact_protocol:ImpactProtocolEnv"
    with gym.make("envs:" + ENV_ID) as env:
        assert "imu_acc" in env.observation_space.spaces
    assert "pybullet" in sys.modules  # made now, by the env, not by `import envs` (checked in a subprocess below)


def test_import_envs_alone_loads_no_pybullet() -> None:
    import subprocess
    import sys

    code = "import sys, envs; print('pybullet' in sys.modules, 'numba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False"]


def _warnings_of(fn) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fn()
    return [str(w.message) for w in caught]


@pytest.mark.parametrize("material", ["metal", "hand"])
def test_gymnasium_and_sb3_checkers_pass_without_warnings(material: str) -> None:
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with gym.make(ENV_ID, material=material) as env:
        assert _warnings_of(lambda: check_env(env.unwrapped, skip_render_check=True)) == []
    with gym.make(ENV_ID, material=material, flatten_imu=True) as env:
        assert env.observation_space["imu_acc"].shape == (30,)
        assert _warnings_of(lambda: check_env(env.unwrapped, skip_render_check=True)) == []
        assert _warnings_of(lambda: sb3_check_env(env.unwrapped, warn=True)) == []
    with gym.make(ENV_ID, material=material) as env:
        # SB3 only advises 1-D vectors for the (K, 3) blocks; that is what flatten_imu is for.
        advice = _warnings_of(lambda: sb3_check_env(env.unwrapped, warn=True))
        assert len(advice) == 2 and all("unconventional shape" in a for a in advice)


def test_flattened_imu_is_the_same_data() -> None:
    with gym.make(ENV_ID, material="none") as blocks, gym.make(ENV_ID, material="none", flatten_imu=True) as flat:
        a, _ = blocks.reset(seed=5)
        b, _ = flat.reset(seed=5)
        action = np.array([0.1, 0, -0.1, 0, 0, 0], np.float32)
        for _ in range(5):
            a, *_ = blocks.step(action)
            b, *_ = flat.step(action)
        assert np.array_equal(a["imu_acc"].reshape(-1), b["imu_acc"])


def test_seeded_episodes_are_identical_in_fresh_and_reused_envs() -> None:
    with gym.make(ENV_ID, material="wood", speed_mps=0.2) as env:
        a = _run(env, seed=7, steps=900)
        _run(env, seed=3, options={"material": "foam"}, steps=50)
        b = _run(env, seed=7, steps=900)
    with gym.make(ENV_ID, material="wood", speed_mps=0.2) as fresh:
        c = _run(fresh, seed=7, steps=900)
    for other in (b, c):
        for key in a["obs"][0]:
            assert all(np.array_equal(x[key], y[key]) for x, y in zip(a["obs"], other["obs"], strict=True)), key
        forces_a = np.concatenate([i["contact_force_n"] for i in a["info"]])
        assert np.array_equal(forces_a, np.concatenate([i["contact_force_n"] for i in other["info"]]))
    with gym.make(ENV_ID, material="wood", speed_mps=0.2) as env:
        d = _run(env, seed=8, steps=900)
    assert not np.array_equal(a["obs"][-1]["imu_acc"], d["obs"][-1]["imu_acc"])


@pytest.mark.parametrize("robot", ["panda", "iiwa"])
def test_imu_at_rest_reads_gravity_in_the_sensor_frame(robot: str) -> None:
    with gym.make(ENV_ID, robot=robot, material="none") as env:
        run = _run(env, seed=0, steps=200)
        acc = np.vstack([o["imu_acc"] for o in run["obs"][1:]])  # the static phase lasts 0.3 s
        world = env.unwrapped.world
        expected = np.array([0.0, 0.0, 9.81]) @ world.sensing.imu_rot  # specific force: up, in the sensor frame
    assert np.linalg.norm(acc, axis=1).mean() == pytest.approx(9.81, abs=0.005)
    assert np.allclose(acc.mean(axis=0), expected, atol=0.01)
    assert acc.std(axis=0).max() < 3 * 70e-6 * G0 * math.sqrt(1.11 * 1962) * 1.5  # noise density bound


def test_metal_impact_is_short_hard_and_loses_energy() -> None:
    with gym.make(ENV_ID, material="metal", speed_mps=0.25, specimen_spread=False) as env:
        run = _run(env, seed=1)
        plan = env.unwrapped.plan
    infos = run["info"]
    onset = infos[-1]["onset_time_s"]
    assert math.isfinite(onset)
    # The line starts 80 mm before the surface after a 0.3 s rest.
    assert 0.3 + 0.08 / 0.25 < onset < 0.3 + 0.08 / 0.25 + 0.15
    forces = np.concatenate([i["contact_force_n"] for i in infos])
    first = np.flatnonzero(forces > 0)[0]
    pulse = forces[first : first + 20]
    first_pulse = np.flatnonzero(pulse <= 0.0)[0]  # the tool's mount lets it chatter: count the first hit
    assert pulse.max() > 500.0 and first_pulse < 10  # sub-millisecond, kN-level contact
    normal_speed = np.array([float(o["ee_vel"] @ plan.normal) for o in run["obs"]])
    k = first // 10
    assert normal_speed[k - 2] < 0  # approaching
    assert np.max(normal_speed[k : k + 10]) <= -normal_speed[k - 2] + 1e-3  # rebound no faster than approach
    acc = np.vstack([o["imu_acc"] for o in run["obs"]])
    assert np.abs(acc).max() >= 16 * G0 * 0.99  # the flange IMU clips at +-16 g on metal (docs/physics.md section 4)


@pytest.mark.parametrize("direction", [90.0, 45.0])
def test_friction_of_a_pressed_tool_never_chatters(direction: float) -> None:
    """Velocity-level Coulomb friction: while the tool is pressed on the surface the friction force
    stays within mu N and does not flip its direction from one step to the next (an explicit,
    regularised law flips it every step once the sliding slows down)."""
    with gym.make(ENV_ID, material="wood", speed_mps=0.2, direction_deg=direction, specimen_spread=False) as env:
        env.reset(seed=0)
        world = env.unwrapped.world
        # The recording wraps ContactCoupling.exchange: the separate calls (the fused world_step runs the same
        # exchange inside itself, bit for bit: tests/envs/test_world_fused.py).
        world.fused = False
        applied, limits = [], []
        coupling = world.coupling
        original = coupling.exchange

        def recording(*args):
            limit = world.material.friction * coupling.last_normal_n  # the cap: the latest step's normal force
            ran = original(*args)
            if ran:
                applied.append(coupling.last_friction_n.copy())
                limits.append(limit)
            return ran

        coupling.exchange = recording
        _run(env, seed=0)
    forces = np.array(applied)
    magnitude = np.linalg.norm(forces, axis=1)
    assert np.all(magnitude <= np.array(limits) + 1e-9)
    pressed = np.flatnonzero(magnitude > 1.0)
    assert pressed.size > 200  # a press of hundreds of milliseconds
    pairs = pressed[np.diff(pressed, prepend=-2) == 1]  # consecutive steps that both rub
    cosines = np.einsum("ij,ij->i", forces[pairs], forces[pairs - 1]) / (magnitude[pairs] * magnitude[pairs - 1])
    # The first impact's bounce may reverse the slip once; the explicit law flipped 170-200 times.
    assert np.count_nonzero(cosines < 0.0) <= 2


def test_body_surrogate_reports_iso_figures() -> None:
    with gym.make(ENV_ID, material="hand", speed_mps=0.25) as env:
        run = _run(env, seed=2)
    last = run["info"][-1]
    assert last["iso_limit_n"] == 280.0
    assert 10.0 < last["peak_force_n"] < last["iso_limit_n"]
    with gym.make(ENV_ID, material="foam") as env:
        _, info = env.reset(seed=0)
        assert "iso_limit_n" not in info


def test_no_target_means_no_contact_and_the_same_motion() -> None:
    with gym.make(ENV_ID, material="none") as env:
        run = _run(env, seed=4)
    assert all(not i["in_contact"] for i in run["info"])
    assert math.isinf(run["info"][-1]["onset_time_s"]) and run["info"][-1]["peak_force_n"] == 0.0
    z = np.array([o["ee_pos"][2] for o in run["obs"]])
    start = z[0]
    assert z.min() < start - 0.085  # went through where the surface would be
    assert abs(z[-1] - start) < 2e-3  # and came back
    assert run["info"][-1]["time_s"] == pytest.approx(3.0, abs=2e-3)


def test_reset_options_apply_to_one_episode_only() -> None:
    with gym.make(ENV_ID, material="foam") as env:
        _, info = env.reset(seed=0, options={"material": "metal", "location": "C3", "speed_mps": 0.1})
        assert info["material"] == "metal"
        assert env.unwrapped.plan.surface_point_m[2] == pytest.approx(0.452)
        _, info = env.reset(seed=0)
        assert info["material"] == "foam" and env.unwrapped.plan.surface_point_m[2] == pytest.approx(0.252)
        _, info = env.reset(seed=0, options={"robot": "iiwa"})
        assert env.unwrapped.world.robot.name == "iiwa"


def test_control_period_sets_the_block_size() -> None:
    with gym.make(ENV_ID, material="none", control_dt_s=0.002) as env:
        obs, _ = env.reset(seed=0)
        assert obs["imu_acc"].shape == (20, 3) and env.observation_space["imu_acc"].shape == (20, 3)
        obs, *_ = env.step(env.action_space.sample())
        assert obs["imu_acc"].shape == (20, 3)


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"material": "glass"}, r"unknown material 'glass'; allowed: none, foam, cardboard"),
        ({"robot": "ur5"}, r"unknown robot 'ur5'; allowed: panda, iiwa"),
        ({"location": "C9"}, r"unknown location 'C9'; allowed: C2, C3"),
        ({"speed_mps": 0.9}, r"speed_mps must be a number in \[0.05, 0.45\] m/s, got 0.9"),
        ({"speed_mps": float("nan")}, r"speed_mps must be a number in \[0.05, 0.45\] m/s, got nan"),
        ({"direction_deg": 10}, r"direction_deg must be a number in \[30.0, 90.0\] deg, got 10"),
        ({"control_dt_s": 0.0015}, r"control_dt_s must be a whole number of milliseconds.*0.0015"),
        ({"render_mode": "ascii"}, r"unknown render_mode 'ascii'"),
    ],
)
@pytest.mark.filterwarnings("ignore:.*render_mode.*:UserWarning")  # gym.make's own note on 'ascii'
def test_bad_kwargs_name_the_value_and_the_allowed_ones(kwargs: dict, pattern: str) -> None:
    with pytest.raises(ValueError, match=pattern):
        gym.make(ENV_ID, **kwargs)


def test_bad_options_and_actions_are_refused() -> None:
    with gym.make(ENV_ID, material="none") as env:
        with pytest.raises(RuntimeError, match="reset"):
            env.unwrapped.step(np.zeros(6, np.float32))
        env.reset(seed=0)
        with pytest.raises(ValueError, match=r"unknown material 'steel'; allowed"):
            env.reset(options={"material": "steel"})
        with pytest.raises(ValueError, match=r"unknown reset options \['colour'\]; allowed: seed, robot, material"):
            env.reset(options={"colour": "red"})
        with pytest.raises(ValueError, match="control_dt_s cannot change per episode"):
            env.reset(options={"control_dt_s": 0.002})
        env.reset(seed=0)
        with pytest.raises(ValueError, match=r"action must have shape \(6,\), got \(3,\)"):
            env.unwrapped.step(np.zeros(3))
        with pytest.raises(ValueError, match=r"action must be finite, got \[nan, 0.0"):
            env.unwrapped.step(np.array([np.nan, 0, 0, 0, 0, 0]))


def test_render_and_close_twice() -> None:
    env = gym.make(ENV_ID, material="wood", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (360, 480, 3) and frame.std() > 1.0
    env.close()
    env.close()


@pytest.mark.parametrize(
    ("speed", "direction", "tolerance"),
    # Table I speeds within 3 %; at 30 deg the normal component is the most sensitive to the path's
    # direction, which the lateral tracking transient after the ramp leaves a degree or two off; at
    # 0.45 m/s the Cartesian tracking lags by a few degrees.
    [(0.25, 90.0, 0.03), (0.25, 30.0, 0.06), (0.1, 60.0, 0.03), (0.45, 90.0, 0.05), (0.45, 30.0, 0.08)],
)
def test_the_tool_hits_at_the_nominal_speed(speed: float, direction: float, tolerance: float) -> None:
    with gym.make(ENV_ID, material="wood", speed_mps=speed, direction_deg=direction) as env:
        run = _run(env, seed=0, steps=1500)
        plan = env.unwrapped.plan
    forces = np.concatenate([i["contact_force_n"] for i in run["info"]])
    k = int(np.flatnonzero(forces > 0)[0] // 10)  # the step of the first contact
    ee_vel = run["obs"][k - 1]["ee_vel"]
    assert float(-ee_vel @ plan.normal) == pytest.approx(speed * math.sin(math.radians(direction)), rel=tolerance)
    assert float(np.linalg.norm(ee_vel)) == pytest.approx(speed, rel=0.03)


def test_observations_are_not_changed_by_later_steps() -> None:
    with gym.make(ENV_ID, material="metal") as env:
        obs, info = env.reset(seed=0)
        ctrl = envs.ProtocolController(env)
        kept = []
        for _ in range(900):
            obs, _, _, _, info = env.step(ctrl.act(obs, info))
            kept.append(({k: v.copy() for k, v in obs.items()}, obs, info["contact_force_n"].copy(), info))
        for copy, original, force, inf in kept:
            assert all(np.array_equal(copy[k], original[k]) for k in copy)
            assert np.array_equal(force, inf["contact_force_n"])


def test_a_stored_scenario_replays_its_episode() -> None:
    with gym.make(ENV_ID, material="hand") as env:
        first = _run(env, seed=11, steps=900)
        scenario = env.unwrapped.episode_scenario.to_dict()
        _run(env, seed=12, options={"material": "wood"}, steps=20)
        again = _run(env, options=scenario, seed=None, steps=900)
    assert scenario["seed"] is not None and env.unwrapped.episode_scenario.to_dict() == scenario
    assert all(np.array_equal(a["imu_acc"], b["imu_acc"]) for a, b in zip(first["obs"], again["obs"], strict=True))


def test_a_failed_reset_leaves_the_env_usable() -> None:
    with gym.make(ENV_ID, material="foam") as env:
        env.reset(seed=0)
        with pytest.raises(ValueError, match="location_offset_m must be 3 numbers"):
            env.reset(options={"location_offset_m": 5})
        with pytest.raises(ValueError, match=r"location_offset_m must be a number in \[-0.2, 0.2\] m, got 0.5"):
            env.reset(options={"location_offset_m": [0.0, 0.0, 0.5]})
        obs, _ = env.reset(seed=1)
        obs, *_ = env.step(np.zeros(6, np.float32))
        assert np.isfinite(obs["imu_acc"]).all()


@pytest.mark.parametrize(
    ("speed", "direction", "acceleration"), [(0.25, 90.0, 3.0), (0.05, 45.0, 3.0), (0.45, 30.0, 0.05)]
)
def test_the_reference_table_is_the_reference_bit_for_bit(speed: float, direction: float, acceleration: float) -> None:
    """The vectorised table (the protocol controller's) is ``reference()`` row by row (the last case is triangular)."""
    import dataclasses

    from envs.tasks.scenario import ImpactScenario, ProtocolPlan

    scenario = ImpactScenario(speed_mps=speed, direction_deg=direction, azimuth_deg=30.0)
    plan = ProtocolPlan.for_scenario(scenario, location_m=np.array([0.5, 0.1, 0.2]), sphere_radius_m=0.02)
    plan = dataclasses.replace(plan, acceleration_mps2=acceleration)
    p_ref, v_ref = plan.table(0.001, plan.duration_s + 1.0)
    rows = [plan.reference(k * 0.001) for k in range(len(p_ref))]
    assert p_ref.tobytes() == np.array([r[0] for r in rows]).tobytes()
    assert v_ref.tobytes() == np.array([r[1] for r in rows]).tobytes()

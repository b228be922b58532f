"""Benchmarks: the figures the project claims, measured on this machine.

    python -m scripts.benchmark [--json] [--episodes 3] [--sections rtf,materials,spectrum,dataset,packitem]
        [--dataset-full]

* ``rtf_impact_protocol``: simulated seconds per wall second of ImpactGym/ImpactProtocol-v0 with
  the Panda under the protocol controller (default scenario: foam, C2, 90 deg, 0.25 m/s), the
  median of ``--episodes`` episodes, in this process pinned to one core. Each episode's figure is
  listed, and so is the same figure for every material. For scale, ``rtf_pybullet_only`` and
  ``rtf_pybullet_and_control``: the same arm's PyBullet calls alone, and with the controller.
  ``step_breakdown``: one default episode's wall time per step, in and out of contact, and the
  parts of it spent in those PyBullet calls and in the world's compiled calls (``world_step_us_*``:
  ``envs.world.step.world_step``, the controller, the contact exchange, the sensing and the
  structure), the rest (``rest_us_mean``) being the Python of the world and of the env.
  ``rtf_fraction_of_pybullet_floor``: ``rtf_impact_protocol / rtf_pybullet_only`` of the same run
  (the ratio is what this shared machine measures reliably). ``vector_rtf_aggregate``: the vector env's
  (``gym.make_vec(..., vectorization_mode="vector_entry_point")``) simulated seconds of all its
  scenes per wall second, one core, at the best of ``vector_num_envs_tried`` (``vector_best_num_envs``),
  each scene driven by its own protocol controller; ``vector_fraction_of_pybullet_floor`` is that
  over ``rtf_pybullet_only``.
* ``rtf_pybullet_shared_world``: for the owner's question whether N arms in one PyBullet world would
  serve a vector env: for N in ``pybullet_shared_world_num_arms``, the env's robot loaded N times
  into one PyBullet client at the same base pose (the arms filtered from each other by collision
  groups, no coordinate offsets, so each arm's arithmetic is the one-arm world's), each held at the
  env's start configuration by its gravity torques (as ``rtf_pybullet_only``), three kinds of call
  per step (each arm's torques set, one ``stepSimulation``, each arm's joint states read): simulated
  seconds of all arms per wall second, one core. ``pybullet_shared_world_us_per_arm_step``: wall time
  per arm and step; ``pybullet_shared_world_arm0_bit_equal``: whether arm 0's joint trajectory
  equals the one-arm world's bit for bit under the same torques (no contacts: PyBullet's island
  solve keeps each arm's arithmetic apart). The shared-world vector env itself is not built.
* ``dataset_bytes_per_impact`` (a 16-impact sub-grid) and ``dataset_full_grid_s`` (Table I, 6000
  impacts, only with ``--dataset-full``): dataset generation with one worker per core.
* ``spectrum_cycle_us_mean`` and ``spectrum_cycle_us_p99``: the shipped spectrum detector's
  streaming update per 1 ms observation (gravity compensation, sliding DFT, network, class hold),
  timed over ``--spectrum-cycles`` updates on recorded ImpactProtocol observations, one core (the
  paper: 57.4 +- 7.4 us in C++ with FFTW on an i5-9400). ``spectrum_detection_delay_ms``: per
  material, the median time from the contact onset to the first correct class over
  ``--delay-episodes`` streaming episodes (C2, 90 deg, 0.2 m/s). The same figures with the
  ``default_detector_`` prefix for :func:`detection.default_detector` (the fused classifier on
  contact events), on the same observations and episodes.
* ``packitem_steps_per_s``: ImpactGym/PackItem-v0 agent steps per wall second at the training agent
  step (20 ms), with the detector and reaction wrappers on (``reaction.learning``'s stack, the
  scripted PlacingPolicy, one episode per scene), one core; per scene, and as simulated s per wall s.
* ``materials``: for each material at 0.25 m/s, 90 deg, C2 (nominal specimen): the first impact's
  contact duration and peak force, and the dominant frequency of the IMU response, next to the
  docs/physics.md section 6 values (t_c and F_peak at m_eff = 2 kg; the robot's own reflected mass and
  the tool mount make the simulated figures differ, which is the point of listing both).
"""

from __future__ import annotations

import os

# One BLAS thread: the env's linear algebra is tiny, and threads only contend (set before numpy loads).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import math
import platform
import statistics
import sys
import time
from typing import Any

import gymnasium as gym

import envs
from envs.contract import MATERIAL_NAMES
from envs.measurement import measure_impact

__all__ = ["main"]

# docs/physics.md section 6, the default table: t_c (ms) and F_peak at 0.25 m/s (N), m_eff = 2 kg.
PHYSICS_TABLE = {
    "foam": (210.0, 13.0),
    "cardboard": (53.0, 46.0),
    "wood": (2.3, 790.0),
    "metal": (0.40, 4400.0),
    "plastic": (59.0, 27.0),
    "hand": (7.8, 46.0),
    "lower_arm": (15.7, 50.0),
    "upper_arm": (19.9, 47.0),
}


def _pin_to_one_core() -> int | None:
    """Run on one core (the first allowed one); return it, or None where affinity is unsupported."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    core = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {core})
    return core


def _machine() -> dict[str, Any]:
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), cpu)
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores_visible": os.cpu_count(),
        "python": platform.python_version(),
        "impactgym": envs.__version__,
    }


def bench_rtf(episodes: int) -> dict[str, Any]:
    """Real-time factor of the default scenario over ``episodes`` episodes, and per material."""
    with gym.make("ImpactGym/ImpactProtocol-v0", robot="panda") as env:
        measure_impact(env, seed=10_000)  # warm-up: numba's compiled kernels load (or compile) once
        default = [measure_impact(env, seed=s).real_time_factor for s in range(episodes)]
        per_material = {
            m: measure_impact(env, seed=0, options={"material": m}).real_time_factor for m in ("none", *MATERIAL_NAMES)
        }
        breakdown = _step_breakdown(env, seed=0)
        floor = _rtf_floor(env)
        shared = _rtf_shared_world(env)
    vector = {n: _vector_rtf(n, seed=0) for n in VECTOR_NUM_ENVS}
    best = max(vector, key=vector.get)
    rtf = statistics.median(default)
    return {
        "rtf_impact_protocol": rtf,
        "rtf_episodes": default,
        "rtf_per_material": per_material,
        **floor,
        "rtf_fraction_of_pybullet_floor": rtf / floor["rtf_pybullet_only"],
        "vector_rtf_per_num_envs": {str(n): v for n, v in vector.items()},
        "vector_num_envs_tried": list(VECTOR_NUM_ENVS),
        "vector_best_num_envs": best,
        "vector_rtf_aggregate": vector[best],
        "vector_fraction_of_pybullet_floor": vector[best] / floor["rtf_pybullet_only"],
        "step_breakdown": breakdown,
        **shared,
    }


VECTOR_NUM_ENVS = (1, 2, 4, 8)


def _vector_rtf(num_envs: int, *, seed: int) -> float:
    """Simulated seconds of all scenes per wall second of one default episode of the vector env.

    Scene ``i`` (seed ``seed + i``) is driven by its own protocol controller on its rows of the
    batched observation and info; the episode's steps up to its end, not the autoreset step.
    """
    import numpy as np

    with gym.make_vec(
        "ImpactGym/ImpactProtocol-v0", num_envs=num_envs, vectorization_mode="vector_entry_point", robot="panda"
    ) as vec:
        obs, info = vec.reset(seed=seed)
        scenes = vec.unwrapped.envs
        ctrls = [envs.ProtocolController(scene) for scene in scenes]
        steps = round(scenes[0].duration_s / scenes[0].control_dt_s)
        actions = np.zeros((num_envs, 6), np.float32)
        clock = time.perf_counter()
        for _ in range(steps):
            for i, ctrl in enumerate(ctrls):
                actions[i] = ctrl.act({"ee_pos": obs["ee_pos"][i]}, {"time_s": info["time_s"][i]})
            obs, _, _, _, info = vec.step(actions)
        wall = time.perf_counter() - clock
    return num_envs * steps * scenes[0].control_dt_s / wall


def _step_breakdown(env: gym.Env, *, seed: int) -> dict[str, float]:
    """Where one default episode's time goes: wall time per ``env.step``, with and without contact,
    and the share of it spent in the arm's three PyBullet calls (set torques, step, read states) and
    in the world's compiled calls (``envs.world.step.world_step``: the controller, the contact
    exchange and the correction after PyBullet's step, the sensing, the structure); ``rest_us_mean``
    is the remainder, the Python of the world and of the env (``envs.core``).

    Each ``env.step``, each PyBullet call and each compiled call is timed with ``time.perf_counter``;
    the timers add about 1 us per step. ``pybullet_calls_us_mean`` against ``rtf_pybullet_only``'s
    1 ms / RTF shows what the same calls cost inside the env's loop rather than alone.
    """
    import numpy as np

    obs, info = env.reset(seed=seed)
    world = env.unwrapped.world
    spent = [0.0, 0.0]  # PyBullet's calls, the compiled calls'
    names = ("_set_torques", "_pyb_step", "_joint_states", "_joint_states_raw")
    bound = {name: getattr(world, name) for name in names}
    kernels = {name: getattr(world, name) for name in ("_world_call", "_world_pre_call")}

    def timed(call, slot):
        def run(*args):
            t = time.perf_counter()
            out = call(*args)
            spent[slot] += time.perf_counter() - t
            return out

        return run

    class TimedKernel:  # a BoundKernel of the world's, timed (its call is looked up each time: it binds on the first)
        def __init__(self, kernel):
            self.kernel = kernel

        def call(self, *args):
            t = time.perf_counter()
            out = self.kernel.call(*args)
            spent[1] += time.perf_counter() - t
            return out

    for name, call in bound.items():
        setattr(world, name, timed(call, 0))
    for name, kernel in kernels.items():
        setattr(world, name, TimedKernel(kernel))
    try:
        ctrl = envs.ProtocolController(env)
        step_s, contact, pyb_s, kernel_s = [], [], [], []
        truncated = False
        while not truncated:
            action = ctrl.act(obs, info)
            spent[0] = spent[1] = 0.0
            t = time.perf_counter()
            obs, _, _, truncated, info = env.step(action)
            step_s.append(time.perf_counter() - t)
            pyb_s.append(spent[0])
            kernel_s.append(spent[1])
            contact.append(info["in_contact"])
    finally:
        for name, call in bound.items():
            setattr(world, name, call)
        for name, kernel in kernels.items():
            setattr(world, name, kernel)
    steps, touching, pyb = np.array(step_s) * 1e6, np.array(contact), np.array(pyb_s) * 1e6
    compiled = np.array(kernel_s) * 1e6
    return {
        "steps": int(steps.size),
        "contact_step_fraction": float(touching.mean()),
        "step_us_mean": float(steps.mean()),
        "step_us_in_contact_mean": float(steps[touching].mean()) if touching.any() else math.nan,
        "step_us_free_mean": float(steps[~touching].mean()) if (~touching).any() else math.nan,
        "pybullet_calls_us_mean": float(pyb.mean()),
        "world_step_us_mean": float(compiled.mean()),
        "world_step_us_in_contact_mean": float(compiled[touching].mean()) if touching.any() else math.nan,
        "world_step_us_free_mean": float(compiled[~touching].mean()) if (~touching).any() else math.nan,
        "rest_us_mean": float((steps - pyb - compiled).mean()),
    }


def _rtf_floor(env: gym.Env, steps: int = 3000) -> dict[str, float]:
    """The real-time factor of the env's own PyBullet loop with nothing else in it, for scale.

    ``rtf_pybullet_only``: the arm's three PyBullet calls per 1 ms step (set the torques, step, read
    the joint states) with the torques held; ``rtf_pybullet_and_control``: the same with the
    controller's torques computed each step (the tool Jacobian, Pinocchio's gravity and Coriolis
    terms and the compiled impedance law). Everything else the env does (sensing, the contact law,
    the observation) is what lies between these and ``rtf_impact_protocol``.
    """
    import numpy as np

    env.reset(seed=0, options={"material": "none"})
    world = env.unwrapped.world
    set_torques, step, states = world.sim.joint_io("robot", world.sim.joint_indices("robot", world.robot.joint_names))
    controller, jac = world.controller, world.chain
    q, dq = states()
    twist = np.zeros(6)
    tau = world.dyn.gravity(q)
    out = {}
    for name, control in (("rtf_pybullet_only", False), ("rtf_pybullet_and_control", True)):
        clock = time.perf_counter()
        for _ in range(steps):
            if control:
                tau = controller.torque(q, dq, twist, jac.compute(q)[2][1])
            set_torques(tau)
            step()
            q, dq = states()
        out[name] = steps * 1e-3 / (time.perf_counter() - clock)
    return out


SHARED_WORLD_NUM_ARMS = (1, 2, 4, 8)


def _rtf_shared_world(env: gym.Env, steps: int = 3000) -> dict[str, Any]:
    """N copies of the env's arm in one PyBullet world, held by their gravity torques (module docstring).

    Each N gets a fresh client like the env's (``envs.world.sim.Simulation``: the same time step,
    gravity and the picture-only floor), the arms loaded at the same base pose and put in collision
    groups of their own (arm ``i`` collides only with group ``i``), each reset to the env's start
    configuration with its default motors off. The timed loop is the env's three calls per arm
    (``Simulation.joint_io``); arm 0's joint states are kept for the comparison with N = 1.
    """
    import numpy as np

    from envs.model.robots import urdf_path
    from envs.world.sim import Simulation
    from envs.world.timing import WORLD_DT_S

    env.reset(seed=0, options={"material": "none"})
    world = env.unwrapped.world
    robot = world.robot
    q0 = world._q.copy()
    tau = world.dyn.gravity(q0)
    _, urdf_file = urdf_path(robot)
    rates, per_arm, equal = {}, {}, {}
    reference = None
    for n in SHARED_WORLD_NUM_ARMS:
        sim = Simulation(dt_s=WORLD_DT_S)
        try:
            sim.load_plane()
            arms = []
            for i in range(n):
                name = f"arm{i}"
                sim.load_robot(name, urdf_file)
                sim.set_collision_group(name, i)
                joints = sim.joint_indices(name, robot.joint_names)
                sim.reset_joints(name, joints, q0)
                arms.append(sim.joint_io(name, joints))
            setters = [a[0] for a in arms]
            readers = [a[2] for a in arms]
            step = arms[0][1]
            trajectory = []
            clock = time.perf_counter()
            for _ in range(steps):
                for set_torques in setters:
                    set_torques(tau)
                step()
                trajectory.append(readers[0]())
                for states in readers[1:]:
                    states()
            wall = time.perf_counter() - clock
        finally:
            sim.close()
        arm0 = np.array([np.concatenate(x) for x in trajectory])
        if reference is None:
            reference = arm0
        rates[str(n)] = n * steps * WORLD_DT_S / wall
        per_arm[str(n)] = wall / (steps * n) * 1e6
        equal[str(n)] = bool(np.array_equal(arm0, reference))
    return {
        "rtf_pybullet_shared_world": rates,
        "pybullet_shared_world_us_per_arm_step": per_arm,
        "pybullet_shared_world_arm0_bit_equal": equal,
        "pybullet_shared_world_num_arms": list(SHARED_WORLD_NUM_ARMS),
        "pybullet_shared_world_steps": steps,
    }


def bench_materials() -> dict[str, Any]:
    """First-impact figures per material at 0.25 m/s, 90 deg, C2, nominal specimens."""
    out = {}
    with gym.make(
        "ImpactGym/ImpactProtocol-v0",
        robot="panda",
        speed_mps=0.25,
        direction_deg=90.0,
        location="C2",
        specimen_spread=False,
    ) as env:
        for material in MATERIAL_NAMES:
            m = measure_impact(env, seed=0, options={"material": material})
            t_c, f = PHYSICS_TABLE[material]
            out[material] = {
                "contact_duration_s": m.contact_duration_s,
                "peak_force_n": m.peak_force_n,
                "episode_peak_force_n": m.episode_peak_force_n,
                "dominant_freq_hz": m.dominant_freq_hz,
                "physics_md_contact_duration_s": t_c * 1e-3,
                "physics_md_peak_force_n": f,
            }
    return {"materials": out}


def bench_dataset(full: bool) -> dict[str, Any]:
    """Dataset generation: bytes per impact and time on a sub-grid (all cores); the full grid if asked.

    The sub-grid is every material at C2, 90 deg, 0.2 m/s, 2 repetitions (16 impacts). The full
    grid is Table I (6000 impacts and the collision-free runs), about 40 minutes on 2 cores here.
    """
    import tempfile
    from pathlib import Path

    from envs.datasets import GridSpec, RunOptions, generate

    workers = os.cpu_count() or 1
    out: dict[str, Any] = {"dataset_workers": workers}
    with tempfile.TemporaryDirectory() as tmp:
        grid = GridSpec(
            locations=("C2",), directions_deg=(90.0,), speeds_mps=(0.2,), repetitions=2, no_collision_repetitions=0
        )
        sub = generate(grid, RunOptions(out=Path(tmp) / "sub.h5", workers=workers, progress=False))
        out.update(
            dataset_bytes_per_impact=sub.dataset_bytes_per_impact,
            dataset_subgrid_impacts=sub.written,
            dataset_subgrid_s=sub.seconds,
        )
        if full:
            summary = generate(GridSpec(), RunOptions(out=Path(tmp) / "full.h5", workers=workers, progress=False))
            out.update(
                dataset_full_grid_s=summary.seconds,
                dataset_full_grid_experiments=summary.written,
                dataset_full_grid_bytes=summary.bytes,
            )
        else:
            out["dataset_full_grid_s"] = None  # measured only with --dataset-full (it takes tens of minutes)
    return out


def bench_spectrum(cycles: int, delay_episodes: int) -> dict[str, Any]:
    """Cycle time and detection delay per material of the streaming spectrum detector and of the default detector."""
    from detection.contact import default_detector
    from detection.spectrum import SpectrumDetector
    from envs.agents.protocol import ProtocolController

    observations = []
    out: dict[str, Any] = {}
    with gym.make("ImpactGym/ImpactProtocol-v0", material="wood", speed_mps=0.2) as env:
        obs, info = env.reset(seed=0)
        ctl = ProtocolController(env.unwrapped)
        done = False
        while not done:
            observations.append((obs, info))
            obs, _, term, trunc, info = env.step(ctl.act(obs, info))
            done = term or trunc
        for prefix, detector in (("spectrum", SpectrumDetector.pretrained()), ("default_detector", default_detector())):
            out.update(_time_and_delays(prefix, detector, env, observations, cycles, delay_episodes))
    return out


def _time_and_delays(
    prefix: str, detector: Any, env: gym.Env, observations: list, cycles: int, delay_episodes: int
) -> dict[str, Any]:
    """One detector's update cost over the recorded ``observations`` and its delay per material (live runs)."""
    import numpy as np

    from detection.evaluation import live_run

    # Warm-up (compiled kernels load), then time each update on the recorded stream, looping it.
    for o, i in observations[:500]:
        detector.update(o, i)
    detector.reset()
    times = np.empty(cycles)
    clock = time.perf_counter
    n = len(observations)
    for k in range(cycles):
        o, i = observations[k % n]
        if k % n == 0:
            detector.reset()
        t0 = clock()
        detector.update(o, i)
        times[k] = clock() - t0
    delays: dict[str, Any] = {}
    detected: dict[str, int] = {}
    for j, material in enumerate(MATERIAL_NAMES):
        runs = [
            live_run(
                env,
                detector,
                {"material": material, "location": "C2", "direction_deg": 90.0, "speed_mps": 0.2},
                seed=50_000 + 100 * j + r,
            )
            for r in range(delay_episodes)
        ]
        found = [r.delay_ms for r in runs if math.isfinite(r.delay_ms)]
        delays[material] = float(statistics.median(found)) if found else None
        detected[material] = len(found)
    return {
        f"{prefix}_cycle_us_mean": float(times.mean() * 1e6),
        f"{prefix}_cycle_us_p99": float(np.percentile(times, 99) * 1e6),
        f"{prefix}_cycles": cycles,
        f"{prefix}_detection_delay_ms": delays,
        f"{prefix}_delay_episodes": delay_episodes,
        f"{prefix}_detected_episodes": detected,  # of the delay episodes, per material: the median's sample
        f"{prefix}_never_detected": sorted(m for m, d in delays.items() if d is None),
    }


def bench_packitem(seed: int = 0) -> dict[str, Any]:
    """PackItem agent steps per wall second at the training's agent step, detector and reaction on.

    The learning stack's env (``reaction.learning.make_agent_env``: 1 ms control, the detector
    stack of ``reaction.learning.learning_detector``, the ReactionWrapper) driven by the scripted
    PlacingPolicy, one episode of each scene (seed ``seed``), in this process (one core). An agent
    step is ``LearningSetup().hold_steps`` env steps (20 ms): what one SB3 transition costs in env time.
    """
    from envs.agents import PlacingPolicy
    from envs.tasks.pack_item import SCENES
    from reaction.learning import LearningSetup, learning_detector, make_agent_env

    setup = LearningSetup()
    detector = learning_detector(setup.control_dt_s)
    per_scene: dict[str, float] = {}
    steps = wall = 0.0
    for scene in SCENES:
        with make_agent_env(setup, scene, detector=detector) as env:
            obs, _ = env.reset(seed=seed)
            agent, n, done = PlacingPolicy(), 0, False
            t0 = time.perf_counter()
            while not done:
                obs, _, terminated, truncated, _ = env.step(agent.act(obs))
                n, done = n + 1, terminated or truncated
            dt = time.perf_counter() - t0
        per_scene[scene] = n / dt / setup.hold_steps
        steps, wall = steps + n, wall + dt
    return {
        "packitem_steps_per_s": steps / wall / setup.hold_steps,
        "packitem_steps_per_s_per_scene": per_scene,
        "packitem_env_steps_per_s": steps / wall,
        "packitem_control_dt_s": setup.control_dt_s,
        "packitem_agent_step_s": setup.agent_step_s,
        "packitem_sim_s_per_wall_s": steps * setup.control_dt_s / wall,
    }


SECTIONS = {
    "rtf": bench_rtf,
    "materials": bench_materials,
    "spectrum": bench_spectrum,
    "dataset": bench_dataset,
    "packitem": bench_packitem,
}


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--episodes", type=int, default=3, help="episodes for the real-time factor (>= 1)")
    parser.add_argument("--sections", default=",".join(SECTIONS), help=f"comma-separated, of {', '.join(SECTIONS)}")
    parser.add_argument("--dataset-full", action="store_true", help="also time the full Table I dataset (long)")
    parser.add_argument("--spectrum-cycles", type=int, default=20_000, help="detector updates timed (default 20000)")
    parser.add_argument("--delay-episodes", type=int, default=3, help="episodes per material for the delay (3)")
    args = parser.parse_args(argv)
    sections = [s for s in args.sections.split(",") if s]
    unknown = sorted(set(sections) - set(SECTIONS))
    if unknown:
        parser.error(f"unknown sections {unknown}; allowed: {', '.join(SECTIONS)}")
    for flag, value in (("--episodes", args.episodes), ("--spectrum-cycles", args.spectrum_cycles)):
        if value < 1:
            parser.error(f"{flag} must be >= 1, got {value}")
    if args.delay_episodes < 1:
        parser.error(f"--delay-episodes must be >= 1, got {args.delay_episodes}")
    allowed = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    result: dict[str, Any] = {"machine": _machine()}
    start = time.perf_counter()
    for name in sections:
        if name == "dataset":  # worker processes: every core
            result.update(bench_dataset(args.dataset_full))
            continue
        result["pinned_core"] = _pin_to_one_core()  # single-env figures: one core
        try:
            if name == "rtf":
                result.update(bench_rtf(args.episodes))
            elif name == "spectrum":
                result.update(bench_spectrum(args.spectrum_cycles, args.delay_episodes))
            elif name == "packitem":
                result.update(bench_packitem())
            else:
                result.update(bench_materials())
        finally:
            if allowed is not None:
                os.sched_setaffinity(0, allowed)
    result["benchmark_wall_s"] = time.perf_counter() - start
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for key, value in result.items():
            print(f"{key}: {json.dumps(value)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

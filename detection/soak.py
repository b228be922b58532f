"""A soak of an env with a detector on: many steps and random scenario resets, then make/close cycles.

:func:`soak` measures what a long dataset run or training loses over hours:

1. **Steps.** ``steps`` env steps of ``ImpactGym/ImpactProtocol-v0`` behind a
   :class:`detection.DetectionWrapper`, driven by :class:`envs.agents.ProtocolController` (so the
   arm accelerates, strikes and returns). Each episode starts with a reset whose options draw a
   random scenario (material, location, direction, speed, azimuth, seed), and ends when the env
   truncates or, with probability ``1 / mean_episode_steps`` per step, earlier (so a short soak
   resets often too). The resident set size (RSS, ``/proc/self/statm``) is read after the warm-up
   (``warmup_fraction`` of the steps: numba's compiled kernels, the first specimens and start
   configurations are loaded by then) and at the end.
2. **Make/close cycles.** ``cycles`` times: make the env with the detector wrapper, reset it (every
   third cycle with another robot in the reset options, which replaces the world; every fifth also
   with a refused option after that), step it a few times, close it. The PyBullet clients connected
   (``pybullet.getConnectionInfo`` over the client ids) are counted before and after.

PyBullet is imported only inside :func:`connected_clients`, so ``detection`` stays importable
without it; the env it drives is PyBullet's.
"""

from __future__ import annotations

import math
import os
import resource
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from envs.contract import MATERIAL_NAMES
from envs.validate import check_fraction, check_int, check_positive, check_seed

__all__ = [
    "MAX_CLIENT_IDS",
    "SoakReport",
    "SoakSettings",
    "connected_clients",
    "default_soak_detector",
    "rss_mb",
    "soak",
]

MAX_CLIENT_IDS = 1024  # PyBullet's MAX_PHYSICS_CLIENTS (pybullet.c); a new client takes the lowest free id
_PROTOCOL = "ImpactGym/ImpactProtocol-v0"
_LOCATIONS = ("C2", "C3")
_DIRECTIONS_DEG = (30.0, 90.0)  # the protocol's range of path-to-surface angles
_SPEEDS_MPS = (0.05, 0.45)
_STEPS_PER_CYCLE = 5


def rss_mb() -> float:
    """This process's resident set size, MB (``/proc/self/statm``; elsewhere the peak from ``getrusage``)."""
    try:
        with open("/proc/self/statm") as fh:
            pages = int(fh.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 1e6
    except (OSError, ValueError, IndexError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3  # KB on Linux


def connected_clients() -> int:
    """How many PyBullet clients this process has connected (over ids 0 to :data:`MAX_CLIENT_IDS` - 1)."""
    import pybullet as p

    return sum(p.getConnectionInfo(physicsClientId=i)["isConnected"] for i in range(MAX_CLIENT_IDS))


def default_soak_detector(robot: str = "panda") -> tuple[str, Any]:
    """The detector a soak runs: ``detection.default_detector(robot)`` where it exists, else the
    shipped ``SpectrumDetector.pretrained()``; with its name."""
    import detection

    make = getattr(detection, "default_detector", None)
    if callable(make):
        return "default_detector", make(robot)
    return "SpectrumDetector.pretrained", detection.SpectrumDetector.pretrained()


@dataclass(frozen=True, kw_only=True)
class SoakSettings:
    """What a soak runs.

    Args:
        steps: env steps of the first part.
        cycles: make/close cycles of the second part; None: 1000 per 10^6 steps (at least 1).
        mean_episode_steps: mean episode length of the early resets, steps (the env truncates at
            its own episode length, about 3 s, in any case).
        warmup_fraction: the share of the steps before the first RSS reading, in [0, 1).
        seed: seed of the scenario draws and episode seeds.
    """

    steps: int = 1_000_000
    cycles: int | None = None
    mean_episode_steps: float = 2000.0
    warmup_fraction: float = 0.1
    seed: int = 0

    def __post_init__(self) -> None:
        check_int("steps", self.steps, lo=1)
        if self.cycles is not None:
            check_int("cycles", self.cycles, lo=0)
        check_positive("mean_episode_steps", self.mean_episode_steps)
        if check_fraction("warmup_fraction", self.warmup_fraction) >= 1.0:
            raise ValueError(f"warmup_fraction must be below 1, got {self.warmup_fraction!r}")
        check_seed(self.seed)

    @property
    def n_cycles(self) -> int:
        """The make/close cycles: ``cycles``, or 1000 per 10^6 steps, at least 1."""
        return self.cycles if self.cycles is not None else max(1, round(self.steps * 1e-3))


@dataclass(frozen=True, kw_only=True)
class SoakReport:
    """What a soak measured (the CLI prints it as JSON).

    Attributes:
        detector: the detector's name.
        steps: env steps taken; episodes: resets (random scenarios) among them.
        rss_mb_start: RSS after the warm-up, MB; rss_mb_end: after the last step, MB;
            rss_growth: ``rss_mb_end / rss_mb_start - 1``.
        rss_mb_after_cycles: RSS after the make/close cycles, MB.
        cycles: make/close cycles run; clients_before / clients_after: PyBullet clients connected
            before and after them; clients_leaked: their difference.
        detections: steps with a detection reported; detector_errors: steps whose detector raised.
        steps_wall_s, cycles_wall_s, wall_s: wall time of each part and of both, s.
    """

    detector: str
    steps: int
    episodes: int
    rss_mb_start: float
    rss_mb_end: float
    rss_growth: float
    rss_mb_after_cycles: float
    cycles: int
    clients_before: int
    clients_after: int
    clients_leaked: int
    detections: int
    detector_errors: int
    steps_wall_s: float
    cycles_wall_s: float
    wall_s: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-simple fields."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _random_options(rng: np.random.Generator) -> dict[str, Any]:
    """A random scenario of the protocol (every material, "none" too), as reset options."""
    return {
        "material": str(rng.choice(("none", *MATERIAL_NAMES))),
        "location": str(rng.choice(_LOCATIONS)),
        "direction_deg": float(rng.uniform(*_DIRECTIONS_DEG)),
        "speed_mps": float(rng.uniform(*_SPEEDS_MPS)),
        "azimuth_deg": float(rng.uniform(-30.0, 30.0)),
        "seed": int(rng.integers(2**31)),
    }


def soak(
    settings: SoakSettings | None = None,
    *,
    make_detector: Callable[[], tuple[str, Any]] = default_soak_detector,
    progress: Callable[[int], None] | None = None,
) -> SoakReport:
    """Run the soak of the module docstring.

    Args:
        settings: what to run (default: :class:`SoakSettings`, 10^6 steps and 1000 cycles).
        make_detector: a new ``(name, detector)`` for each env (the steps' and every cycle's).
        progress: called with the steps done, every 10 000 steps.

    Returns:
        The :class:`SoakReport`.
    """
    import gymnasium as gym

    import envs  # noqa: F401 - registers the ids
    from detection.wrapper import DetectionWrapper
    from envs.agents import ProtocolController

    s = settings or SoakSettings()
    rng = np.random.default_rng(s.seed)
    warmup = int(s.steps * s.warmup_fraction)
    p_early = 1.0 / s.mean_episode_steps
    t0 = time.perf_counter()
    name, detector = make_detector()
    episodes = detections = errors = 0
    rss_start = math.nan
    with DetectionWrapper(gym.make(_PROTOCOL), detector) as env:
        controller = ProtocolController(env)
        obs, info = env.reset(options=_random_options(rng))
        episodes += 1
        for k in range(s.steps):
            if k == warmup:
                rss_start = rss_mb()
            obs, _, terminated, truncated, info = env.step(controller.act(obs, info))
            detections += info["detection"] is not None
            errors += info["detection_error"] is not None
            if terminated or truncated or rng.random() < p_early:
                obs, info = env.reset(options=_random_options(rng))
                episodes += 1
            if progress is not None and (k + 1) % 10_000 == 0:
                progress(k + 1)
        rss_end = rss_mb()
    t1 = time.perf_counter()

    clients_before = connected_clients()
    for c in range(s.n_cycles):
        options = _random_options(rng)
        if c % 3 == 2:
            options["robot"] = "iiwa"  # a world for another robot replaces the first one
        env = DetectionWrapper(gym.make(_PROTOCOL), make_detector()[1])
        try:
            env.reset(options=options)
            for _ in range(_STEPS_PER_CYCLE):
                env.step(np.zeros(6, np.float32))
            if c % 5 == 4:
                try:
                    env.reset(options={"speed_mps": -1.0})  # refused after the world exists
                except ValueError:
                    pass
        except Exception:
            if c % 3 != 2:  # only the iiwa's reset may be refused (a Panda detector's check_env)
                raise
        finally:
            env.close()
    clients_after = connected_clients()
    t2 = time.perf_counter()
    return SoakReport(
        detector=name,
        steps=s.steps,
        episodes=episodes,
        rss_mb_start=round(rss_start, 2),
        rss_mb_end=round(rss_end, 2),
        rss_growth=round(rss_end / rss_start - 1.0, 5),
        rss_mb_after_cycles=round(rss_mb(), 2),
        cycles=s.n_cycles,
        clients_before=clients_before,
        clients_after=clients_after,
        clients_leaked=clients_after - clients_before,
        detections=int(detections),
        detector_errors=int(errors),
        steps_wall_s=round(t1 - t0, 2),
        cycles_wall_s=round(t2 - t1, 2),
        wall_s=round(t2 - t0, 2),
    )

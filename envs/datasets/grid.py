"""The grid of a dataset: its scenarios, their repetitions, and the seed of every run.

The default grid is Table I of the IMU paper (Sec. III-A): 8 materials, locations C2 and C3,
directions 90, 75, 60, 45 and 30 deg, speeds 0.10-0.25 m/s except 0.25 m/s for wood and metal,
20 repetitions: 6000 impacts. A grid also adds collision-free protocol runs (material "none",
``no_collision_repetitions`` of each location, direction and speed: 80 in Table I's grid), the
"no collision" class of the classifier; set it to 0 for impacts only.

Seeds are a hash of the scenario and the repetition (:func:`experiment_seed`), so a run's data do
not depend on the rest of the grid, the number of workers or their scheduling.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import asdict, dataclass
from typing import Any

from envs.contract import MATERIAL_NAMES
from envs.datasets.format import FORMAT, ExperimentKey
from envs.model.robots import check_robot
from envs.physics.materials import check_material
from envs.tasks.scenario import DIRECTION_RANGE_DEG, LOCATIONS, SPEED_RANGE_MPS
from envs.validate import check_choice, check_int, check_non_negative, check_number, check_seed, is_number

__all__ = ["ExperimentTask", "GridSpec", "build_tasks", "experiment_seed"]


def _check_floats(name: str, values: Any, lo: float, hi: float, unit: str) -> tuple[float, ...]:
    """A non-empty tuple of distinct numbers in [lo, hi] (one number is a tuple of one)."""
    items = (values,) if is_number(values) else values
    try:
        out = tuple(check_number(name, v, lo=lo, hi=hi, unit=unit) for v in items)
    except TypeError:
        raise ValueError(f"{name} must be numbers in [{lo}, {hi}] {unit}, got {values!r}") from None
    if not out:
        raise ValueError(f"{name} must not be empty")
    if len(set(out)) != len(out):
        raise ValueError(f"{name} has duplicates: {list(out)}")
    return out


def _check_names(name: str, values: Any, check: Any) -> tuple[str, ...]:
    """A non-empty tuple of distinct names, each passed through ``check`` (which raises naming the allowed)."""
    out = (values,) if isinstance(values, str) else tuple(values)
    if not out:
        raise ValueError(f"{name} must not be empty")
    for v in out:
        check(v)
    if len(set(out)) != len(out):
        raise ValueError(f"{name} has duplicates: {list(out)}")
    return out


def _check_location(name: Any) -> None:
    check_choice("location", name, LOCATIONS)


@dataclass(frozen=True, kw_only=True)
class GridSpec:
    """What a dataset holds: the grid of scenarios, its repetitions and the seed they derive from.

    Attributes:
        robot: "panda" or "iiwa".
        materials: materials hit (not "none"; collision-free runs come from ``no_collision_repetitions``).
        locations: impact locations, "C2" and/or "C3".
        directions_deg: angles between path and surface, 30-90 deg.
        speeds_mps: path speeds, 0.05-0.45 m/s.
        speed_limits_mps: (material, fastest speed in m/s) pairs; faster grid speeds are skipped for
            that material (IMU paper Sec. III-A: no 0.25 m/s for wood and metal).
        repetitions: runs of each scenario; they differ by seed (specimen spread and noise).
        no_collision_repetitions: collision-free runs of each location, direction and speed.
        episode_s: episode length, s; None: the env's own (at least 3 s).
        seed: dataset seed, from which every run's seed is hashed.
    """

    robot: str = "panda"
    materials: tuple[str, ...] = MATERIAL_NAMES  # IMU paper Tab. I (envs.contract)
    locations: tuple[str, ...] = LOCATIONS
    directions_deg: tuple[float, ...] = (90.0, 75.0, 60.0, 45.0, 30.0)
    speeds_mps: tuple[float, ...] = (0.10, 0.15, 0.20, 0.25)
    speed_limits_mps: tuple[tuple[str, float], ...] = (("metal", 0.20), ("wood", 0.20))
    repetitions: int = 20
    no_collision_repetitions: int = 2
    episode_s: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        check_robot(self.robot)
        materials = (self.materials,) if isinstance(self.materials, str) else tuple(self.materials)
        if "none" in materials:
            raise ValueError(
                "materials must not include 'none': collision-free runs are set by no_collision_repetitions "
                "(--no-collision-repetitions)"
            )
        check = lambda m: check_material(m, allow_none=False)
        object.__setattr__(self, "materials", _check_names("materials", materials, check))
        object.__setattr__(self, "locations", _check_names("locations", self.locations, _check_location))
        object.__setattr__(
            self, "directions_deg", _check_floats("directions_deg", self.directions_deg, *DIRECTION_RANGE_DEG, "deg")
        )
        object.__setattr__(self, "speeds_mps", _check_floats("speeds_mps", self.speeds_mps, *SPEED_RANGE_MPS, "m/s"))
        limits = dict(self.speed_limits_mps)  # pairs or a mapping
        for m, v in limits.items():
            check_material(m, allow_none=False)
            check_non_negative(f"speed_limits_mps[{m!r}]", v, unit="m/s")
        object.__setattr__(self, "speed_limits_mps", tuple(sorted((m, float(v)) for m, v in limits.items())))
        object.__setattr__(self, "repetitions", check_int("repetitions", self.repetitions, lo=1))
        object.__setattr__(
            self, "no_collision_repetitions", check_int("no_collision_repetitions", self.no_collision_repetitions, lo=0)
        )
        if self.episode_s is not None:
            episode_s = check_number("episode_s", self.episode_s, lo=0.0, hi=60.0, lo_open=True, unit="s")
            object.__setattr__(self, "episode_s", episode_s)
        object.__setattr__(self, "seed", check_seed(self.seed))

    def settings(self) -> dict[str, Any]:
        """The grid as a JSON-simple dict (stored in the file; part of its fingerprint)."""
        d = asdict(self)
        d["speed_limits_mps"] = dict(self.speed_limits_mps)
        for key in ("materials", "locations", "directions_deg", "speeds_mps"):
            d[key] = list(d[key])
        return d

    def speed_allowed(self, material: str, speed_mps: float) -> bool:
        """False when ``speed_mps`` exceeds the material's speed limit."""
        limit = dict(self.speed_limits_mps).get(material, math.inf)
        return speed_mps <= limit + 1e-9


@dataclass(frozen=True, kw_only=True)
class ExperimentTask(ExperimentKey):
    """One protocol run of the grid.

    The fields of :class:`envs.datasets.format.ExperimentKey` (name, index, robot, material --
    "none" for a collision-free run --, location, direction_deg, speed_mps, repetition, seed: the
    ``reset`` seed), and:

    Attributes:
        episode_s: episode length, s (None: the env's own).
    """

    episode_s: float | None


def _num(x: float) -> str:
    """A float for a name: shortest round-trip form, without a trailing ".0"."""
    return repr(float(x)).removesuffix(".0")


def experiment_seed(
    *, grid_seed: int, robot: str, material: str, location: str, direction_deg: float, speed_mps: float, repetition: int
) -> int:
    """The run's ``reset`` seed: a 63-bit hash of the scenario and the repetition.

    It depends on nothing else (not the grid's other entries, not the worker), so a run has the same
    data in any grid, with any number of workers.

    >>> experiment_seed(grid_seed=0, robot="panda", material="foam", location="C2", direction_deg=90.0,
    ...                 speed_mps=0.1, repetition=0) == experiment_seed(grid_seed=0, robot="panda",
    ...                 material="foam", location="C2", direction_deg=90, speed_mps=0.1, repetition=0)
    True
    """
    key = "|".join(
        (
            FORMAT,
            str(grid_seed),
            robot,
            material,
            location,
            repr(float(direction_deg)),
            repr(float(speed_mps)),
            str(repetition),
        )
    )
    return int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "big") >> 1


def build_tasks(grid: GridSpec) -> list[ExperimentTask]:
    """Every run of ``grid`` in its canonical order: impacts by material, location, direction, speed,
    repetition; then the collision-free runs by location, direction, speed, repetition."""
    combos: list[tuple[str, str, float, float, int]] = [
        (m, loc, d, v, r)
        for m in grid.materials
        for loc in grid.locations
        for d in grid.directions_deg
        for v in grid.speeds_mps
        if grid.speed_allowed(m, v)
        for r in range(grid.repetitions)
    ]
    combos += [
        ("none", loc, d, v, r)
        for loc in grid.locations
        for d in grid.directions_deg
        for v in grid.speeds_mps
        for r in range(grid.no_collision_repetitions)
    ]
    tasks = []
    for i, (m, loc, d, v, r) in enumerate(combos):
        run = {"robot": grid.robot, "material": m, "location": loc, "direction_deg": d, "speed_mps": v, "repetition": r}
        tasks.append(
            ExperimentTask(
                index=i,
                name=f"{m}_{loc}_dir{_num(d)}_v{_num(v)}_rep{r:02d}",
                **run,
                seed=experiment_seed(grid_seed=grid.seed, **run),
                episode_s=grid.episode_s,
            )
        )
    return tasks

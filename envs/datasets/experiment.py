"""One experiment of a dataset: a protocol run of ImpactProtocol-v0 under the scripted controller, recorded.

:func:`run_experiment` drives the env with :class:`envs.agents.protocol.ProtocolController` from
``reset`` to truncation and returns every stream and the metadata as an
:class:`envs.datasets.format.ExperimentRecord`.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

import envs
from envs.contract import SENSOR_KEYS
from envs.datasets.format import ExperimentRecord
from envs.datasets.grid import ExperimentTask

__all__ = ["ENV_ID", "IMU_RATE_HZ", "JOINT_RATE_HZ", "run_experiment"]

ENV_ID = "ImpactGym/ImpactProtocol-v0"
IMU_RATE_HZ = 10_000.0  # IMU paper Sec. IV, the env's ImuSpec
JOINT_RATE_HZ = 1_000.0  # the env's default 1 ms control step
_MAX_STEPS = 120_000  # 60 s episodes (the env's longest) are 60 000 steps


def run_experiment(task: ExperimentTask, env: Any) -> ExperimentRecord:
    """Run one protocol experiment in ``env`` (an ImpactProtocol-v0 made for ``task.robot``).

    The streams start with the reading ``reset`` returns and end at truncation.
    """
    controller = envs.ProtocolController(env)  # imported here: the controller's module loads PyBullet
    options = {
        "material": task.material,
        "location": task.location,
        "direction_deg": task.direction_deg,
        "speed_mps": task.speed_mps,
    }
    obs, info = env.reset(seed=task.seed, options=options)
    rows = {k: [obs[k]] for k in SENSOR_KEYS}
    appends = [(rows[k].append, k) for k in SENSOR_KEYS]
    forces = [info["contact_force_n"]]
    steps = 0
    while True:
        obs, _, terminated, truncated, info = env.step(controller.act(obs, info))
        for append, key in appends:
            append(obs[key])
        forces.append(info["contact_force_n"])
        steps += 1
        if terminated or truncated:
            break
        if steps >= _MAX_STEPS:
            raise RuntimeError(f"{task.name}: no truncation after {steps} steps")
    streams = {k: (np.concatenate if k.startswith("imu") else np.stack)(v).astype(np.float32) for k, v in rows.items()}
    streams["contact_force_n"] = np.concatenate(forces).astype(np.float32)
    base = env.unwrapped
    onset = float(info["onset_time_s"])
    specimen = base.specimen
    specimen_dict = None
    if specimen is not None:
        specimen_dict = {
            "stiffness": float(specimen.contact.stiffness),
            "exponent": float(specimen.contact.exponent),
            "restitution": float(specimen.contact.restitution),
            "body_stiffness_n_per_m": specimen.body_stiffness_n_per_m,
            "body_mass_kg": specimen.body_mass_kg,
            "panel_stiffness_n_per_m": specimen.panel_stiffness_n_per_m,
            "panel_mass_kg": specimen.panel_mass_kg,
            "panel_damping_ratio": specimen.panel_damping_ratio,
        }
    attrs = {
        **task.key_attrs(),
        "scenario": json.dumps(base.episode_scenario.to_dict(), sort_keys=True),
        "specimen": json.dumps(specimen_dict, sort_keys=True),
        "onset_time_s": onset if math.isfinite(onset) else math.nan,  # the env: inf before contact; the file: NaN
        "peak_force_n": float(info["peak_force_n"]),
        "iso_limit_n": float(info.get("iso_limit_n", math.nan)),
        "n_steps": steps,
        "envs_version": envs.__version__,
    }
    return ExperimentRecord(name=task.name, streams=streams, attrs=attrs)

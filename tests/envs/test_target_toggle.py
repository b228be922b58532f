"""A surface that vanishes in a contact and reappears while the tool is past its plane (a lid swung shut).

``ImpactWorld.set_target_enabled``: a vanished surface is felt nowhere; one that appears while the tool is
beneath its plane is felt only once the tool has come back above it, never by the tool already beneath.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np

import envs


def _depth_m(world) -> float:
    """The tool's indentation of the surface's plane, m (> 0: past it)."""
    c = world.coupling
    (nx, ny, nz), (cx, cy, cz) = c._surface
    p = world.sensing.tool_pos
    return float(c.radius_m - (nx * (p[0] - cx) + ny * (p[1] - cy) + nz * (p[2] - cz)))


def test_a_surface_that_reappears_beneath_the_tool_is_not_felt_until_the_tool_is_back_above() -> None:
    warnings.simplefilter("ignore")
    with gym.make("ImpactGym/ImpactProtocol-v0", robot="panda", control_dt_s=0.002) as env:
        obs, info = env.reset(seed=3, options={"material": "metal", "location": "C2"})
        world = env.unwrapped.world
        ctrl = envs.ProtocolController(env)
        pressed = reappeared_beneath = back_above = False
        truncated = False
        step = 0
        while not truncated:
            if info["in_contact"] and not pressed and step > 500:
                world.set_target_enabled(False)  # vanishes in the contact: the contact ends at once
                pressed = True
                vanished_at = step
            elif pressed and not world.target_enabled and step == vanished_at + 40:
                assert _depth_m(world) > 0.01  # the arm has gone on, past the plane
                world.set_target_enabled(True)
                reappeared_beneath = True
            obs, _, _, truncated, info = env.step(ctrl.act(obs, info))
            step += 1
            assert np.all(np.isfinite(obs["joint_torque"]))
            if reappeared_beneath and not back_above:
                if _depth_m(world) > 0.0:
                    assert float(np.max(info["contact_force_n"])) == 0.0  # unfelt beneath its plane
                    assert not info["in_contact"]
                else:
                    back_above = True
        assert pressed and reappeared_beneath
        assert info["peak_force_n"] < 1e4  # the first version met the tool beneath: 17.6 MN, then NaN
        if back_above:  # back above an enabled surface without a footprint: ungated (the compiled exchange) again
            assert not world.coupling._gated

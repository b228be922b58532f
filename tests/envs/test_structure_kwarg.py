"""The envs' ``structure`` make kwarg: a mapping of ``StructureSpec`` fields reaches the world."""

from __future__ import annotations

import gymnasium as gym
import pytest

import envs  # noqa: F401  (registers the envs)
from envs.world.structure import StructureSpec, structure_spec


def test_the_mapping_becomes_the_spec_and_none_the_defaults() -> None:
    assert structure_spec(None) == StructureSpec()
    assert structure_spec({"gear_error": False, "frequency_spread": 0.0}) == StructureSpec(
        gear_error=False, frequency_spread=0.0
    )
    spec = StructureSpec(link_side_readings=False)
    assert structure_spec(spec) is spec
    listed = structure_spec({"local_freqs_hz": [1000, 2000]})  # JSON lists become tuples of floats
    assert listed.local_freqs_hz == (1000.0, 2000.0) and hash(listed)


@pytest.mark.parametrize(
    ("value", "match"),
    [
        ({"gear_eror": False}, r"'gear_eror' \(did you mean 'gear_error'\?\)"),
        (3, "must be a mapping of StructureSpec fields.*got int 3"),
        ({"link_side_readings": "no"}, "link_side_readings"),
        ({"frequency_spread": -1.0}, r"frequency_spread must be a number in \[0(\.0)?, 0.5\], got -1.0"),
        ({"joint_damping_ratio": "x"}, r"joint_damping_ratio must be a number in \(0.0, 1.0\), got 'x'"),
        ({"mount_freq_hz": float("nan")}, "mount_freq_hz must be a positive number"),
        ({"local_freqs_hz": [1.0, 2.0, 3.0]}, "one entry per local mode, got 3 and 2"),
        ({"local_freqs_hz": 5.0}, "local_freqs_hz must be a non-empty sequence"),
        ({"local_modal_mass_kg": [2.0, -4.0]}, r"local_modal_mass_kg\[1\] must be a positive number"),
    ],
)
def test_bad_values_name_themselves(value: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        structure_spec(value, where="X's structure")


@pytest.mark.parametrize(
    "env_id", ["ImpactGym/ImpactProtocol-v0", "ImpactGym/PackItem-v0", "ImpactGym/SingleJointSine-v0"]
)
def test_the_env_builds_its_world_with_it(env_id: str) -> None:
    with gym.make(env_id, structure={"gear_error": False, "link_side_readings": False}) as env:
        env.reset(seed=1)
        st = env.unwrapped.world.structure
        assert not st.gear_error and not st.link_side and not st.mesh_driven
    with gym.make(env_id) as env:  # the defaults: the Panda's (the iiwa's) gears drive the modes, link-side readings
        env.reset(seed=1)
        st = env.unwrapped.world.structure
        assert st.gear_error and st.link_side and st.mesh_driven
    with pytest.raises(ValueError, match="gear_eror"):
        gym.make(env_id, structure={"gear_eror": False})


@pytest.mark.parametrize("bad", [True, 1.0, -1, "3"])
def test_instance_seed_refuses_what_is_not_an_int(bad: object) -> None:
    with pytest.raises(ValueError, match=rf"instance_seed must be None or an int >= 0.*got {bad!r}"):
        structure_spec({"instance_seed": bad})


def _instance(env_id: str, seeds: tuple[int, ...], **kwargs: object) -> list[tuple]:
    """Per episode: the gears' amplitudes and phases and the structural frequency scale."""
    out = []
    with gym.make(env_id, **kwargs) as env:
        for seed in seeds:
            env.reset(seed=seed)
            st = env.unwrapped.world.structure
            out.append((st.mesh_amplitude_rad.copy(), st.mesh_phase_rad.copy(), st.freq_scale))
    return out


def test_instance_seed_is_one_robot_and_none_a_new_one_each_episode() -> None:
    import numpy as np

    from envs.physics.transmission import TRANSMISSIONS

    env_id = "ImpactGym/SingleJointSine-v0"
    fixed = _instance(env_id, (0, 1, 2), structure={"instance_seed": 3})
    unit = np.random.default_rng(3)  # the instance's draws: the frequency scale, then the gears
    scale = float(np.exp(unit.uniform(-StructureSpec().frequency_spread, StructureSpec().frequency_spread)))
    amplitude, phase = TRANSMISSIONS["iiwa"].draw_mesh(unit)
    for a, p, f in fixed:  # every episode: the draws of default_rng(3)
        np.testing.assert_array_equal(a, amplitude)
        np.testing.assert_array_equal(p, phase)
        assert f == scale
    per_episode = _instance(env_id, (0, 1))
    assert not np.array_equal(per_episode[0][1], per_episode[1][1])  # None: a new draw per episode
    assert per_episode[0][2] != per_episode[1][2]
    again = _instance(env_id, (0, 1), structure={"instance_seed": None})
    for (a, p, f), (a2, p2, f2) in zip(per_episode, again, strict=True):
        np.testing.assert_array_equal(a, a2)
        np.testing.assert_array_equal(p, p2)
        assert f == f2
    # the episode's stream advances as with None (draw and discard): everything drawn after is unchanged
    from envs.model.robots import ROBOTS
    from envs.world.structure import Structure

    states = []
    for instance_seed in (None, 3):
        rng = np.random.default_rng(5)
        structure = Structure(StructureSpec(instance_seed=instance_seed), ROBOTS["iiwa"])
        structure.draw_spread(rng)
        structure.reset(rng)
        states.append(rng.bit_generator.state)
    assert states[0] == states[1]

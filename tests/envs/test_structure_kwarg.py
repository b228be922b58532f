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

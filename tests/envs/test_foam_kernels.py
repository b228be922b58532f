"""The foam layer's compiled table reads: the fused read equals the function-by-function one, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from envs.physics.foam import PROFILES, FoamLayer, FoamSpec, _static_force_reference, foam_static_force


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("linear_elastic", [False, True])
def test_the_static_force_reads_the_tables_as_the_separate_functions_do(profile: str, linear_elastic: bool) -> None:
    """Every regime: below the grid, on its nodes, between them, past the tables' end and past the sphere's radius."""
    layer = FoamLayer(FoamSpec(profile=profile), linear_elastic=linear_elastic)
    h, d = layer.params[0], layer.params[3]
    n = layer.tables.shape[1]
    rng = np.random.default_rng(11)
    deltas = np.concatenate(
        [
            [-1e-3, 0.0, 1e-12, h * d, h * (n - 1) * d, h * (n - 1) * d * (1 + 1e-15)],
            h * d * np.arange(0, n, 97),  # on the nodes (as far as the strain's rounding puts them there)
            rng.uniform(0.0, 0.3 * h, 3000),
            rng.uniform(0.0, 2.5 * h, 3000),  # past the tables' end (twice the thickness) and the sphere's radius
        ]
    )
    for delta in deltas:
        new = foam_static_force(delta, layer.params, layer.tables)
        ref = _static_force_reference(delta, layer.params, layer.tables)
        assert new == ref, (profile, delta, new, ref)

"""Shared settings of the fuzz tests: hypothesis profiles with small example counts and no deadline
(making an env costs about 0.3 s, so one env serves a whole module), and the reaction stubs."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from hypothesis import HealthCheck, settings

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "reaction"))  # reaction_stubs

settings.register_profile(
    "fuzz",
    deadline=None,
    max_examples=25,
    suppress_health_check=(HealthCheck.function_scoped_fixture, HealthCheck.too_slow),
    # Under CI the examples are drawn from a fixed seed, so a run is reproducible; locally each run
    # draws new ones (and hypothesis's database replays the failures it has found).
    derandomize=bool(os.environ.get("CI")),
)
settings.load_profile("fuzz")

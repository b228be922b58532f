"""The benchmark, through its main() with tiny settings."""

from __future__ import annotations

import json

import numpy as np

from scripts import benchmark
from scripts.impact_report import dominant_frequency_hz


def test_benchmark_json_has_the_figures(capsys, monkeypatch) -> None:
    monkeypatch.setattr(benchmark, "MATERIAL_NAMES", ("metal",))
    assert benchmark.main(["--json", "--episodes", "1", "--sections", "rtf,materials"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["rtf_impact_protocol"] > 0 and len(out["rtf_episodes"]) == 1
    # The loop with fewer calls in it runs faster: the floor figures bound the env's from above.
    assert out["rtf_pybullet_only"] > out["rtf_pybullet_and_control"] > out["rtf_impact_protocol"]
    # The default episode (foam) spends part of its steps in contact; the arm's PyBullet calls,
    # timed inside the env, are part of every step.
    parts = out["step_breakdown"]
    assert parts["steps"] == 3000 and 0.0 < parts["contact_step_fraction"] < 1.0
    assert 0.0 < parts["pybullet_calls_us_mean"] < parts["step_us_mean"]
    assert min(parts["step_us_in_contact_mean"], parts["step_us_free_mean"]) > 0.0
    metal = out["materials"]["metal"]
    assert metal["contact_duration_s"] > 0 and metal["physics_md_peak_force_n"] == 4400.0


def test_dominant_frequency_of_a_known_ringing() -> None:
    t = np.arange(4000) / 1e4
    acc = np.zeros((4000, 3))
    acc[:, 2] = 9.81
    acc[2000:, 0] += np.exp(-(t[2000:] - 0.2) * 20) * np.sin(2 * np.pi * 430.0 * (t[2000:] - 0.2))
    assert abs(dominant_frequency_hz(acc, 2000) - 430.0) < 3.0

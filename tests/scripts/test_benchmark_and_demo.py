"""The benchmark, through its main() with tiny settings: its JSON's keys and types (never an order of
timings: those are the benchmark's output, and a loaded machine reorders them), and its frequency
estimate against a known ringing."""

from __future__ import annotations

import json
import math

import numpy as np

from envs.measurement import dominant_frequency_hz
from scripts import benchmark


def _positive(x: object) -> bool:
    return isinstance(x, float) and math.isfinite(x) and x > 0.0


def test_benchmark_json_has_the_figures(capsys, monkeypatch) -> None:
    monkeypatch.setattr(benchmark, "MATERIAL_NAMES", ("metal",))
    monkeypatch.setattr(benchmark, "VECTOR_NUM_ENVS", (1, 2))
    assert benchmark.main(["--json", "--episodes", "1", "--sections", "rtf,materials"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("rtf_fraction_of_pybullet_floor", "vector_rtf_aggregate", "vector_fraction_of_pybullet_floor"):
        assert _positive(out[key]), (key, out[key])
    assert out["vector_best_num_envs"] in (1, 2) and set(out["vector_rtf_per_num_envs"]) == {"1", "2"}
    for key in ("rtf_impact_protocol", "rtf_pybullet_only", "rtf_pybullet_and_control", "benchmark_wall_s"):
        assert _positive(out[key]), (key, out[key])
    assert isinstance(out["rtf_episodes"], list) and len(out["rtf_episodes"]) == 1
    assert all(_positive(x) for x in out["rtf_episodes"])
    assert set(out["rtf_per_material"]) == {"none", "metal"} and all(map(_positive, out["rtf_per_material"].values()))
    assert isinstance(out["machine"], dict) and isinstance(out["pinned_core"], (int, type(None)))
    # The default episode (foam) spends part of its steps in contact.
    parts = out["step_breakdown"]
    assert set(parts) == {
        "steps",
        "contact_step_fraction",
        "step_us_mean",
        "step_us_in_contact_mean",
        "step_us_free_mean",
        "pybullet_calls_us_mean",
        "world_step_us_mean",
        "world_step_us_in_contact_mean",
        "world_step_us_free_mean",
        "rest_us_mean",
    }
    assert parts["steps"] == 3000 and 0.0 < parts["contact_step_fraction"] < 1.0
    assert all(_positive(parts[k]) for k in parts if k.endswith("_us_mean"))
    # N arms in one PyBullet world: a rate, a cost per arm and a bit-equality verdict per N.
    arms = out["pybullet_shared_world_num_arms"]
    assert arms == [1, 2, 4, 8] and out["pybullet_shared_world_steps"] > 0
    for key in ("rtf_pybullet_shared_world", "pybullet_shared_world_us_per_arm_step"):
        assert set(out[key]) == {str(n) for n in arms} and all(map(_positive, out[key].values())), key
    equal = out["pybullet_shared_world_arm0_bit_equal"]
    assert set(equal) == {str(n) for n in arms} and all(isinstance(v, bool) for v in equal.values())
    assert equal["2"] is True  # a second scene in the world leaves the first bit for bit
    metal = out["materials"]["metal"]
    assert set(metal) == {
        "contact_duration_s",
        "peak_force_n",
        "episode_peak_force_n",
        "dominant_freq_hz",
        "physics_md_contact_duration_s",
        "physics_md_peak_force_n",
    }
    assert metal["contact_duration_s"] > 0 and metal["physics_md_peak_force_n"] == 4400.0


def test_dominant_frequency_of_a_known_ringing() -> None:
    t = np.arange(4000) / 1e4
    acc = np.zeros((4000, 3))
    acc[:, 2] = 9.81
    acc[2000:, 0] += np.exp(-(t[2000:] - 0.2) * 20) * np.sin(2 * np.pi * 430.0 * (t[2000:] - 0.2))
    assert abs(dominant_frequency_hz(acc, 2000) - 430.0) < 3.0


def test_the_spectrum_section_times_both_detectors_and_their_delays(capsys, monkeypatch) -> None:
    monkeypatch.setattr(benchmark, "MATERIAL_NAMES", ("wood",))  # one material, one episode
    argv = ["--json", "--sections", "spectrum", "--spectrum-cycles", "200", "--delay-episodes", "1"]
    assert benchmark.main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    for prefix in ("spectrum", "default_detector"):
        assert _positive(out[f"{prefix}_cycle_us_mean"]) and out[f"{prefix}_cycles"] == 200
        assert set(out[f"{prefix}_detection_delay_ms"]) == {"wood"}
    # the default detector names a 0.2 m/s wood impact, after its onset
    assert out["default_detector_detected_episodes"] == {"wood": 1}
    assert 0.0 < out["default_detector_detection_delay_ms"]["wood"] < 60.0

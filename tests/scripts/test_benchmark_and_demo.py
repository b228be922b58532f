"""The demo and the benchmark, through their main() with tiny settings."""

from __future__ import annotations

import json

import numpy as np
import pytest

from scripts import benchmark, demo
from scripts.impact_report import dominant_frequency_hz


def test_demo_prints_one_row_per_material(capsys) -> None:
    assert demo.main(["--materials", "metal,none", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    rows = {r["material"]: r for r in out["impacts"]}
    assert rows["metal"]["peak_force_n"] > 500 and rows["metal"]["contact_duration_s"] < 2e-3
    assert rows["none"]["onset_s"] is None and rows["none"]["peak_force_n"] == 0.0
    assert demo.main(["--materials", "foam"]) == 0
    assert "foam" in capsys.readouterr().out
    for bad, message in (
        (["--materials", "glass"], "unknown material 'glass'; allowed"),
        (["--speed", "0.9"], "speed_mps must be in [0.05, 0.45] m/s, got 0.9"),
        (["--materials", ","], "names no material"),
    ):
        with pytest.raises(SystemExit):
            demo.main(bad)
        assert message in capsys.readouterr().err


def test_benchmark_json_has_the_figures(capsys, monkeypatch) -> None:
    monkeypatch.setattr(benchmark, "MATERIAL_NAMES", ("metal",))
    assert benchmark.main(["--json", "--episodes", "1", "--sections", "rtf,materials"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["rtf_impact_protocol"] > 0 and len(out["rtf_episodes"]) == 1
    metal = out["materials"]["metal"]
    assert metal["contact_duration_s"] > 0 and metal["physics_md_peak_force_n"] == 4400.0


def test_dominant_frequency_of_a_known_ringing() -> None:
    t = np.arange(4000) / 1e4
    acc = np.zeros((4000, 3))
    acc[:, 2] = 9.81
    acc[2000:, 0] += np.exp(-(t[2000:] - 0.2) * 20) * np.sin(2 * np.pi * 430.0 * (t[2000:] - 0.2))
    assert abs(dominant_frequency_hz(acc, 2000) - 430.0) < 3.0

"""scripts/evaluate_modal.py end to end on a few samples: the JSON's form and the figure."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def _main():
    spec = importlib.util.spec_from_file_location("evaluate_modal", ROOT / "scripts" / "evaluate_modal.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.main


def test_tiny_protocol_json_and_figure(tmp_path, capsys):
    assert _main()(["--json", "--samples", "16", "--seed", "1", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["split"] == {"samples": 16, "train": 14, "test": 2}
    for part in (out, out["unseen"]):
        assert set(part["detection"]) == {"27-5-1", "27-10-1", "27-6-4-1"}
        assert set(part["isolation"]) == {"27-10-1", "27-5-5-1", "27-10-5-1", "27-15-10-3-1"}
        for table in part["detection"].values():
            assert set(table) == {"no_collision", "collision"}
            assert all(set(row) == {"samples", "predicted", "accuracy"} for row in table.values())
        for by in part["isolation_by_contact"].values():  # every collision sample once, on its contact point
            assert sum(r["samples"] for r in by.values()) == sum(
                r["samples"] for r in part["isolation"]["27-10-1"].values()
            )
            assert all(
                r["part"] in ("link3", "link4-6") and set(r["predicted"]) == {"link3", "link4-6"} for r in by.values()
            )
    assert out["settings"]["taper"] == "rect" and out["settings"]["relative"] == "ratio"
    unseen_rows = sum(r["samples"] for r in out["unseen"]["detection"]["27-6-4-1"].values())
    assert unseen_rows == 16
    assert "Table 5" in out["tables"] and "Table 7" in out["tables"]
    assert set(out["wall_time_s"]) == {"simulation", "training", "total"}
    assert all(out["phenomena"]["checks"].values())
    assert (tmp_path / "section22_phenomena.png").stat().st_size > 10_000


def test_bad_samples_are_refused():
    with pytest.raises(SystemExit):
        _main()(["--samples", "2"])


def test_contact_table_counts_each_point_against_its_part():
    from detection.modal_evaluation import contact_table

    by = contact_table(np.array(["P4", "P1", "P4", "P4"]), np.array([0, 0, 1, 1]))
    assert list(by) == ["P1", "P4"]
    assert by["P1"] == {"samples": 1, "part": "link3", "predicted": {"link3": 1, "link4-6": 0}, "accuracy": 1.0}
    assert by["P4"]["part"] == "link4-6" and by["P4"]["predicted"] == {"link3": 1, "link4-6": 2}
    assert by["P4"]["accuracy"] == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="unknown contact point 'P9'"):
        contact_table(np.array(["P9"]), np.array([0]))
    with pytest.raises(ValueError, match="equal lengths, got 2 and 1"):
        contact_table(np.array(["P1", "P2"]), np.array([0]))


def test_sensor_layouts_name_their_mounts_and_resize_the_inputs():
    from detection.modal_evaluation import J2_SENSOR_ON_LINK2, sensor_layout

    settings, kw, arch = sensor_layout()
    assert kw is None and arch is None and settings.n_channels == 4
    _, kw, arch = sensor_layout(j2_link="link2")
    assert kw["sensors"][0] is J2_SENSOR_ON_LINK2 and [m["link"] for m in kw["sensors"]] == ["link2", "link6"]
    assert arch is None  # the same 27-input features
    settings, kw, arch = sensor_layout(j2_link="link2", joint3_sensor=True)
    assert [m["link"] for m in kw["sensors"]] == ["link2", "link3", "link6"] and settings.n_channels == 7
    assert arch["isolation"][2] == "42-10-5-1" and arch["direction"][1] == "33-10-6-2"
    with pytest.raises(ValueError, match="unknown j2_link 'link3'; allowed: link1, link2"):
        sensor_layout(j2_link="link3")

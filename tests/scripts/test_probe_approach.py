"""scripts.probe_approach through main([...]): one seeded approach onto the packaging insert."""

from __future__ import annotations

import json

import pytest

from scripts import probe_approach


def test_one_vertical_approach_is_counted(capsys) -> None:
    assert probe_approach.main(["--approach", "0,0.2", "--seeds", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    (row,) = out["approaches"]
    assert out["scene"] == "packaging" and row["episodes"] == 1
    assert row["speed_mps"] == pytest.approx(0.2) and row["angle_deg"] == pytest.approx(90.0)
    assert sum(row["first_strategy"].values()) == 1
    (key,) = row["first_strategy"]
    strategy, material = key.split("/")
    assert material in ("foam", "cardboard") and strategy in ("none", "retry", "open_lid", "retract", "stop")
    assert row["retry_rate"] == (1.0 if strategy == "retry" else 0.0)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--approach", "0.2"], "VX,VZ"),
        (["--approach", "0.1,-0.1"], "must descend"),
        (["--approach", "0.5,0.5"], "approach speed"),
        (["--seeds", "0"], "--seeds"),
    ],
)
def test_bad_options_are_refused(argv: list[str], message: str, capsys) -> None:
    with pytest.raises(SystemExit):
        probe_approach.main(argv)
    assert message in capsys.readouterr().err

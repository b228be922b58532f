"""``scripts.crash_test`` / ``envs.datasets.crash``: a dataset run killed with SIGKILL and resumed ends
with every experiment once, readable and bit-identical to an uninterrupted run."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from envs.datasets.crash import crash_test
from envs.datasets.grid import GridSpec
from scripts import crash_test as crash_script

pytestmark = pytest.mark.skipif(not hasattr(__import__("os"), "killpg"), reason="needs POSIX process groups")

GRID = GridSpec(
    materials=("metal",),
    locations=("C2",),
    directions_deg=(90.0,),
    speeds_mps=(0.2,),
    repetitions=2,
    no_collision_repetitions=1,
    episode_s=0.3,
)  # 3 runs


def test_three_kills_on_a_three_run_grid_resume_to_the_reference(tmp_path: Path) -> None:
    report = crash_test(GRID, tmp_path, kills=3, workers=2, seed=3)
    d = report.to_dict()
    assert d["resume_error"] is None, d  # a file damaged by a kill is rebuilt from its parts, never refused
    assert d["experiments"] == 3 and d["kills"] == 3 and d["kills_during_run"] >= 1, d
    assert d["workers_left_behind"] == 0, d  # a parent killed during its workers' start-up leaves none behind
    assert d["present_once"] and d["readable"] and d["complete"], d
    assert d["equal_to_reference"] and d["differing"] == [] and d["leftovers"] == [] and d["ok"], d


def test_the_script_prints_the_report_and_refuses_bad_settings(tmp_path: Path, capsys) -> None:
    out = io.StringIO()
    argv = ["--kills", "0", "--materials", "metal", "--speeds", "0.2", "--repetitions", "1"]
    with contextlib.redirect_stdout(out):
        code = crash_script.main([*argv, "--no-collision-repetitions", "0", "--episode-s", "0.3", "--json"])
    report = json.loads(out.getvalue())
    assert code == 0 and report["ok"] and report["experiments"] == 1 and report["kills"] == 0
    with pytest.raises(SystemExit):
        crash_script.main(["--materials", "glass"])
    assert "glass" in capsys.readouterr().err
    with pytest.raises(ValueError, match="kills"):
        crash_test(GRID, tmp_path, kills=-1)

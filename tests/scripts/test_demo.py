"""The reaction demo through its main() (one scene, no video), its GIF writer, and its option checks."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from reaction.episode import EpisodeTrace
from scripts import demo


def test_the_human_scene_prints_its_row_and_saves_its_figure(capsys, tmp_path) -> None:
    assert demo.main(["--scenes", "human", "--no-video", "--out", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    (row,) = out["rows"]
    assert row["scene"] == "human" and row["material"] in ("lower_arm", "hand")
    assert isinstance(row["detected_class"], str) and row["strategy"] in ("retract", "stop", "retry", "open_lid")
    assert row["onset_time_s"] > 0.4 and row["iso_limit_n"] in (280.0, 320.0) and row["peak_force_n"] > 0.0
    assert isinstance(row["reaction_latency_ms"], float) and row["outcome"] in (
        "stopped",
        "gave up",
        "timeout",
        "error",
    )
    assert row["figure"] == str(tmp_path / "human.png") and (tmp_path / "human.png").stat().st_size > 10_000
    assert row["videos"] == [] and not list(tmp_path.glob("*.gif"))
    assert out["reaction_latency"] == "contact onset to the first strategy's start"


def test_frames_become_a_captioned_gif(tmp_path) -> None:
    frames = [np.full((36, 48, 3), 40 * i, np.uint8) for i in range(3)]
    trace = EpisodeTrace(
        step_time_s=[0.001, 0.041, 0.081],
        detection=[None, "hand", "hand"],
        reaction=[None, "retract: backing_off", "retract: holding"],
        frames=frames,
        frame_time_s=[0.001, 0.041, 0.081],
    )
    (gif, *_) = demo.write_video(trace, "hand", tmp_path / "clip", fps=25.0)
    with Image.open(gif) as image:
        assert gif.suffix == ".gif" and image.n_frames == 3 and image.info["duration"] == 40


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--scenes", "attic"], "unknown scene 'attic'; allowed: packaging, closed_box, human, free"),
        (["--scenes", ","], "--scenes names no scene; allowed: packaging"),
        (["--fps", "0"], "--fps must be in [1, 50], got 0"),
        (["--seed", "-1"], "--seed must be non-negative, got -1"),
        (["--model", "/nonexistent/model.pt"], "no model file at /nonexistent/model.pt"),
    ],
)
def test_bad_options_are_refused_with_the_allowed_values(capsys, argv: list[str], message: str) -> None:
    with pytest.raises(SystemExit) as exc:
        demo.main(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err

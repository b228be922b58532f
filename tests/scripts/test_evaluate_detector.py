"""scripts.evaluate_detector's command line: the contact-event settings it takes."""

from __future__ import annotations

import pytest

from scripts.evaluate_detector import main


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--ring-period-s", "-1"], "ring_period_s"),
        (["--min-gap-s", "-0.5"], "min_gap_s"),
        (["--start-nm", "0"], "start_nm"),
    ],
)
def test_bad_event_settings_are_refused_with_their_name(argv, match, capsys):
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--json"])
    assert exc.value.code == 2
    assert match in capsys.readouterr().err


def test_part_takes_only_the_splits(capsys):
    with pytest.raises(SystemExit):
        main(["--part", "train"])
    assert "invalid choice" in capsys.readouterr().err

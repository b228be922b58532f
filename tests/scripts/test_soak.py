"""``scripts.soak`` / ``detection.soak``: a short soak leaks no PyBullet client and keeps its memory."""

from __future__ import annotations

import contextlib
import io
import json

import pybullet as p
import pytest

from detection.soak import SoakSettings, connected_clients, rss_mb
from scripts import soak as soak_script


def test_connected_clients_counts_a_connection_and_its_release():
    before = connected_clients()
    cid = p.connect(p.DIRECT)
    try:
        assert connected_clients() == before + 1
    finally:
        p.disconnect(cid)
    assert connected_clients() == before


def test_rss_is_read():
    assert 10.0 < rss_mb() < 1e6


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"steps": 0}, "steps"),
        ({"cycles": -1}, "cycles"),
        ({"warmup_fraction": 1.0}, "warmup_fraction"),
        ({"mean_episode_steps": 0.0}, "mean_episode_steps"),
        ({"seed": -1}, "seed"),
    ],
)
def test_settings_refuse_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SoakSettings(**kwargs)


def test_cycles_scale_with_the_steps():
    assert SoakSettings().n_cycles == 1000
    assert SoakSettings(steps=100_000).n_cycles == 100
    assert SoakSettings(steps=10).n_cycles == 1
    assert SoakSettings(steps=10, cycles=0).n_cycles == 0


def test_a_short_soak_leaks_no_client_and_keeps_its_memory():
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = soak_script.main(["--steps", "2000", "--cycles", "4", "--json"])
    report = json.loads(out.getvalue())
    assert rc == 0
    for key in ("steps", "rss_mb_start", "rss_mb_end", "clients_leaked", "wall_s"):
        assert key in report
    assert report["steps"] == 2000 and report["cycles"] == 4 and report["episodes"] >= 2
    assert report["clients_leaked"] == 0 and report["clients_after"] == report["clients_before"]
    assert report["detector_errors"] == 0
    # RSS is this process's own, so other jobs on the machine do not move it; a short soak's warm-up
    # may still load a first specimen or start configuration, hence an absolute bound, not 5 %.
    assert report["rss_mb_end"] - report["rss_mb_start"] < 50.0
    assert report["rss_mb_after_cycles"] - report["rss_mb_end"] < 50.0

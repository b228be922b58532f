"""impactgym-train and evaluate_policy through main([...]): a tiny SAC model trains, resumes from its
checkpoint, exports, and is evaluated (with and without the reaction, beside the scripted agent)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from envs.agents.learning import ApproachGuard, FeaturePolicy
from scripts import evaluate_policy, train_policy

_TINY = ["--net-arch", "8", "--learning-starts", "50", "--batch-size", "32", "--no-progress", "--json"]


def test_train_resume_and_evaluate(tmp_path, capsys) -> None:
    run = tmp_path / "run"
    # The free scene only, cut at 0.3 s (15 agent steps of 20 ms, 300 env steps) so that episodes end.
    args = ["--out", str(run), "--curriculum", "0:free=1", "--episode-s", "free=0.3", "--checkpoint-every", "200"]
    args += [*_TINY, "--n-envs", "2"]
    assert train_policy.main([*args, "--steps", "400"]) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["timesteps"] == 400 and first["worker_seeds"] == [0, 1000]
    assert first["export_max_abs_diff"] < 1e-5  # the exported actor is SB3's deterministic action
    saved = json.loads((run / "run.json").read_text())
    assert saved["seed"] == 0 and saved["curriculum"] == [[0, {"free": 1.0}]]
    assert saved["setup"]["control_dt_s"] == 0.001 and saved["setup"]["agent_step_s"] == 0.02
    checkpoint = run / "checkpoints" / "model_400_steps.zip"
    assert checkpoint.is_file() and (run / "checkpoints" / "model_replay_buffer_400_steps.pkl").is_file()
    assert list((run / "tb").iterdir())  # TensorBoard event files

    assert train_policy.main([*args, "--steps", "600", "--resume", str(checkpoint)]) == 0
    resumed = json.loads(capsys.readouterr().out)
    assert resumed["resumed_at_step"] == 400 and resumed["timesteps"] == 600
    policy = FeaturePolicy.load(run / "policy.npz")
    assert [w.shape for w in policy.weights] == [(8, 6), (3, 8)] and policy.metadata["steps"] == 600
    assert policy.metadata["hold_steps"] == 20 and policy.agent().hold_steps == 20
    assert policy.metadata["speed_limit"] == "norm" == policy.agent().speed_limit == saved["setup"]["speed_limit"]
    assert policy.metadata["approach_guard"] == saved["setup"]["approach_guard"] == ApproachGuard().to_dict()
    rows = evaluate_policy._monitor_rows(run)
    assert len(rows) >= 2 and {"is_success", "scene", "body_peak_force_n", "strategies", "retries"} <= set(rows[0])

    figure = tmp_path / "curve.png"
    code = evaluate_policy.main(
        [
            "--model", str(run / "policy.npz"), "--episodes", "1", "--scenes", "human", "--no-reaction",
            "--curve", str(run), "--figure", str(figure), "--json",
        ]
    )  # fmt: skip
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"policy", "policy_no_reaction", "scripted", "learning_curve", "model"}
    for agent in ("policy", "policy_no_reaction", "scripted"):
        human = out[agent]["scenes"]["human"]
        assert human["episodes"] == 1 and human["success_rate"] is None
        assert isinstance(human["iso_limit_exceeded"], int) and human["mean_peak_human_force_n"] >= 0.0
        assert out[agent]["overall"]["episodes"] == 1 and out[agent]["success_scenes"] is None
    assert figure.is_file() and out["learning_curve"]["steps"] == int(np.sum([int(r["l"]) for r in rows]))


def test_bad_options_are_refused() -> None:
    with pytest.raises(SystemExit):
        train_policy.main(["--out", "x", "--curriculum", "5:free=1"])  # must start at step 0
    with pytest.raises(SystemExit):
        train_policy.main(["--out", "x", "--steps", "0"])
    with pytest.raises(SystemExit):
        evaluate_policy.main(["--scenes", "garden"])

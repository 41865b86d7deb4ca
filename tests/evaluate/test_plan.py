"""`nwm plan-eval` on a tiny random model: baselines, intervals, skips, report files."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from matplotlib.image import imread

from nwm_core.cli import main
from nwm_core.data.samples import EncodedTrajectory
from nwm_core.data.trajectory import compose_pose
from nwm_core.evaluate.protocol import EvalSet
from nwm_core.planning import PlanConfig
from nwm_core.evaluate import plan as plan_eval
from nwm_core.trained_model import load_trained_model

TINY = ["--candidates", "4", "--top-k", "2", "--euler-steps", "1"]


def test_constant_velocity_repeats_the_last_step_in_the_start_frame():
    # last step: 1 m forward then a left quarter turn; repeated, it drives a unit square back to the start
    origin = np.array([2.0, -1.0, 0.7])  # anywhere in odometry: the answer is in the frame of pose[start]
    poses = np.stack([origin, compose_pose(origin, np.array([1.0, 0.0, np.pi / 2]))])
    path = plan_eval.constant_velocity(poses, start=1, steps=4)
    np.testing.assert_allclose(path[:, :2], [[1, 0], [1, 1], [0, 1], [0, 0]], atol=1e-12)
    np.testing.assert_allclose(np.cos(path[:, 2]), np.cos(np.pi / 2 * np.arange(1, 5)), atol=1e-12)


def test_start_indices_need_history_a_previous_pose_and_eight_steps():
    assert plan_eval.start_indices(20, history=4, count=100).tolist() == list(range(3, 12))
    assert plan_eval.start_indices(20, history=4, count=2).tolist() == [3, 11]
    assert plan_eval.start_indices(10, history=1, count=5).tolist() == [1]  # constant velocity needs pose[s-1]
    assert plan_eval.start_indices(11, history=4, count=5).size == 0


def _run(cem, random, episodes) -> plan_eval.DatasetRun:
    run = plan_eval.DatasetRun("d", "go_stanford", episodes=list(episodes), starts=list(range(len(cem))),
                               call_s=[1.0] * len(cem), score_ate_rank_correlation=[0.0] * len(cem))
    for method in plan_eval.METHODS:
        values = cem if method == "cem" else random
        run.metrics[method] = {"ate": list(values), "rpe": list(values), "goal_distance": [0.5] * len(values)}
    return run


def test_paired_interval_sees_a_constant_gain_and_brackets_no_gain():
    rng = np.random.default_rng(0)
    cem = rng.uniform(0.2, 2.0, 40)  # per-start spread far larger than the gain: only pairing resolves it
    episodes = np.repeat(np.arange(8), 5).astype(str)
    gain = plan_eval.summarise(_run(cem, cem + 0.05, episodes))["random_minus_cem_ate"]
    for unit in ("by_start", "by_trajectory"):
        assert gain[unit]["low"] == pytest.approx(0.05) and gain[unit]["high"] == pytest.approx(0.05)
    noise = rng.choice([-0.05, 0.05], 40)
    none = plan_eval.summarise(_run(cem, cem + noise - noise.mean(), episodes))["random_minus_cem_ate"]["by_start"]
    assert none["low"] < 0 < none["high"] and none["mean"] == pytest.approx(0, abs=1e-12)


def test_too_short_trajectories_are_skipped_and_counted(checkpoint):
    trained = load_trained_model(checkpoint)
    c = trained.model.cfg.latent_channels

    def trajectory(name, n):
        poses = np.stack([np.arange(n) * 0.1, np.zeros(n), np.zeros(n)], axis=1)
        return EncodedTrajectory(name, torch.randn(n, c, 16, 16), poses)

    lengths = {"long": 13, "short": 11, "tiny": 3}  # history 4 + 8 steps needs 12
    eval_set = EvalSet("go_stanford", [trajectory(k, n) for k, n in lengths.items()],
                       [np.zeros((n, 64, 64, 3), np.uint8) for n in lengths.values()])
    run = plan_eval.evaluate_set(trained, eval_set, PlanConfig(candidates=3, top_k=2, euler_steps=1), 4, 5,
                                 progress=False)
    assert run.skipped == ["short", "tiny"]
    assert run.episodes == ["long", "long"] and run.starts == [3, 4]
    drawing = run.drawings[0]  # paths, not actions: with one update the best elite is the random-best path
    assert plan_eval.ate(drawing["elites"][0], drawing["truth"]) == run.metrics["random"]["ate"][0]
    summary = plan_eval.summarise(run)
    assert summary["skipped_trajectories"] == {"count": 2, "names": ["short", "tiny"]}
    assert summary["starts"] == 2 and summary["prior"] == "go_stanford"
    # the stand-still history ends at x = 0.3 after steps of 0.1: constant velocity is exact
    assert summary["methods"]["constant_velocity"]["ate"]["mean"] == pytest.approx(0, abs=1e-12)


def test_plan_eval_writes_json_markdown_and_a_png(checkpoint, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(plan_eval, "DEFAULT_GO_STANFORD", tmp_path / "absent")
    out = tmp_path / "out"
    argv = ["plan-eval", "--checkpoint", checkpoint, "--synthetic", "2", "--synthetic-steps", "14",
            "--starts-per-trajectory", "2", "--out", str(out), *TINY]
    assert main(argv) == 0
    assert "skipping go_stanford" in capsys.readouterr().out
    report = json.loads((out / "plan_eval.json").read_text())
    assert set(report) == {"model", "settings", "datasets", "macro", "skipped_datasets"}
    assert "go_stanford" in report["skipped_datasets"] and list(report["datasets"]) == ["synthetic"]
    d = report["datasets"]["synthetic"]
    assert (d["trajectories"], d["starts"], d["prior"]) == (2, 4, "synthetic")
    assert set(d["methods"]) == set(plan_eval.METHODS)
    assert set(d["methods"]["cem"]) == {"ate", "rpe", "final", "goal_distance"}
    assert (set(d["methods"]["constant_velocity"]) == set(d["methods"]["unscored_mean"])
            == {"ate", "rpe", "final"})  # no goal read
    assert all(0 <= d["methods"][m]["final"]["low"] <= d["methods"][m]["final"]["mean"] for m in plan_eval.METHODS)
    for gain in ("random_minus_cem_ate", "constant_velocity_minus_cem_ate", "unscored_mean_minus_cem_ate"):
        for unit in ("by_start", "by_trajectory"):
            assert d[gain][unit]["low"] <= d[gain][unit]["mean"] <= d[gain][unit]["high"]
    assert len(d["per_start"]) == 4 and d["per_start"][0]["trajectory"] == "synth_920000"
    assert report["macro"]["cem"]["ate"] == d["methods"]["cem"]["ate"]["mean"]
    assert report["settings"]["euler_steps"] == 1 and report["settings"]["history"] == 4
    assert imread(out / d["plot"]["file"]).shape[1] > imread(out / d["plot"]["file"]).shape[0]  # goal panels beside
    assert "| synthetic | 4 (2) |" in (out / "plan_eval.md").read_text()


def test_the_tuning_split_plans_in_worlds_of_its_own_and_no_real_data(checkpoint, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["plan-eval", "--checkpoint", checkpoint, "--split", "tuning", "--synthetic", "1", "--synthetic-steps",
            "14", "--starts-per-trajectory", "1", "--motion-prior-weight", "0.5", "--hide-unseen", "--out", str(out),
            *TINY]
    assert main(argv) == 0
    assert "tuning split is synthetic only" in capsys.readouterr().out
    report = json.loads((out / "plan_eval.json").read_text())
    assert report["settings"]["split"] == "tuning" and list(report["datasets"]) == ["synthetic"]
    assert report["settings"]["motion_prior_weight"] == 0.5 and report["settings"]["hide_unseen"] is True
    assert "motion prior weight 0.5, hidden unseen columns" in (out / "plan_eval.md").read_text()
    assert report["datasets"]["synthetic"]["per_start"][0]["trajectory"] == "synth_960000"


def test_a_real_trajectory_too_short_for_any_start_is_an_error(checkpoint, shared_data, tmp_path, capsys):
    argv = ["plan-eval", "--checkpoint", checkpoint, "--datasets", "go_stanford",
            "--go-stanford", str(shared_data / "go_stanford" / "no1vc_10_0"), "--out", str(tmp_path), *TINY]
    assert main(argv) == 2
    assert "no start to plan from: go_stanford: all 1 trajectories shorter than" in capsys.readouterr().err


@pytest.mark.parametrize("flags, message", [(["--datasets", "recon"], "unknown recon"),
                                            (["--go-stanford", "/nonexistent"], "/nonexistent: not found"),
                                            (["--motion-prior-weight", "-1"], "motion_prior_weight must be finite")])
def test_bad_flags_end_in_one_line(checkpoint, tmp_path, capsys, flags, message):
    assert main(["plan-eval", "--checkpoint", checkpoint, "--out", str(tmp_path), *flags]) == 2
    assert message in capsys.readouterr().err


def test_rank_correlation_is_spearman():
    a = np.array([0.1, 0.5, 0.3, 0.9])
    assert plan_eval.rank_correlation(a, a**3) == pytest.approx(1)
    assert plan_eval.rank_correlation(a, -a) == pytest.approx(-1)
    assert plan_eval.rank_correlation(a, np.array([1.0, 2.0, 4.0, 3.0])) == pytest.approx(0.4)

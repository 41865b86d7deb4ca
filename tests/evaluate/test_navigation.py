"""`nwm nav-eval`: episodes, metrics, the report, pictures, and resuming."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from dataclasses import replace

from nwm_core.cli import main
from nwm_core.data.splits import NAV_SEED, NAV_TUNING_SEED
from nwm_core.evaluate.navigation import (
    SPLITS, ConstantVelocity, NavSettings, Oracle, make_policy, paired_with, run_episode, summarise,
)
from nwm_core.sim.robot import Limits
from nwm_core.sim.tasks import navigation_task
from nwm_core.planning.learned_distance import load_goal_distance
from nwm_core.trained_model import load_trained_model


def test_oracle_and_constant_velocity_episodes_score_as_defined():
    world, task = navigation_task(940_001)
    settings = NavSettings(time_limit_s=10.0)
    oracle = run_episode(world, task, Oracle(task, Limits()), settings, "oracle")
    assert oracle["success"] and oracle["reached"] and oracle["arrived"] and oracle["collisions"] == 0
    assert oracle["spl"] == pytest.approx(task.shortest_m / max(oracle["path_m"], task.shortest_m))
    assert 0 < oracle["time_to_goal_s"] <= oracle["duration_s"] < settings.time_limit_s
    np.testing.assert_allclose(oracle["poses"][0], task.start, atol=1e-4)

    constant = run_episode(world, task, ConstantVelocity(), settings, "constant_velocity")
    assert not constant["success"] and constant["spl"] == 0.0 and not constant["arrived"]
    assert constant["duration_s"] == pytest.approx(settings.time_limit_s)
    assert constant["path_m"] > 0  # it starts moving at START_SPEED


def test_summary_pairs_cem_with_each_baseline_by_episode():
    records = [{"method": m, "seed": s, "success": ok, "reached": ok, "spl": 0.5 * ok,
                "time_to_goal_s": 3.0 if ok else None, "collisions": 0, "final_m": 1.0, "plan_calls": 1, "plan_s": 0.1}
               for s in range(4) for m, ok in (("cem", s < 3), ("random", s < 1))]
    summary = summarise(records, ["cem", "random"])
    assert summary["methods"]["cem"]["success"]["mean"] == 0.75
    assert summary["methods"]["random"]["time_to_goal_s"]["n"] == 1  # over reached episodes only
    assert summary["paired"]["cem_minus_random"]["success"]["mean"] == pytest.approx(0.5)
    assert summary["methods"]["cem"]["rejoin_share"] == 0.0  # records without rejoin_plans (goal tasks) made none
    for r in records:  # route repeats count their plans back to the taught path
        r["rejoin_plans"] = int(r["method"] == "cem" and r["seed"] < 2)
    assert summarise(records, ["cem", "random"])["methods"]["cem"]["rejoin_share"] == pytest.approx(0.5)


def test_paired_with_another_folder_subtracts_its_episodes_of_the_same_method(tmp_path):
    def record(method, seed, ok):
        return {"method": method, "seed": seed, "success": ok, "spl": 0.8 * ok}
    ours = [record("cem", s, s < 3) for s in range(4)] + [record("oracle", s, True) for s in range(4)]
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in
                                                     [record("cem", s, s < 1) for s in range(3)]  # seeds 0-2 only
                                                     + [record("oracle", s, True) for s in range(4)]))
    paired = paired_with(ours, tmp_path)["methods"]
    assert paired["cem"]["episodes"] == 3 and paired["cem"]["success"]["mean"] == pytest.approx(2 / 3)
    assert paired["cem"]["spl"]["mean"] == pytest.approx(0.8 * 2 / 3) and paired["oracle"]["success"]["mean"] == 0.0


def test_nav_eval_writes_report_and_pictures_and_resumes(tmp_path, checkpoint, capsys):
    out = tmp_path / "nav"
    argv = ["nav-eval", "--checkpoint", checkpoint, "--episodes", "1", "--time-limit", "8", "--candidates", "4",
            "--top-k", "2", "--stop-margin", "2", "--stop-threshold", "-1", "--out", str(out)]
    assert main(argv) == 0
    report = json.loads((out / "nav_eval.json").read_text())
    # --predictions both (the default): CEM with the model and CEM with the renderer's true views, side by side
    assert set(report["summary"]["methods"]) == {"cem", "cem_truth", "random", "constant_velocity", "oracle"}
    assert "| CEM, true predictions | 1 |" in (out / "nav_eval.md").read_text()
    assert report["summary"]["methods"]["oracle"]["success"]["mean"] == 1.0
    assert report["tasks"][0]["seed"] == 940_000 and "| oracle | 1 |" in (out / "nav_eval.md").read_text()
    assert (out / "episode_940000.png").stat().st_size > 0 and (out / "episode_940000_cem.gif").stat().st_size > 0
    cem = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    assert cem["method"] == "cem" and cem["plan_calls"] == 8 and not cem["arrived"]  # a plan a second, no stop

    capsys.readouterr()
    assert main(argv) == 0  # resumed: nothing left to run
    assert "0 to run (5 already" in capsys.readouterr().out
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 5

    assert main(argv[:-2] + ["--replan-period", "2", "--out", str(out)]) == 2
    assert "other settings (settings)" in capsys.readouterr().err


def test_planners_arrive_when_the_view_is_the_goal_and_tuning_has_its_own_seeds(tmp_path, checkpoint):
    world, task = navigation_task(940_000)
    at_goal = replace(task, start=task.goal.copy())  # the first view is the goal image: goal score 0
    settings = NavSettings(time_limit_s=4.0, candidates=4, top_k=2, stop_threshold=1e-6)
    trained = load_trained_model(checkpoint)
    for method in ("cem", "cem_truth", "random"):
        record = run_episode(world, at_goal, make_policy(method, world, at_goal, settings, trained), settings, method)
        assert record["arrived"] and record["plan_calls"] == 1 and record["path_m"] == 0.0, method
        assert record["success"] and record["stop_reason"] == "view"

    assert SPLITS == {"test": NAV_SEED, "tuning": NAV_TUNING_SEED} and NAV_TUNING_SEED >= NAV_SEED + 10_000
    out = tmp_path / "tune"
    assert main(["nav-eval", "--split", "tuning", "--episodes", "1", "--methods", "oracle", "--out", str(out)]) == 0
    report = json.loads((out / "nav_eval.json").read_text())
    assert report["split"] == "tuning" and report["tasks"][0]["seed"] == NAV_TUNING_SEED
    assert f"1 tuning episodes (seeds {NAV_TUNING_SEED}+), goals 2-6 m" in (out / "nav_eval.md").read_text()

    near = tmp_path / "near"  # subgoal-sized tasks: their own folder, each goal 1-2 m from its start
    assert main(["nav-eval", "--split", "tuning", "--episodes", "3", "--methods", "oracle", "--goal-range", "1", "2",
                 "--out", str(near)]) == 0
    report = json.loads((near / "nav_eval.json").read_text())
    offsets = [np.linalg.norm(np.subtract(t["goal"][:2], t["start"][:2])) for t in report["tasks"]]
    assert report["goal_range_m"] == [1.0, 2.0] and all(1.0 <= m <= 2.0 for m in offsets), offsets
    assert "goals 1-2 m from the start" in (near / "nav_eval.md").read_text()
    assert main(["nav-eval", "--split", "tuning", "--episodes", "1", "--methods", "oracle", "--out", str(near)]) == 2
    assert main(["nav-eval", "--methods", "oracle", "--goal-range", "2", "1", "--out", str(tmp_path / "x")]) == 2


def test_cem_with_the_scan_filter_and_the_learned_distance_runs_and_counts_what_it_dropped(tmp_path, checkpoint):
    from nwm_core.planning.learned_distance import DistanceConfig, GoalDistance

    torch.manual_seed(0)
    trained = load_trained_model(checkpoint)
    GoalDistance(DistanceConfig(channels=trained.representation.channels, width=8, arrival_m=0.0,
                                representation=trained.representation_name)).save(tmp_path / "d")
    world, task = navigation_task(940_005)  # around a corner: walls near the start
    settings = NavSettings(time_limit_s=3.0, candidates=16, top_k=2, goal_score="learned", scan=True)
    distance = load_goal_distance(tmp_path / "d")
    for method in ("cem", "cem_truth"):
        policy = make_policy(method, world, task, settings, trained, distance)
        assert policy.view.threshold == 0.0  # the goal distance's own calibrated arrival threshold
        record = run_episode(world, task, policy, settings, method)
        assert record["plan_calls"] == 3 and record["collisions"] == 0
        assert record["unsafe_candidates"] >= 0 and np.isfinite(policy.view.score)
    out = tmp_path / "nav"
    argv = ["nav-eval", "--checkpoint", checkpoint, "--episodes", "1", "--time-limit", "2", "--candidates", "4",
            "--top-k", "2", "--methods", "cem", "--predictions", "truth", "--goal-score", "learned", "--goal-distance",
            str(tmp_path / "d"), "--scan", "--out", str(out)]
    assert main(argv) == 0
    report = json.loads((out / "nav_eval.json").read_text())
    assert set(report["summary"]["methods"]) == {"cem_truth"}
    assert report["settings"]["scan"] and report["settings"]["goal_score"] == "learned"
    assert "goal_distance_sha256" in json.loads((out / "settings.json").read_text())


def test_the_search_with_the_true_distance_arrives_and_random_ranks_keep_their_samples(checkpoint):
    """The search's own ceiling: CEM's samples ranked by the true metres to go drive an in-view episode home, and a
    corner episode without a collision with the scan filter; the same samples ranked at random do not arrive."""
    trained = load_trained_model(checkpoint)
    settings = NavSettings(time_limit_s=20.0, scan=True)
    for seed in (950_000, 950_002):  # the goal in view; around a corner
        world, task = navigation_task(seed)
        record = run_episode(world, task, make_policy("cem_true_distance", world, task, settings, trained),
                             settings, "cem_true_distance")
        assert record["success"] and record["stop_reason"] == "view" and record["collisions"] == 0, seed
    world, task = navigation_task(950_000)
    blind = replace(settings, scan=False)
    record = run_episode(world, task, make_policy("random", world, task, blind, trained), blind, "random")
    assert not record["success"]


def test_shards_split_the_episodes_and_the_unsharded_command_reports_them_all(tmp_path, capsys):
    out = tmp_path / "nav"
    argv = ["nav-eval", "--methods", "oracle", "--episodes", "3", "--time-limit", "5", "--out", str(out)]
    assert main(argv + ["--shard", "1/2"]) == 0
    assert "shard 1/2 done" in capsys.readouterr().out and not (out / "nav_eval.json").exists()
    first = [json.loads(line)["seed"] for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert first == [NAV_SEED + 1]  # index 1 of 0, 1, 2
    assert main(argv + ["--shard", "0/2"]) == 0
    seeds = sorted(json.loads(line)["seed"] for line in (out / "episodes.jsonl").read_text().splitlines())
    assert seeds == [NAV_SEED, NAV_SEED + 1, NAV_SEED + 2]
    assert main(argv) == 0 and "0 to run (3 already in" in capsys.readouterr().out
    assert json.loads((out / "nav_eval.json").read_text())["summary"]["methods"]["oracle"]["episodes"] == 3
    assert (out / "episode_940002.png").is_file()
    with pytest.raises(SystemExit):
        main(argv + ["--shard", "2/2"])
    assert "needs 0 <= I < N" in capsys.readouterr().err

"""`nwm score-eval`: views along a path, and the per-goal statistics of a score against the distance to go."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nwm_core.cli import main
from nwm_core.evaluate.goal_score import CANDIDATES, candidate_endpoints, candidate_stats, goal_stats, path_views


def test_path_views_walk_the_polyline_facing_along_it():
    waypoints = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    poses, remaining = path_views(waypoints, spacing=0.5)
    np.testing.assert_allclose(poses[:, :2], [[0, 0], [0.5, 0], [1, 0], [1, 0.5]], atol=1e-12)
    np.testing.assert_allclose(poses[:, 2], [0, 0, np.pi / 2, np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(remaining, [2.0, 1.5, 1.0, 0.5])


def test_goal_stats_reward_a_score_that_falls_with_the_distance_only():
    remaining = np.arange(10.0, 0.0, -1.0)
    assert goal_stats(remaining * 2, remaining, 1) == {"spearman": pytest.approx(1.0), "monotonic": 1.0}
    flat_then_wrong = np.r_[np.ones(5), np.arange(2.0, 7.0)]  # flat far away, rising near the goal
    stats = goal_stats(flat_then_wrong, remaining, 1)
    assert stats["spearman"] < 0 and stats["monotonic"] == 0.0


def test_candidate_stats_score_the_pick_against_the_nearest_candidate():
    metres = np.array([3.0, 1.0, 2.0, 4.0])
    perfect = candidate_stats(metres * 10, metres, random_pick=2)
    assert perfect["spearman"] == pytest.approx(1.0) and perfect["regret_m"] == 0.0
    backwards = candidate_stats(-metres, metres, random_pick=2)
    assert backwards["spearman"] == pytest.approx(-1.0) and backwards["regret_m"] == 3.0
    assert perfect["random_regret_m"] == backwards["random_regret_m"] == 1.0


def test_candidate_endpoints_are_cem_first_round_draws_on_free_ground():
    import torch

    from nwm_core.data.synth.paths import is_free
    from nwm_core.sim.robot import ROBOT_RADIUS
    from nwm_core.sim.tasks import navigation_task

    world, task = navigation_task(950000)
    ends = candidate_endpoints(world, task.start, torch.Generator().manual_seed(0))
    assert 8 <= len(ends) <= CANDIDATES and all(is_free(world, e[:2], ROBOT_RADIUS) for e in ends)
    reach = np.linalg.norm(ends[:, :2] - task.start[:2], axis=1)
    assert reach.max() < 2.5 and np.ptp(reach) > 0.3  # 2 s of driving, at different speeds


def test_score_eval_reports_the_cosine_on_held_out_worlds(tmp_path):
    out = tmp_path / "score"
    assert main(["score-eval", "--tasks", "2", "--datasets", "synthetic", "--scores", "cosine", "--out",
                 str(out)]) == 0
    report = json.loads((out / "score_eval.json").read_text())
    cosine = report["summary"]["synthetic"]["cosine"]
    assert cosine["goals"] == 2 and -1 <= cosine["spearman"]["mean"] <= 1
    assert report["thresholds"]["cosine"] == 0.04
    assert "| synthetic | cosine | 2 |" in (out / "score_eval.md").read_text()
    ranked = report["candidates"]["cosine"]  # one pose's candidates, as CEM ranks them
    assert ranked["goals"] == 2 and ranked["poses"] >= 2 and -1 <= ranked["spearman"]["mean"] <= 1
    assert 0 <= ranked["regret_m"]["mean"] and 0 <= ranked["random_regret_m"]["mean"]
    assert "| cosine | 2 |" in (out / "score_eval.md").read_text()

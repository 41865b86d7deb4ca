"""ViewArrival: the stop rule of goal-image navigation."""

import numpy as np
import pytest
import torch

from nwm_core.planning.arrival import STOP_THRESHOLD, ViewArrival, default_threshold
from nwm_core.planning.cem import PlanConfig, goal_scorer
from nwm_core.planning.learned_distance import DistanceConfig, GoalDistance


def test_view_arrival_scores_the_view_by_the_pooled_goal_score():
    def encode(rgb):  # (N, 16, 16, 3) uint8 -> (N, 3, 16, 16), a stand-in for a representation
        return torch.from_numpy(rgb).float().permute(0, 3, 1, 2) + 1.0

    rng = np.random.default_rng(0)
    goal, other = rng.integers(0, 256, (2, 16, 16, 3), dtype=np.uint8)
    view = ViewArrival(encode, goal, threshold=1e-6, score=goal_scorer(PlanConfig()))
    assert not view.arrived  # no view yet
    assert view.observe(other) > 1e-3 and not view.arrived
    assert view.observe(goal) == pytest.approx(0.0, abs=1e-6) and view.arrived


def test_each_goal_score_arrives_by_its_own_calibrated_threshold():
    assert default_threshold("cosine") == STOP_THRESHOLD
    distance = GoalDistance(DistanceConfig(arrival_m=0.27))
    assert default_threshold("learned", distance) == 0.27
    with pytest.raises(ValueError, match="goal distance"):
        default_threshold("learned")


def test_view_arrival_by_the_learned_distance_reads_metres():
    def encode(rgb):
        return torch.from_numpy(rgb).float().permute(0, 3, 1, 2)

    metres = {0: 2.0, 1: 0.2}  # a stand-in distance: the view's first pixel says how far it is

    def distance(z, g):
        return torch.tensor([metres[int(v)] for v in z[:, 0, 0, 0]])

    view = ViewArrival(encode, np.zeros((16, 16, 3), np.uint8), 0.3, goal_scorer(PlanConfig(goal_score="learned"),
                                                                                 distance))
    assert view.observe(np.zeros((16, 16, 3), np.uint8)) == pytest.approx(2.0) and not view.arrived
    assert view.observe(np.ones((16, 16, 3), np.uint8)) == pytest.approx(0.2) and view.arrived

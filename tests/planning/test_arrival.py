"""ViewArrival: the stop rule of goal-image navigation."""

import numpy as np
import pytest
import torch

from nwm_core.planning.arrival import ViewArrival


def test_view_arrival_scores_the_view_by_the_pooled_goal_score():
    def encode(rgb):  # (N, 16, 16, 3) uint8 -> (N, 3, 16, 16), a stand-in for a representation
        return torch.from_numpy(rgb).float().permute(0, 3, 1, 2) + 1.0

    rng = np.random.default_rng(0)
    goal, other = rng.integers(0, 256, (2, 16, 16, 3), dtype=np.uint8)
    view = ViewArrival(encode, goal, threshold=1e-6)
    assert not view.arrived  # no view yet
    assert view.observe(other) > 1e-3 and not view.arrived
    assert view.observe(goal) == pytest.approx(0.0, abs=1e-6) and view.arrived

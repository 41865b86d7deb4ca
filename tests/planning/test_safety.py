"""planning.safety: scan returns, swept footprints, and the candidates CEM may keep."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nwm_core.data.trajectory import arc_action, compose_pose
from nwm_core.errors import RequestError
from nwm_core.planning.safety import safe_candidates, scan_points, swept_positions
from nwm_core.sim.follower import plan_twists


def test_scan_points_drop_no_returns_and_readings_outside_the_limits():
    ranges = np.array([1.0, np.inf, 0.01, np.nan, 2.0, 9.0])
    points = scan_points(ranges, angle_min=0.0, angle_increment=np.pi / 2, range_min=0.05, range_max=8.0)
    # kept: beam 0 (1 m straight ahead) and beam 4 (2 m at 2 pi: straight ahead again)
    np.testing.assert_allclose(points, [[1.0, 0.0], [2.0, 0.0]], atol=1e-9)
    left = scan_points(np.array([1.5]), np.pi / 2, 0.1, 0.05, 8.0)  # REP-103: +y is left
    np.testing.assert_allclose(left, [[0.0, 1.5]], atol=1e-9)


@pytest.mark.parametrize("limits", [(0.5, 0.1), (-1.0, 5.0), (0.0, np.inf)])
def test_scan_points_refuse_bad_range_limits(limits):
    with pytest.raises(RequestError, match="range"):
        scan_points(np.ones(3), 0.0, 0.1, *limits)


def test_swept_positions_follow_the_arcs_the_follower_drives():
    actions = torch.tensor([[[0.2, 0.02, 0.2]] * 8, [[0.25, 0.0, 0.0]] * 8, [[-0.1, 0.0, -0.3]] * 8])
    swept = swept_positions(actions, substeps=4)
    assert swept.shape == (3, 32, 2)
    for row, steps in zip(swept, actions.numpy()):
        pose = np.zeros(3)
        for k, (speed, yaw_rate) in enumerate(plan_twists(steps)):
            quarter = compose_pose(pose, arc_action(speed, yaw_rate, 0.25 / 4))  # the first of four sub-poses
            np.testing.assert_allclose(row[4 * k].numpy(), quarter[:2], atol=1e-6)
            pose = compose_pose(pose, arc_action(speed, yaw_rate, 0.25))
            np.testing.assert_allclose(row[4 * k + 3].numpy(), pose[:2], atol=1e-6)


def test_a_candidate_into_a_wall_is_unsafe_and_standing_still_or_backing_off_is_safe():
    wall = np.stack([np.full(41, 1.0), np.linspace(-1, 1, 41)], axis=-1)  # a wall 1 m ahead
    forward = torch.tensor([[0.2, 0.0, 0.0]] * 8)  # 1.6 m straight on: through the wall
    short = torch.tensor([[0.05, 0.0, 0.0]] * 8)  # 0.4 m on: stops 0.6 m short, clear at 0.4
    still, back = torch.zeros(8, 3), torch.tensor([[-0.05, 0.0, 0.0]] * 8)
    safe = safe_candidates(torch.stack([forward, short, still, back]), wall, clearance=0.4)
    assert safe.tolist() == [False, True, True, True]
    # already too close (0.3 m from a wall, clearance 0.4): only moves that do not get nearer stay allowed
    near = wall - [0.7, 0.0]
    safe = safe_candidates(torch.stack([short, still, back]), near, clearance=0.4)
    assert safe.tolist() == [False, True, True]
    assert safe_candidates(forward[None], np.zeros((0, 2)), 0.4).tolist() == [True]  # no returns: nothing to avoid
    with pytest.raises(RequestError, match="clearance"):
        safe_candidates(forward[None], wall, clearance=-0.1)

"""`route.tracker.RouteTracker`: views localise among a route's nodes, odometry gates progress, lost and arrival."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nwm_core.errors import RequestError
from nwm_core.planning.scoring import goal_distance
from nwm_core.route.tracker import RouteTracker, TrackerConfig


@pytest.fixture
def nodes() -> torch.Tensor:
    return torch.randn(6, 4, 16, 16, generator=torch.Generator().manual_seed(0))  # one node a metre


def test_a_view_of_a_node_ahead_is_placed_there_once_odometry_says_it_can_be(nodes):
    tracker = RouteTracker(nodes, goal_distance, TrackerConfig(window_ahead=3, lookahead=2), start=0)
    held = tracker.update(nodes[3], driven_m=0.2)  # looks like node 3, but only 0.2 m driven: still at node 0
    assert (held.node, held.subgoal) == (0, 2)
    assert tracker.update(nodes[3], driven_m=0.2).node == 0  # 0.4 m: node 1 is still more than half a metre on
    moved = tracker.update(nodes[1], driven_m=0.2)  # 0.6 m: node 1 is within reach, and the view is node 1
    assert (moved.node, moved.subgoal, moved.score) == (1, 3, pytest.approx(0.0, abs=1e-6))
    assert tracker.update(nodes[3], driven_m=3.0).node == 3  # odometry allows the whole window: the view decides
    assert tracker.update(nodes[0], driven_m=0.0).node == 3  # no going back (window_back 0)
    assert RouteTracker(nodes, goal_distance, start=0).update(nodes[2], driven_m=None).node == 2  # no odometry


def test_localise_compares_the_first_view_with_every_node_and_the_goal_bounds_the_route(nodes):
    tracker = RouteTracker(nodes, goal_distance, TrackerConfig(lookahead=2), goal=4)
    first = tracker.update(nodes[4])
    assert (first.node, first.subgoal) == (4, 4) and first.arrived  # at the goal node, and its view
    assert RouteTracker(nodes, goal_distance).update(nodes[5]).node == 5  # default goal: the last node
    with pytest.raises(RequestError, match="goal node 6"):
        RouteTracker(nodes, goal_distance, goal=6)
    with pytest.raises(RequestError, match="start node 5"):
        RouteTracker(nodes, goal_distance, start=5, goal=4)


def test_lost_takes_views_in_a_row_and_one_view_on_the_route_resets_it(nodes):
    config = TrackerConfig(lost_score=0.5, lost_views=3)
    tracker = RouteTracker(nodes, goal_distance, config, start=0)
    away = -nodes[0]  # 1 - cos = 2 against node 0
    assert [tracker.update(away, 0.0).lost for _ in range(2)] == [False, False]
    assert tracker.update(nodes[0], 0.0).lost is False  # back on the route: the count starts again
    assert [tracker.update(away, 0.0).lost for _ in range(3)] == [False, False, True]
    assert tracker.node == 0  # off-route views never move the robot along the route


def test_arrival_needs_the_goal_node_and_a_view_within_the_threshold(nodes):
    tracker = RouteTracker(nodes, goal_distance, TrackerConfig(arrival_score=0.04), start=4)
    near = nodes[5] + 0.05 * torch.randn(nodes[5].shape, generator=torch.Generator().manual_seed(1))
    assert float(goal_distance(near[None], nodes[5])[0]) < 0.04
    assert not tracker.update(near, driven_m=0.1).arrived  # node 5 not yet reachable by odometry
    at = tracker.update(near, driven_m=1.0)
    assert at.node == 5 and at.arrived
    far = RouteTracker(nodes, goal_distance, TrackerConfig(arrival_score=1e-6), start=5).update(near, 0.0)
    assert far.node == 5 and not far.arrived


def test_tracker_settings_are_checked():
    with pytest.raises(RequestError, match="lookahead"):
        TrackerConfig(lookahead=0)
    with pytest.raises(RequestError):
        TrackerConfig(lost_views=0)
    assert np.isfinite(TrackerConfig().lost_score)

"""`route.tracker.RouteTracker`: views localise among a route's nodes, odometry gates progress, lost and arrival."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from nwm_core.data.trajectory import compose_pose, relative_pose
from nwm_core.errors import RequestError
from nwm_core.planning.scoring import goal_distance
from nwm_core.evaluate.navigation import NavSettings
from nwm_core.route.teach import simulated_scan_points, teach_route
from nwm_core.route.tracker import RouteTracker, TrackerConfig
from nwm_core.sim.tasks import route_task


@pytest.fixture
def nodes() -> torch.Tensor:
    return torch.randn(6, 4, 16, 16, generator=torch.Generator().manual_seed(0))  # one node a metre


POSES = np.array([[float(i), 0.0, 0.0] for i in range(6)])  # a straight route, a node every metre along x


@pytest.fixture(scope="module")
def taught():
    """(world, route, node latents): a route the oracle taught in tuning world 950003, with its scans."""
    world, task = route_task(950_003)
    route = teach_route(world, task, NavSettings().camera, "none")
    return world, route, torch.randn(len(route), 4, 16, 16, generator=torch.Generator().manual_seed(0))


def held_at_start(config: TrackerConfig, world, route, nodes) -> RouteTracker:
    """A scan-holding tracker on `route`, fed the start node's view, pose and scan."""
    tracker = RouteTracker(nodes, goal_distance, config, start=0, node_poses=route.poses, node_scans=route.scans)
    tracker.update(nodes[0], route.poses[0], simulated_scan_points(world, route.poses[0]))
    return tracker


def test_odometry_says_where_on_the_route_the_robot_is_and_the_view_chooses_among_the_nodes_beside_it(nodes):
    tracker = RouteTracker(nodes, goal_distance, TrackerConfig(window_ahead=3, lookahead=1), start=0, node_poses=POSES)
    odometry = np.array([5.0, 5.0, np.pi / 2])  # another odometry frame: the robot faces +y there, node 0's +x here
    assert tracker.update(nodes[0], odometry).node == 0
    assert tracker.window().tolist() == [0, 1]  # at node 0 by dead reckoning: it and the next are candidates
    moved = tracker.update(nodes[1], odometry + [0.0, 0.6, 0.0])  # 0.6 m on along the robot's heading
    assert (moved.node, moved.subgoal, moved.score) == (1, 2, pytest.approx(0.0, abs=1e-6))
    assert tracker.update(nodes[3], odometry + [0.0, 3.6, 0.0]).node == 3  # 3.6 m on: nodes 3-5 are candidates
    assert tracker.window().tolist() == [3, 4, 5]  # nearest by odometry: node 4, and one either side
    assert tracker.update(nodes[0], odometry + [0.0, 3.6, 0.0]).node in (3, 4)  # a view of node 0 cannot go back
    sideways = RouteTracker(nodes, goal_distance, start=0, node_poses=POSES)
    sideways.update(nodes[0], odometry)
    sideways.update(nodes[0], odometry + [3.0, 0.0, 0.0])  # 3 m to the robot's right: no node ahead comes nearer
    assert sideways.window().tolist() == [0, 1]
    assert RouteTracker(nodes, goal_distance, start=0).update(nodes[2]).node == 2  # no odometry: the window alone


def test_without_node_poses_the_distance_driven_carries_progress(nodes):
    tracker = RouteTracker(nodes, goal_distance, TrackerConfig(window_ahead=3), start=0)  # an inline route
    tracker.update(nodes[0], np.zeros(3))
    tracker.update(nodes[0], np.array([0.4, 0.0, 0.0]))
    assert tracker.window().tolist() == [0, 1]  # 0.4 m driven: nearest node 0
    assert tracker.update(nodes[1], np.array([0.6, 0.0, 0.0])).node == 1
    tracker.update(nodes[1], np.array([0.6, 1.5, 0.0]))  # 2.1 m driven, in any direction
    assert tracker.window().tolist() == [1, 2, 3]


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
    assert [tracker.update(away).lost for _ in range(2)] == [False, False]
    assert tracker.update(nodes[0]).lost is False  # back on the route: the count starts again
    assert [tracker.update(away).lost for _ in range(3)] == [False, False, True]
    assert tracker.node == 0  # off-route views never move the robot along the route


def test_arrival_needs_the_goal_node_and_a_view_within_the_threshold(nodes):
    tracker = RouteTracker(nodes, goal_distance, TrackerConfig(arrival_score=0.04), start=2, node_poses=POSES)
    near = nodes[5] + 0.05 * torch.randn(nodes[5].shape, generator=torch.Generator().manual_seed(1))
    assert float(goal_distance(near[None], nodes[5])[0]) < 0.04
    assert not tracker.update(near, POSES[2]).arrived  # the goal's view, but odometry puts the robot at node 2
    at = tracker.update(near, POSES[2] + [2.6, 0.0, 0.0])
    assert at.node == 5 and at.arrived
    far = RouteTracker(nodes, goal_distance, TrackerConfig(arrival_score=1e-6), start=5).update(near)
    assert far.node == 5 and not far.arrived


def test_where_the_goal_node_has_a_scan_the_scan_decides_arrival_not_the_view(nodes):
    world, task = route_task(950_003)
    goal = task.goal  # the world pose of the route's last node (POSES[5] in the route's own frame)
    scans = [np.zeros((0, 2))] * 5 + [simulated_scan_points(world, goal)]
    tracker = RouteTracker(nodes, goal_distance, start=4, node_poses=POSES, node_scans=scans)
    beside = tracker.update(nodes[5], POSES[4], simulated_scan_points(world, compose_pose(goal, [0.1, 0.8, 0.0])))
    assert beside.node == 5 and beside.score == pytest.approx(0.0, abs=1e-6)  # the view: at the goal node exactly
    assert not beside.arrived and beside.goal_match.metres == pytest.approx(np.hypot(0.1, 0.8), abs=0.03)
    odometry = POSES[4] + [0.6, -0.75, 0.0]  # it drove 0.7 m toward the goal node's pose, by odometry
    there = tracker.update(-nodes[5], odometry, simulated_scan_points(world, compose_pose(goal, [0.1, 0.05, 0.1])))
    assert there.arrived and there.goal_match.metres < 0.15  # the view is nothing like the goal's: the scan decides
    assert there.node == 5 and np.allclose(there.dock, relative_pose(compose_pose(goal, [0.1, 0.05, 0.1]), goal),
                                           atol=0.03)  # and where to dock: the goal node in the robot's frame
    unscanned = tracker.update(nodes[5], odometry)  # a frame without its scan waits for the next: the view would
    assert unscanned.goal_match is None and not unscanned.arrived  # stop short, as it did beside the goal above
    far = RouteTracker(nodes, goal_distance, start=0, node_poses=POSES, node_scans=scans)
    assert far.update(nodes[0], POSES[0], scans[5]).goal_match is None  # nodes from the goal: never matched


def test_relocalising_scans_hold_dead_reckoning_to_the_route_where_the_start_was_off(taught):
    world, route, nodes = taught
    start = compose_pose(route.poses[0], [0.3, -0.4, np.radians(20.0)])  # 0.5 m and 20 degrees off node 0
    frame = np.array([5.0, 5.0, np.pi / 2])  # the robot's odometry frame: anything but the route's
    later = compose_pose(route.poses[2], [0.2, 0.1, 0.1])  # driven on to beside node 2

    def odometry(pose):
        return compose_pose(frame, relative_pose(start, pose))

    def error(tracker, pose):
        moved = relative_pose(tracker.route_pose, pose)
        return np.hypot(*moved[:2]), np.degrees(abs(moved[2]))

    scanned = RouteTracker(nodes, goal_distance, start=0, node_poses=route.poses, node_scans=route.scans)  # default
    blind = RouteTracker(nodes, goal_distance, TrackerConfig(relocalise=False), start=0, node_poses=route.poses,
                         node_scans=route.scans)  # scans dock at the goal but do not relocalise
    for tracker in (scanned, blind):
        tracker.update(nodes[0], odometry(start), simulated_scan_points(world, start))
    assert np.allclose(blind.route_pose, route.poses[0])  # not relocalised: the start node's pose, 0.5 m off
    assert error(scanned, start)[0] < 0.03 and error(scanned, start)[1] < 1.0
    for tracker in (scanned, blind):
        tracker.update(nodes[2], odometry(later), simulated_scan_points(world, later))
    assert error(blind, later)[0] > 0.3  # still the start's error (rotated), carried along by dead reckoning
    assert error(scanned, later)[0] < 0.03 and error(scanned, later)[1] < 1.0
    elsewhere = compose_pose(later, [0.0, 0.0, np.pi])  # a scan that matches nothing near: dead reckoning stands
    before = scanned.route_pose
    scanned.update(nodes[2], odometry(later), simulated_scan_points(world, elsewhere))
    assert np.allclose(scanned.route_pose, before)
    back = compose_pose(route.poses[0], [0.1, 0.0, np.pi])  # turned round and drove back to node 0
    for tracker in (scanned, blind):
        tracker.update(nodes[2], odometry(later), simulated_scan_points(world, later))  # the match holds again
        tracker.update(nodes[0], odometry(back), simulated_scan_points(world, back))
    assert scanned.odometry_node() == 0 and blind.odometry_node() >= 2  # not relocalised: progress never goes back


def test_a_robot_held_off_the_taught_path_plans_back_to_its_subgoal_by_metres(taught):
    world, route, nodes = taught
    config = TrackerConfig(relocalise=True, rejoin_m=0.6)
    tracker = held_at_start(config, world, route, nodes)
    on_path = compose_pose(route.poses[2], [0.0, 0.3, 0.0])  # 0.3 m beside node 2: the view leads
    off_path = compose_pose(route.poses[2], [0.0, 0.9, 0.0])  # 0.9 m beside it: back by metres
    near = tracker.update(nodes[2], on_path, simulated_scan_points(world, on_path))
    assert near.rejoin is None and near.metric_goal is None and tracker.off_path_m() == pytest.approx(0.3, abs=0.05)
    away = tracker.update(nodes[2], off_path, simulated_scan_points(world, off_path))
    assert tracker.off_path_m() == pytest.approx(0.9, abs=0.05)
    assert away.rejoin is not None and away.metric_goal is away.rejoin
    assert away.subgoal == tracker.odometry_node() + 1
    assert np.allclose(away.rejoin, relative_pose(off_path, route.poses[away.subgoal]), atol=0.05)
    unheld = RouteTracker(nodes, goal_distance, config, start=0, node_poses=route.poses)
    unheld.update(nodes[0], route.poses[0])  # no scans: nothing holds the pose, so nothing says how far off it is
    assert unheld.update(nodes[2], off_path).rejoin is None
    unrelocalised = RouteTracker(nodes, goal_distance, replace(config, relocalise=False), start=0,
                                 node_poses=route.poses, node_scans=route.scans)
    unrelocalised.update(nodes[0], route.poses[0], simulated_scan_points(world, route.poses[0]))
    assert unrelocalised.update(nodes[2], off_path, simulated_scan_points(world, off_path)).rejoin is None


def test_a_robot_facing_away_from_the_route_is_placed_by_position_not_at_a_node_facing_its_way(nodes):
    bent = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, np.pi / 2], [2.0, 1.0, np.pi / 2],
                     [2.0, 2.0, np.pi / 2], [2.0, 3.0, np.pi / 2]])  # east 2 m, then north
    tracker = RouteTracker(nodes, goal_distance, start=0, node_poses=bent)
    tracker.update(nodes[0], np.zeros(3))
    tracker.update(nodes[0], np.array([0.0, 0.0, np.pi / 2]))  # turned on the spot at node 0 to face north
    assert tracker.odometry_node() == 0  # not node 2, 2 m away, for facing north as it does


def test_a_view_that_matches_no_node_while_the_scan_holds_the_pose_plans_by_metres_and_is_never_lost(taught):
    world, route, nodes = taught
    away = torch.randn(4, 16, 16, generator=torch.Generator().manual_seed(1)) * 10  # like no node
    config = TrackerConfig(relocalise=True, rejoin_m=0.6, lost_score=0.5, lost_views=2)
    tracker = held_at_start(config, world, route, nodes)
    on_path = compose_pose(route.poses[1], [0.0, 0.1, 0.0])
    for _ in range(3):
        where = tracker.update(away, on_path, simulated_scan_points(world, on_path))
        assert not where.lost and where.rejoin is not None  # held on the path: back to the subgoal by metres
    assert where.subgoal == tracker.odometry_node() + 1
    assert np.allclose(where.rejoin, relative_pose(on_path, route.poses[where.subgoal]), atol=0.05)
    assert tracker.update(nodes[1], on_path, simulated_scan_points(world, on_path)).rejoin is None  # recognised
    unheld = RouteTracker(nodes, goal_distance, config, start=0, node_poses=route.poses)  # no scans: lost, as before
    unheld.update(nodes[0], route.poses[0])
    assert [unheld.update(away, on_path).lost for _ in range(2)] == [False, True]


def test_a_rejoin_lasts_until_the_robot_is_back_within_half_the_limit(taught):
    world, route, nodes = taught
    tracker = held_at_start(TrackerConfig(relocalise=True, rejoin_m=0.6), world, route, nodes)

    def beside(metres: float):
        pose = compose_pose(route.poses[2], [0.0, metres, 0.0])
        return tracker.update(nodes[2], pose, simulated_scan_points(world, pose)).rejoin is not None

    assert [beside(m) for m in (0.45, 0.9, 0.45, 0.25, 0.45)] == [False, True, True, False, False]


def test_a_robot_held_on_the_path_but_facing_back_along_it_plans_by_metres(taught):
    world, route, nodes = taught
    tracker = held_at_start(TrackerConfig(relocalise=True, rejoin_m=0.6, rejoin_deg=90.0), world, route, nodes)

    def turned(degrees: float):
        pose = compose_pose(route.poses[1], [0.0, 0.0, np.radians(degrees)])
        return tracker.update(nodes[1], pose, simulated_scan_points(world, pose))

    assert turned(30.0).rejoin is None  # on the path, a node's turn off its heading: the view leads
    back = turned(150.0)
    assert back.rejoin is not None and np.degrees(tracker.off_heading()) > 90.0
    assert back.subgoal == tracker.odometry_node() + 1  # the subgoal ahead, not a node behind it faces
    assert turned(60.0).rejoin is not None and turned(30.0).rejoin is None  # until within half the limit
    with pytest.raises(RequestError):
        TrackerConfig(rejoin_deg=0.0)


def test_tracker_settings_are_checked():
    with pytest.raises(RequestError, match="lookahead"):
        TrackerConfig(lookahead=0)
    with pytest.raises(RequestError):
        TrackerConfig(lost_views=0)
    with pytest.raises(RequestError, match="node poses"):
        RouteTracker(torch.zeros(3, 4, 16, 16), goal_distance, node_poses=np.zeros((2, 3)))
    assert np.isfinite(TrackerConfig().lost_score)
    with pytest.raises(RequestError, match="scan arrival"):
        TrackerConfig(scan_fitness=0.0)
    with pytest.raises(RequestError, match="2 node scans for 3"):
        RouteTracker(torch.zeros(3, 4, 16, 16), goal_distance, node_scans=[np.zeros((0, 2))] * 2)

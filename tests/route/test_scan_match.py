"""`route.scan_match.match_scans`: ICP recovers the robot's pose relative to a taught node from two scans."""

from __future__ import annotations

import numpy as np
import pytest

from nwm_core.data.trajectory import compose_pose, relative_pose
from nwm_core.errors import RequestError
from nwm_core.route.scan_match import match_scans, rigid_fit, transform
from nwm_core.route.teach import simulated_scan_points
from nwm_core.sim.tasks import route_task


def test_a_rigid_fit_recovers_a_known_rotation_and_translation():
    points = np.random.default_rng(0).normal(size=(50, 2))
    moved = transform(points, np.array([0.7, -0.2, 0.4]))
    rotation, translation = rigid_fit(points, moved)
    assert np.allclose(points @ rotation.T + translation, moved, atol=1e-9)
    assert np.isclose(np.arctan2(rotation[1, 0], rotation[0, 0]), 0.4)


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.4, -0.3, 0.2), (-0.6, 0.5, -0.35), (0.9, 0.2, 0.1)])
def test_the_live_scan_says_where_the_robot_stands_relative_to_the_taught_node(offset):
    world, task = route_task(950_003)
    node = task.goal
    robot = compose_pose(node, np.array(offset))  # the robot, offset in the node's frame
    match = match_scans(simulated_scan_points(world, robot), simulated_scan_points(world, node))
    truth = relative_pose(node, robot)
    assert np.allclose(match.pose[:2], truth[:2], atol=0.03), (match, truth)
    assert abs(match.pose[2] - truth[2]) < np.radians(1.0)
    assert match.fitness > 0.9 and match.rms_m < 0.05


def test_a_scan_of_another_place_does_not_match():
    world, task = route_task(950_003)
    other_world, other = route_task(950_004)
    match = match_scans(simulated_scan_points(other_world, other.goal), simulated_scan_points(world, task.goal))
    assert match.fitness < 0.7  # the tracker's default scan_fitness: no arrival from it


def test_bad_points_are_refused_and_too_few_match_nothing():
    with pytest.raises(RequestError, match="finite"):
        match_scans(np.array([[0.0, np.nan]] * 5), np.zeros((5, 2)))
    with pytest.raises(RequestError, match=r"\(P, 2\)"):
        match_scans(np.zeros((5, 3)), np.zeros((5, 2)))
    empty = match_scans(np.zeros((0, 2)), np.ones((10, 2)))
    assert empty.fitness == 0.0 and not np.isfinite(empty.rms_m)

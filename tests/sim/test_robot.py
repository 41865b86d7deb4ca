"""The simulated robot, navigation tasks and plan following, without ROS."""

from __future__ import annotations

import numpy as np
import pytest

from nwm_core.data.synth.paths import free_points
from nwm_core.data.synth.render import cast_rays
from nwm_core.data.synth.world import random_world
from nwm_core.data.trajectory import arc_action, compose_pose
from nwm_core.errors import RequestError
from nwm_core.sim.follower import OracleSteering, PlanFollower, path_actions, plan_twists
from nwm_core.sim.robot import ROBOT_RADIUS, SimRobot
from nwm_core.sim.tasks import navigation_task, pose_error, segment_is_free, shortest_path


def facing_nearest_wall(world, point):
    """A pose at `point` facing the nearest wall, and that wall's distance."""
    angles = np.linspace(-np.pi, np.pi, 64, endpoint=False)
    distance, _, _ = cast_rays(world, point[None], angles[None])
    nearest = int(distance[0].argmin())
    return np.append(point, angles[nearest]), float(distance[0, nearest])


def test_many_small_steps_integrate_the_exact_arc():
    world, task = navigation_task(940_000)
    robot = SimRobot(world, task.start)
    for _ in range(20):
        assert robot.step(0.4, 0.3, 0.05)
    np.testing.assert_allclose(robot.pose, compose_pose(task.start, arc_action(0.4, 0.3, 1.0)), atol=1e-12)
    assert robot.twist.tolist() == [0.4, 0.3] and robot.distance_m == pytest.approx(0.4)


def test_commands_are_clipped_to_the_limits():
    world, task = navigation_task(940_000)
    robot = SimRobot(world, task.start)
    robot.step(-9.0, 9.0, 0.05)
    assert robot.twist.tolist() == [-robot.limits.max_speed, robot.limits.max_yaw_rate]


def test_a_blocked_move_stops_the_robot_short_of_the_wall_and_counts_once():
    world, task = navigation_task(940_000)
    start, wall = facing_nearest_wall(world, task.start[:2])
    robot = SimRobot(world, start)
    moved = [robot.step(1.0, 0.0, 0.05) for _ in range(100)]  # 5 s at 1 m/s: far more than the gap
    assert not all(moved) and not moved[-1]
    travelled = np.linalg.norm(robot.pose[:2] - start[:2])
    assert wall - 2 * robot.radius <= travelled < wall - robot.radius  # stopped close to the wall, never into it
    assert free_points(world, robot.pose[:2], robot.radius)[0]
    assert robot.collisions == 1 and robot.twist.tolist() == [0.0, 0.0]
    assert robot.step(0.0, 1.0, 0.05)  # turning in place is always allowed


def test_a_start_inside_a_wall_is_refused():
    world = random_world(940_000)
    with pytest.raises(RequestError, match="not free"):
        SimRobot(world, np.array([100.0, 0.0, 0.0]))


def test_tasks_are_reproducible_reachable_and_two_to_six_metres_away():
    _, again = navigation_task(940_004)
    for seed in range(940_000, 940_006):
        world, task = navigation_task(seed)
        if seed == 940_004:
            assert np.array_equal(task.start, again.start) and np.array_equal(task.goal, again.goal)
        assert 2.0 <= np.linalg.norm(task.goal[:2] - task.start[:2]) <= 6.0
        assert free_points(world, np.stack([task.start[:2], task.goal[:2]]), 0.3).all()
        assert all(segment_is_free(world, a, b, ROBOT_RADIUS) for a, b in zip(task.waypoints[:-1], task.waypoints[1:]))
        assert task.shortest_m >= np.linalg.norm(task.goal[:2] - task.start[:2]) - 1e-9


def test_the_shortest_path_goes_around_a_wall():
    world = random_world(940_004)
    _, task = navigation_task(940_004)  # a goal around a corner
    assert not task.in_view and len(task.waypoints) > 2
    straight = np.linalg.norm(task.goal[:2] - task.start[:2])
    assert task.shortest_m > straight
    assert shortest_path(world, task.start[:2], np.array([100.0, 0.0])) is None


def test_plan_twists_realise_arc_actions_exactly():
    actions = arc_action(np.array([0.5, 0.3, 0.0, -0.2]), np.array([0.0, 0.8, -1.0, 0.4]), 0.25)
    twists = plan_twists(actions)
    np.testing.assert_allclose(arc_action(twists[:, 0], twists[:, 1], 0.25), actions, atol=1e-12)


def test_path_actions_drive_through_the_path_poses():
    start = np.array([1.0, 2.0, 0.3])
    path = compose_pose(start, arc_action(0.4, np.array([0.2, 0.4, 0.6]), np.array([0.25, 0.5, 0.75])))
    pose = start
    for action in path_actions(start, path):
        pose = compose_pose(pose, action)
    np.testing.assert_allclose(pose, path[-1], atol=1e-12)


def test_the_follower_executes_the_first_steps_then_stands_still():
    follower = PlanFollower(execute_steps=2)
    assert follower.command(0.0) == (0.0, 0.0)  # no plan yet
    follower.accept(arc_action(np.array([0.4, 0.8, 1.2]), 0.0, 0.25), now_s=10.0)
    assert follower.command(10.0)[0] == pytest.approx(0.4)
    assert follower.command(10.3)[0] == pytest.approx(0.8)
    assert follower.command(10.5) == (0.0, 0.0)  # step 3 is never executed: a new plan should have come
    follower.stop()
    assert follower.command(10.1) == (0.0, 0.0)


def test_the_oracle_reaches_goals_in_view_and_around_corners():
    for seed in (940_000, 940_004):
        world, task = navigation_task(seed)
        robot, oracle = SimRobot(world, task.start), OracleSteering(task.waypoints, task.goal)
        for _ in range(600):
            speed, yaw_rate, arrived = oracle.command(robot.pose)
            if arrived:
                break
            robot.step(speed, yaw_rate, 0.05)
        metres, degrees = pose_error(robot.pose, task.goal)
        assert arrived and metres < 0.5 and degrees < 30 and robot.collisions == 0

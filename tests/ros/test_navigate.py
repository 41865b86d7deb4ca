"""Closed loop through the ROS graph: nwm_sim's camera -> nwm_node -> plan -> nwm_follower -> cmd_vel -> nwm_sim.

What this proves: the three nodes, wired as `nwm navigate` wires them in one rclpy context,
close the loop: frames and odometry reach the node's history, plans reach the follower, its
cmd_vel moves the simulated robot, and the embedded default model's plans bring the robot
within 1 m of a goal 3 m straight ahead. That needs a model that knows its actions: a tiny
random-weight model's CEM keeps choosing one turn and drives circles (one clean-clone CI
run saw it never come near the goal in 240 s). It does not prove navigation skill beyond a
goal in view: `nwm nav-eval` measures the model against baselines in held-out worlds.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.node import Node

from nwm_core.sim.tasks import navigation_task, segment_is_free
from nwm_ros.conversions import odometry_pose
from nwm_ros.navigate import Navigation

SEED = 940_000
GOAL_M = 3.0
PROGRESS_M = 2.0  # end within 1 m: under 3x CPU load the default got there within 26 s


def test_the_default_model_drives_node_sim_and_follower_to_a_goal_straight_ahead(ros_context):
    world, task = navigation_task(SEED)
    offset = task.goal[:2] - task.start[:2]
    yaw = float(np.arctan2(offset[1], offset[0]))
    start = np.array([*task.start[:2], yaw])
    goal = np.array([*(start[:2] + GOAL_M * np.array([np.cos(yaw), np.sin(yaw)])), yaw])
    assert segment_is_free(world, start[:2], goal[:2])  # an easy world: nothing between start and goal

    navigation = Navigation(ros_context, SEED, "",  # the embedded default
                            follower_parameters={"num_candidates": 16, "stop_threshold": -1.0},  # never arrive early
                            sim_parameters={"start_pose": start.tolist(), "goal_pose": goal.tolist(),
                                            "camera_width": 64, "camera_height": 48})
    watcher = Node("progress_watcher", context=ros_context)
    progressed = threading.Event()

    def on_odometry(message: Odometry) -> None:
        if np.linalg.norm(odometry_pose(message)[:2] - goal[:2]) <= GOAL_M - PROGRESS_M:
            progressed.set()

    watcher.create_subscription(Odometry, "odom", on_odometry, 50)
    navigation.executor.add_node(watcher)
    try:
        assert progressed.wait(timeout=240), (  # seconds on an idle machine; minutes on a loaded one
            f"no progress: robot at {navigation.sim.robot.pose.round(2).tolist()}, goal {goal.round(2).tolist()}, "
            f"{navigation.follower.plans} plans, {navigation.follower.failures} failures, "
            f"{navigation.model.counters['frames_kept']} frames in the history")
        assert navigation.follower.plans >= 1 and navigation.model.counters["frames_kept"] >= 1
        assert navigation.sim.robot.collisions == 0
    finally:
        navigation.close()
        watcher.destroy_node()


def test_follower_arrives_without_planning_when_the_view_is_the_goal(ros_context, checkpoint):
    _, task = navigation_task(SEED)
    navigation = Navigation(ros_context, SEED, checkpoint, follower_parameters={"replan_period_s": 0.2},
                            sim_parameters={"start_pose": task.goal.tolist(), "goal_pose": task.goal.tolist(),
                                            "camera_width": 64, "camera_height": 48})
    try:
        # nav-eval's rule: the view's pooled goal score (0 here) at most stop_threshold
        assert navigation.follower.arrival.wait(timeout=30) and navigation.follower.plans == 0
        assert navigation.follower.view.score == pytest.approx(0.0, abs=1e-4)
    finally:
        navigation.close()

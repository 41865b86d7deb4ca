"""Teach and repeat through the ROS graph, launch-free: a route recorded in nwm_sim by driving the oracle, then
repeated through nwm_node's ~/follow_route and nwm_follower from a perturbed start to the route's last node.

Teaching: the oracle (`sim.follower.OracleSteering`, what `nwm nav-eval --task route` teaches with) steers nwm_sim
by `cmd_vel` along the taught path of `route_task`, reading the sim's `odom`, while `nwm_route_recorder` records
the sim's `image`, `odom` and `scan` (a node every metre or 30 degrees, each with its scan) and saves the folder.
Repeating: a fresh nwm_sim starts 0.3 m and 10 degrees off the taught start; nwm_node (the embedded default model,
the scan subscribed) localises, plans toward each subgoal node's view and, near the last node, docks by matching
the scan to the node's; nwm_follower executes the feedback's plans. The test passes when the node reports the goal
node reached and the robot, by the sim's ground truth, stands within 0.5 m of the final node's pose without a
collision: a route the model cannot follow fails it.
"""

from __future__ import annotations

import threading
import time

import numpy as np
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.parameter import Parameter

from nwm_core.data.synth.render import Camera
from nwm_core.route import load_route
from nwm_core.sim.follower import OracleSteering
from nwm_core.sim.robot import Limits
from nwm_core.sim.tasks import route_task
from nwm_ros.conversions import odometry_pose
from nwm_ros.executor import ServingExecutor
from nwm_ros.navigate import Navigation
from nwm_ros.route_recorder import RouteRecorderNode
from nwm_ros.sim import SimNode

SEED = 940_015  # a 3.1 m route with two corners in a held-out world
CAMERA = {"camera_width": 64, "camera_height": 48}
TEACH_S, REPEAT_S = 90.0, 420.0  # wall-clock limits
SETTLE_S = 1.0  # the oracle stands at the goal this long (sim time) before the route is saved: the goal's frame
SUCCESS_M = 0.5


class OracleDriver:
    """Steers nwm_sim along the taught path by cmd_vel from its odometry; `done` once it has stood at the goal for
    SETTLE_S of odometry time."""

    def __init__(self, context, waypoints: np.ndarray, goal: np.ndarray):
        self.node = Node("oracle_driver", context=context)
        self.steering = OracleSteering(waypoints, goal, Limits())
        self.pose: np.ndarray | None = None
        self.stamp_s = 0.0
        self.arrived_s: float | None = None
        self.done = threading.Event()
        self.cmd_vel = self.node.create_publisher(Twist, "cmd_vel", 10)
        self.node.create_subscription(Odometry, "odom", self.on_odometry, 50)
        self.node.create_timer(0.05, self.steer)

    def on_odometry(self, message: Odometry) -> None:
        self.pose = odometry_pose(message)
        self.stamp_s = message.header.stamp.sec + message.header.stamp.nanosec * 1e-9
        if self.arrived_s is not None and self.stamp_s - self.arrived_s > SETTLE_S:
            self.done.set()

    def steer(self) -> None:
        if self.pose is None or self.done.is_set():
            return
        speed, yaw_rate, arrived = (0.0, 0.0, True) if self.arrived_s is not None else \
            self.steering.command(self.pose)
        if arrived and self.arrived_s is None:
            self.arrived_s = self.stamp_s
        message = Twist()
        message.linear.x, message.angular.z = speed, yaw_rate
        self.cmd_vel.publish(message)


def teach(context, task, folder) -> None:
    """Drive the taught path in a nwm_sim of its own while nwm_route_recorder records it into `folder`."""
    sim = SimNode(context=context, parameter_overrides=[
        Parameter("world_seed", value=SEED), Parameter("start_pose", value=task.teach_start.tolist()),
        Parameter("goal_pose", value=task.goal.tolist()), *(Parameter(k, value=v) for k, v in CAMERA.items())])
    camera = Camera(width=CAMERA["camera_width"], height=CAMERA["camera_height"])
    recorder = RouteRecorderNode(context=context, parameter_overrides=[
        Parameter("out", value=str(folder)), Parameter("image_topic_type", value="raw"),
        Parameter("scan_topic", value="scan"), Parameter("camera_fov_degrees", value=float(camera.fov_degrees))])
    driver = OracleDriver(context, task.teach_waypoints, task.goal)
    executor = ServingExecutor(context=context)
    for node in (sim, recorder, driver.node):
        executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        assert driver.done.wait(TEACH_S), f"the oracle did not arrive: robot at {sim.robot.pose.round(2).tolist()}"
        assert sim.robot.collisions == 0
    finally:
        executor.shutdown(timeout_sec=2.0)
        thread.join(timeout=5.0)
        recorder.save()
        for node in (driver.node, recorder, sim):
            node.destroy_node()


def test_a_route_taught_in_nwm_sim_is_repeated_through_nwm_node_and_nwm_follower(ros_context, tmp_path):
    world, task = route_task(SEED, min_m=3.0, max_m=5.0, perturb_m=0.3, perturb_deg=10.0)
    folder = tmp_path / "route"
    teach(ros_context, task, folder)
    route = load_route(folder)
    assert 3 <= len(route) <= 10 and route.length_m > 2.5, (len(route), route.length_m)
    assert np.linalg.norm(route.poses[-1, :2] - task.goal[:2]) < 0.3  # the recording reached the goal
    # every node but perhaps the first (a frame before the first 10 Hz scan) has its scan; the goal's docks the repeat
    assert route.scans is not None and all(len(points) > 100 for points in route.scans[1:]), \
        [len(points) for points in route.scans]
    moved = np.linalg.norm(task.start[:2] - task.teach_start[:2])
    assert 0.0 < moved <= 0.3

    navigation = Navigation(ros_context, SEED, "", scan=True, follower_parameters={"route_folder": str(folder)},
                            sim_parameters={"start_pose": task.start.tolist(), "goal_pose": route.poses[-1].tolist(),
                                            **CAMERA})
    follower, sim = navigation.follower, navigation.sim
    started = time.monotonic()
    try:
        follower.route_ended.wait(REPEAT_S)
        result, feedback = follower.route_result, follower.route_feedback
        final_m = float(np.linalg.norm(sim.robot.pose[:2] - route.poses[-1, :2]))
        seen = "no feedback" if feedback is None else (f"last at node {feedback.current_node} of {len(route)}, "
                                                       f"{feedback.plans} plans, progress {feedback.progress:.2f}")
        status = (f"robot {sim.robot.pose.round(2).tolist()}, {final_m:.2f} m from the final node "
                  f"{route.poses[-1].round(2).tolist()} after {time.monotonic() - started:.0f} s; {seen}")
        assert result is not None, f"the route did not end in {REPEAT_S:.0f} s: {status}"
        assert result.success and result.stop_reason == "arrived", f"{result.message}: {status}"
        assert result.reached_node == len(route) - 1 and result.distance_m > 2.0, status
        assert final_m <= SUCCESS_M, status
        assert sim.robot.collisions == 0
    finally:
        navigation.close()

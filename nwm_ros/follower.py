"""`nwm_follower`: closes the loop between nwm_node's plans and a robot's `cmd_vel`.

Every `replan_period_s`, once the first camera frame has come, it checks whether it has arrived
and otherwise sends the latest goal image (a latched topic, nwm_sim's `~/goal_image` by default)
to nwm_node's `plan_trajectory`.
Arrival is `nav-eval`'s rule (`nwm_core.planning.arrival.ViewArrival`): the newest camera frame (`image_topic`)
scores at most `stop_threshold` against the goal by CEM's own goal score (`goal_score`, which must be
nwm_node's: the pooled cosine or the learned goal distance in metres), with the
encoder of `checkpoint` (nwm_node's checkpoint: the same encoder nwm_node plans with). It then
stops for good. Otherwise it executes the plan's first `execute_steps` 0.25 s steps as `cmd_vel`
at `control_rate_hz` (`nwm_core.sim.PlanFollower`, the logic `nwm nav-eval` runs) and stands
still when they run out before the next plan arrives. One request is in flight at a time: on a
slow CPU the plan period is the planning time, not the timer's. A plan that fails (aborted by
nwm_node, canceled, rejected), `halt`, SIGINT / SIGTERM and destroying the node each publish a
zero Twist at once: a base without a cmd_vel watchdog would otherwise keep the last command.

(`nwm nav-eval` can also arrive when CEM's stop candidate beats its plan by `--stop-margin`;
its default turns that off, and PlanTrajectory's result does not carry the stop candidate's score.)

With `route_folder` set it repeats a taught route instead: once the first camera frame has come it sends
one goal to nwm_node's `follow_route` (FollowRoute: the folder, `route_start_node`, `route_goal_node`),
executes every plan the feedback carries as above, and on the result (the goal node reached, lost,
aborted, canceled) stops for good with a zero Twist; `route_result` keeps it. nwm_node localises, plans and
decides arrival; the follower loads no model.

    nwm_follower --ros-args -p goal_topic:=/my_goal_image -p replan_period_s:=2.0

The three names are parameters, not remappings: rclpy 7.1.6 does not apply `-r` rules to action names.
Relative names resolve in the follower's namespace, so `-r __ns:=/robot2` finds `/robot2/nwm_node`.
"""

from __future__ import annotations

import sys
import threading

import numpy as np
from geometry_msgs.msg import Twist
from rclpy.action import ActionClient
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from nwm_core.errors import NwmError
from nwm_core.planning.arrival import ViewArrival, default_threshold
from nwm_core.planning.cem import GOAL_SCORES, PlanConfig, goal_scorer
from nwm_core.planning.learned_distance import load_goal_distance
from nwm_core.route.folder import MAX_NODES
from nwm_core.sim.follower import PlanFollower
from nwm_core.trained_model import load_trained_model
from nwm_msgs.action import FollowRoute, PlanTrajectory
from nwm_ros.conversions import image_to_rgb
from nwm_ros.executor import run_node
from nwm_ros.parameters import float_range, int_range, read_only
from nwm_ros.services import NOT_READY
from nwm_ros.sim import LATCHED

PARAMETERS = {
    "goal_topic": ("nwm_sim/goal_image", read_only("latched sensor_msgs/Image topic with the goal view")),
    "plan_action": ("nwm_node/plan_trajectory", read_only("nwm_node's PlanTrajectory action")),
    "image_topic": ("image", read_only("camera topic (sensor_msgs/Image, raw) whose newest frame decides arrival")),
    "checkpoint": ("", read_only("world-model checkpoint whose encoder scores the view (nwm_node's); "
                                 "empty = the embedded default")),
    "replan_period_s": (1.0, float_range("seconds between plan requests (one in flight at a time)", 0.1, 60.0,
                                         read_only=True)),
    "execute_steps": (4, int_range("0.25 s plan steps executed before standing still for the next plan", 1, 64,
                                   read_only=True)),
    "control_rate_hz": (20.0, float_range("cmd_vel publishing rate", 1.0, 200.0, read_only=True)),
    "num_candidates": (0, int_range("CEM candidates per plan; 0 = nwm_node's default", 0, 4096)),
    "top_k": (0, int_range("CEM elites; 0 = nwm_node's default", 0, 4096)),
    "iterations": (0, int_range("CEM updates; 0 = nwm_node's default", 0, 100)),
    "euler_steps": (0, int_range("Euler steps; 0 = nwm_node's default", 0, 200)),
    "goal_score": (PlanConfig().goal_score, read_only("the goal score arrival reads, nwm_node's goal_score: "
                                                      "'cosine' (pooled, 0..2) or 'learned' (metres to go)")),
    "stop_threshold": (0.0, float_range("arrive when the newest view's goal score is at most this; 0 = the score's "
                                        "calibrated threshold (0.04 for cosine, the goal distance's arrival_m for "
                                        "learned), a negative value never arrives; read with each new goal image",
                                        -1.0, 100.0)),
    "route_folder": ("", read_only("a taught route folder to repeat through nwm_node's follow_route; empty = drive to "
                                   "goal_topic's goal image through plan_action")),
    "route_action": ("nwm_node/follow_route", read_only("nwm_node's FollowRoute action")),
    "route_start_node": (-1, int_range("the route node the robot starts at; -1 = localise among all nodes",
                                       -1, MAX_NODES, read_only=True)),
    "route_goal_node": (-1, int_range("the route node to stop at; -1 = the route's last", -1, MAX_NODES,
                                      read_only=True)),
}
MAX_IMAGE_BYTES = 64 << 20


class FollowerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("nwm_follower", **kwargs)
        for name, (default, descriptor) in PARAMETERS.items():
            self.declare_parameter(name, default, descriptor)
        self.follower = PlanFollower(self.param("execute_steps"))
        self.goal: Image | None = None
        self.view: ViewArrival | None = None  # the goal's arrival rule, once a goal image came
        self.frame: Image | None = None  # the newest camera frame
        if self.param("goal_score") not in GOAL_SCORES:
            raise NwmError(f"goal_score must be one of {GOAL_SCORES}, got '{self.param('goal_score')}'")
        self.route_mode = bool(self.param("route_folder"))
        self.route_sent = False
        self.route_result: FollowRoute.Result | None = None  # once the route goal has ended
        self.route_ended = threading.Event()  # set with route_result, for those who wait on it
        self.route_feedback: FollowRoute.Feedback | None = None  # the newest
        if not self.route_mode:  # nwm_node decides a route's arrival
            trained = load_trained_model(self.param("checkpoint") or None)
            self.encode = trained.representation.encode
            distance = (load_goal_distance(representation=trained.representation_name)
                        if self.param("goal_score") == "learned" else None)
            self.score = goal_scorer(PlanConfig(goal_score=self.param("goal_score")), distance)
            self.default_threshold = default_threshold(self.param("goal_score"), distance)
        self.arrival = threading.Event()  # set on arrival (others may wait on it); a new goal clears it
        self.halted = False
        self.idle = threading.Event()  # set while no request is in flight
        self.idle.set()
        self.plan_handle = None  # the goal in flight, canceled at shutdown
        self.plans, self.failures = 0, 0
        self.cmd_vel = self.create_publisher(Twist, "cmd_vel", 10)
        if not self.route_mode:
            self.create_subscription(Image, self.param("goal_topic"), self.on_goal, LATCHED)
        self.image_subscription = self.create_subscription(Image, self.param("image_topic"), self.on_image,
                                                           qos_profile_sensor_data)
        self.planner = ActionClient(self, PlanTrajectory, self.param("plan_action"))
        self.router = ActionClient(self, FollowRoute, self.param("route_action"))
        self.create_timer(self.param("replan_period_s"), self.request_plan)
        self.create_timer(1.0 / self.param("control_rate_hz"), self.publish_command)

    @property
    def arrived(self) -> bool:
        return self.arrival.is_set()

    def param(self, name: str):
        return self.get_parameter(name).value

    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds / 1e9

    def on_goal(self, message: Image) -> None:
        """A new goal image starts a new approach."""
        try:
            view = ViewArrival(self.encode, image_to_rgb(message, MAX_IMAGE_BYTES, "goal image"),
                               self.param("stop_threshold") or self.default_threshold, self.score)
        except NwmError as error:
            self._failed(f"goal image refused: {error}")
            return
        self.goal, self.view = message, view
        self.arrival.clear()

    def on_image(self, message: Image) -> None:
        self.frame = message  # scored only when a plan is due

    def _arrived_by_view(self) -> bool:
        """nav-eval's CEM rule: the newest view's goal score at most stop_threshold (a frame has come)."""
        try:
            score = self.view.observe(image_to_rgb(self.frame, MAX_IMAGE_BYTES, "camera image"))
        except NwmError as error:
            self._failed(f"camera frame refused: {error}")
            return False
        if not self.view.arrived:
            return False
        self.arrival.set()
        self.follower.stop()
        self.get_logger().info(f"arrived: the view scores {score:.3f} against the goal "
                               f"(stop_threshold {self.view.threshold})")
        return True

    def request_plan(self) -> None:
        if self.route_mode:
            self.request_route()
            return
        if self.arrived or self.halted or self.goal is None or not self.idle.is_set():
            return
        if self.frame is None:  # arrival is judged on the newest frame, so none is planned before the first
            self.get_logger().info(f"waiting for the first camera frame on {self.image_subscription.topic_name}",
                                   throttle_duration_sec=5.0)
            return
        if self._arrived_by_view() or not self.planner.server_is_ready():
            return
        self.idle.clear()
        goal = PlanTrajectory.Goal(goal_image=self.goal, num_candidates=self.param("num_candidates"),
                                   top_k=self.param("top_k"), iterations=self.param("iterations"),
                                   euler_steps=self.param("euler_steps"))
        self.planner.send_goal_async(goal).add_done_callback(self.on_plan_accepted)

    def request_route(self) -> None:
        """Send the one route goal, once a camera frame has come and nwm_node's action is up."""
        if self.route_sent or self.halted:
            return
        if self.frame is None:  # nwm_node localises the frames it keeps; none came yet
            self.get_logger().info(f"waiting for the first camera frame on {self.image_subscription.topic_name}",
                                   throttle_duration_sec=5.0)
            return
        if not self.router.server_is_ready():
            return
        self.route_sent = True
        self.idle.clear()
        goal = FollowRoute.Goal(route_folder=self.param("route_folder"), start_node=self.param("route_start_node"),
                                goal_node=self.param("route_goal_node"), num_candidates=self.param("num_candidates"),
                                top_k=self.param("top_k"), iterations=self.param("iterations"),
                                euler_steps=self.param("euler_steps"))
        self.get_logger().info(f"following the route {goal.route_folder}")
        self.router.send_goal_async(goal, feedback_callback=self.on_route_feedback).add_done_callback(
            self.on_route_accepted)

    def on_route_accepted(self, future) -> None:
        handle = future.result()
        if not handle.accepted:
            self._end_route(FollowRoute.Result(success=False, stop_reason="error",
                                               message="route goal rejected (nwm_node is busy)"))
            self._failed("route goal rejected")
            return
        self.plan_handle = handle
        handle.get_result_async().add_done_callback(self.on_route_done)

    def on_route_feedback(self, message) -> None:
        """Execute each new plan of the route (a feedback's `plans` counts them)."""
        feedback = message.feedback
        self.route_feedback = feedback
        if feedback.plans <= self.plans or self.halted or self.route_result is not None:
            return
        self.plans = feedback.plans
        actions = np.array([(s.dx, s.dy, s.dtheta) for s in feedback.actions.steps], dtype=np.float64)
        self.follower.accept(actions, self.now_s())

    def on_route_done(self, future) -> None:
        """The route ended: stand still for good; arrival is set when the goal node was reached."""
        self.plan_handle = None
        result = future.result().result
        if not result.success and result.message.startswith(NOT_READY) and self.plans == 0 and not self.halted:
            # nwm_node has no frame in its history yet (ours came first) or is not active: a state that passes,
            # so the route goes again with the next request rather than ending for good
            self.get_logger().info(f"nwm_node is not ready ({result.message}); sending the route again",
                                   throttle_duration_sec=5.0)
            self.route_sent = False
            self.idle.set()
            return
        self._end_route(result)
        if not result.success:
            self._failed(f"route ended ({result.stop_reason}): {result.message}")
            return
        self.stop_robot()
        self.idle.set()
        self.arrival.set()
        self.get_logger().info(f"route done: {result.message}")

    def on_plan_accepted(self, future) -> None:
        handle = future.result()
        if not handle.accepted:
            self._failed("plan goal rejected")
            return
        self.plan_handle = handle
        handle.get_result_async().add_done_callback(self.on_plan)

    def on_plan(self, future) -> None:
        self.plan_handle = None
        result = future.result().result
        if not result.success:
            self._failed(f"plan failed: {result.message}")
            return
        self.idle.set()
        self.plans += 1
        if self.arrived or self.halted:
            return
        actions = np.array([(s.dx, s.dy, s.dtheta) for s in result.actions.steps], dtype=np.float64)
        self.follower.accept(actions, self.now_s())

    def halt(self, timeout_s: float = 60.0) -> bool:
        """Stop the robot, send no more requests and wait for the one in flight (a route's is canceled), so the
        graph can shut down cleanly."""
        self.halted = True
        self.stop_robot()
        handle = self.plan_handle
        if self.route_mode and handle is not None:  # a route runs until it ends: end it now
            handle.cancel_goal_async()
        return self.idle.wait(timeout_s)

    def interrupt(self) -> None:
        """SIGINT / SIGTERM, with the context still up: stop the robot and cancel the plan in flight."""
        self.halted = True
        self.stop_robot()
        handle = self.plan_handle
        if handle is not None:
            handle.cancel_goal_async()
        self.cmd_vel.wait_for_all_acked(Duration(seconds=1.0))  # the zero Twist reaches the base before exit

    def stop_robot(self) -> None:
        """Drop the plan being executed and publish a zero Twist now (the timer keeps publishing zero)."""
        self.follower.stop()
        self.cmd_vel.publish(Twist())

    def destroy_node(self):
        if self.context.ok():
            self.stop_robot()
        return super().destroy_node()

    def _end_route(self, result: FollowRoute.Result) -> None:
        self.route_result = result
        self.route_ended.set()

    def _failed(self, why: str) -> None:
        self.stop_robot()  # the plan being executed was made for a view that is now older than the failed one
        self.idle.set()
        self.failures += 1
        self.get_logger().warning(why, throttle_duration_sec=2.0)

    def publish_command(self) -> None:
        speed, yaw_rate = self.follower.command(self.now_s())
        message = Twist()
        message.linear.x, message.angular.z = speed, yaw_rate
        self.cmd_vel.publish(message)


def main(args: list[str] | None = None) -> int:
    """Run nwm_follower until Ctrl-C."""
    return run_node(FollowerNode, args, interrupt=FollowerNode.interrupt)


if __name__ == "__main__":
    sys.exit(main(sys.argv))

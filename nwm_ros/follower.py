"""`nwm_follower`: closes the loop between nwm_node's plans and a robot's `cmd_vel`.

Every `replan_period_s` it sends the latest goal image (a latched topic, nwm_sim's
`~/goal_image` by default) to nwm_node's `plan_trajectory`; it then asks `predict_futures` how close standing still
would get, and arrives (stops for good) when that is at least `stop_margin` closer to the goal
than the plan. Otherwise it executes the plan's first `execute_steps` 0.25 s steps as
`cmd_vel` at `control_rate_hz` (`nwm_core.sim.PlanFollower`, the logic `nwm nav-eval` runs)
and stands still when they run out before the next plan arrives. One request is in flight at
a time: on a slow CPU the plan period is the planning time, not the timer's.

    nwm_follower --ros-args -p goal_topic:=/my_goal_image -p replan_period_s:=2.0

The three names are parameters, not remappings: rclpy 7.1.6 does not apply `-r` rules to action names.
"""

from __future__ import annotations

import sys
import threading

import numpy as np
from geometry_msgs.msg import Twist
from rclpy.action import ActionClient
from rclpy.node import Node
from sensor_msgs.msg import Image

from nwm_core.sim.follower import PlanFollower
from nwm_msgs.action import PlanTrajectory
from nwm_msgs.srv import PredictFutures
from nwm_ros.conversions import array_to_action_sequence
from nwm_ros.executor import run_node
from nwm_ros.parameters import float_range, int_range, read_only
from nwm_ros.sim import LATCHED

PARAMETERS = {
    "goal_topic": ("/nwm_sim/goal_image", read_only("latched sensor_msgs/Image topic with the goal view")),
    "plan_action": ("/nwm_node/plan_trajectory", read_only("nwm_node's PlanTrajectory action")),
    "predict_service": ("/nwm_node/predict_futures", read_only("nwm_node's PredictFutures service (the stop check)")),
    "replan_period_s": (1.0, float_range("seconds between plan requests (one in flight at a time)", 0.1, 60.0)),
    "execute_steps": (4, int_range("0.25 s plan steps executed before standing still for the next plan", 1, 64)),
    "control_rate_hz": (20.0, float_range("cmd_vel publishing rate", 1.0, 200.0)),
    "num_candidates": (0, int_range("CEM candidates per plan; 0 = nwm_node's default", 0, 4096)),
    "top_k": (0, int_range("CEM elites; 0 = nwm_node's default", 0, 4096)),
    "iterations": (0, int_range("CEM updates; 0 = nwm_node's default", 0, 100)),
    "euler_steps": (0, int_range("Euler steps; 0 = nwm_node's default", 0, 200)),
    "stop_margin": (0.0, float_range("arrive when standing still is predicted this much closer to the goal than the "
                                      "plan (goal distances lie in 0..2, so 2 never arrives)", -2.0, 2.0)),
}


class FollowerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("nwm_follower", **kwargs)
        for name, (default, descriptor) in PARAMETERS.items():
            self.declare_parameter(name, default, descriptor)
        self.follower = PlanFollower(self.param("execute_steps"))
        self.goal: Image | None = None
        self.arrived, self.halted = False, False
        self.idle = threading.Event()  # set while no request is in flight
        self.idle.set()
        self.plans, self.failures = 0, 0
        self.cmd_vel = self.create_publisher(Twist, "cmd_vel", 10)
        self.create_subscription(Image, self.param("goal_topic"), self.on_goal, LATCHED)
        self.planner = ActionClient(self, PlanTrajectory, self.param("plan_action"))
        self.predictor = self.create_client(PredictFutures, self.param("predict_service"))
        self.create_timer(self.param("replan_period_s"), self.request_plan)
        self.create_timer(1.0 / self.param("control_rate_hz"), self.publish_command)

    def param(self, name: str):
        return self.get_parameter(name).value

    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds / 1e9

    def on_goal(self, message: Image) -> None:
        """A new goal image starts a new approach."""
        self.goal, self.arrived = message, False

    def request_plan(self) -> None:
        if self.arrived or self.halted or self.goal is None or not self.idle.is_set():
            return
        if not self.planner.server_is_ready():
            return
        self.idle.clear()
        goal = PlanTrajectory.Goal(goal_image=self.goal, num_candidates=self.param("num_candidates"),
                                   top_k=self.param("top_k"), iterations=self.param("iterations"),
                                   euler_steps=self.param("euler_steps"))
        self.planner.send_goal_async(goal).add_done_callback(self.on_plan_accepted)

    def on_plan_accepted(self, future) -> None:
        handle = future.result()
        if not handle.accepted:
            self._failed("plan goal rejected")
            return
        handle.get_result_async().add_done_callback(self.on_plan)

    def on_plan(self, future) -> None:
        result = future.result().result
        if not result.success:
            self._failed(f"plan failed: {result.message}")
            return
        actions = np.array([(s.dx, s.dy, s.dtheta) for s in result.actions.steps], dtype=np.float64)
        stop = PredictFutures.Request(candidates=[array_to_action_sequence(np.zeros_like(actions))], goal=self.goal,
                                      euler_steps=self.param("euler_steps"), return_frames=False)
        self.predictor.call_async(stop).add_done_callback(lambda f: self.on_stop_score(f, actions, result.score))

    def on_stop_score(self, future, actions: np.ndarray, plan_score: float) -> None:
        response = future.result()
        self.idle.set()
        if not response.success:
            self._failed(f"stop check failed: {response.message}")
            return
        self.plans += 1
        if response.scores[0] <= plan_score - self.param("stop_margin"):
            self.arrived = True
            self.follower.stop()
            self.get_logger().info(f"arrived: standing still scores {response.scores[0]:.3f}, "
                                   f"the plan {plan_score:.3f}")
            return
        self.follower.accept(actions, self.now_s())

    def halt(self, timeout_s: float = 60.0) -> bool:
        """Send no more requests and wait for the one in flight, so the graph can shut down cleanly."""
        self.halted = True
        self.follower.stop()
        return self.idle.wait(timeout_s)

    def _failed(self, why: str) -> None:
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
    return run_node(FollowerNode, args)


if __name__ == "__main__":
    sys.exit(main(sys.argv))

"""nwm_node's ~/plan_trajectory action: CEM toward a goal image, one plan at a time, cancelable between iterations.

A mixin of `NwmNode`. A goal while another plan is accepted is rejected; an accepted plan waits for a running
prediction (`_compute`), checks for cancellation and deactivation after every CEM iteration (feedback: the
iteration and the best score), keeps clear of the scan's returns where a scan is subscribed, and publishes
the path and the predicted goal frame on success.
"""

from __future__ import annotations

import time

from nav_msgs.msg import Path
from rclpy.action import ActionServer, CancelResponse, GoalResponse

from nwm_core.errors import NwmError
from nwm_core.serving import Predictor
from nwm_core.serving.predictor import Plan
from nwm_msgs.action import PlanTrajectory
from nwm_ros.conversions import array_to_action_sequence, ns_to_stamp, poses_to_path, predicted_camera_info
from nwm_ros.scan_intake import ScanCheck


class PlanCanceled(Exception):
    """Raised between CEM iterations when the plan's goal is being canceled or the node deactivated."""


class PlanAction:
    def _action_server(self, action_type, name: str, parameter: str, default: str, execute, on_goal) -> ActionServer:
        """The action at `name`; a name rcl refuses leaves it at `default` and fails configure (`parameter`)."""
        try:
            return ActionServer(self, action_type, name, execute_callback=execute, goal_callback=on_goal,
                                cancel_callback=lambda _: CancelResponse.ACCEPT, callback_group=self.action_group)
        except ValueError as error:  # rclpy's "invalid topic name"
            self.startup_problems[parameter] = f"{parameter}: {error}"
            return self._action_server(action_type, default, parameter, default, execute, on_goal)

    def _claim_model(self, kind: str) -> GoalResponse:
        """One plan or route at a time: a goal while another is accepted is rejected (the client sees
        accepted=False) and counted as `<kind>s_rejected_busy`."""
        with self._plan_slot:
            if self._plan_busy:
                self.counters[f"{kind}s_rejected_busy"] += 1
                self.get_logger().warning(f"rejected a {kind} goal: a plan or route is running (one at a time)")
                return GoalResponse.REJECT
            self._plan_busy = True
        return GoalResponse.ACCEPT

    def _plan_server(self, name: str) -> ActionServer:
        return self._action_server(PlanTrajectory, name, "plan_action_name", "~/plan_trajectory", self.on_plan,
                                   self._on_plan_goal)

    def _on_plan_goal(self, goal) -> GoalResponse:
        return self._claim_model("plan")

    def on_plan(self, goal_handle):
        try:
            return self._plan(goal_handle)
        finally:
            with self._plan_slot:
                self._plan_busy = False

    def _plan(self, goal_handle):
        goal = goal_handle.request
        result = PlanTrajectory.Result()
        self.counters["requests"] += 1
        started = time.perf_counter()

        def between_iterations(iteration: int, best: float) -> None:
            if goal_handle.is_cancel_requested:
                raise PlanCanceled(f"canceled after {iteration} of {goal.iterations or 1} iterations")
            if self.state_label != "active":
                raise NwmError(f"node {self.state_label} during planning; aborted after {iteration} iterations")
            goal_handle.publish_feedback(PlanTrajectory.Feedback(iteration=iteration, best_score=float(best)))

        try:
            self._ready_predictor()
            goal_rgb = self._decode_goal(goal.goal_image)
            if goal_rgb is None:
                raise NwmError("goal_image is empty: planning needs a goal frame")
            self._check_plan_counts(goal)
            predictor, plan, scan = self._plan_toward(goal_rgb, goal, goal_handle, between_iterations)
            if goal_handle.is_cancel_requested:
                raise PlanCanceled("canceled during the final prediction")
        except PlanCanceled as canceled:
            self.counters["plans_canceled"] += 1
            goal_handle.canceled()
            result.success, result.message = False, str(canceled)
            return result
        except NwmError as error:
            self.counters["requests_failed"] += 1
            goal_handle.abort()
            result.success, result.message = False, str(error)
            return result
        result.success, result.message = True, f"planned {len(plan.actions)} steps in {plan.compute_ms:.0f} ms"
        result.message += self.scan_intake.report(scan, plan)
        result.path, frame_note = self._plan_path(plan)
        result.message += frame_note
        result.actions = array_to_action_sequence(plan.actions)
        result.score = float(plan.score)
        result.predicted_goal = self._predicted_frame(plan.predicted_goal, plan.history_stamp_ns, len(plan.actions),
                                                      plan.frame_id)
        publishers = (self.plan_publisher, self.image_publisher, self.image_info_publisher)
        if self.state_label == "active" and None not in publishers:
            publishers[0].publish(result.path)
            publishers[1].publish(result.predicted_goal)
            publishers[2].publish(predicted_camera_info(result.predicted_goal, predictor.fov_degrees))
        self.latency.add((time.perf_counter() - started) * 1e3)
        goal_handle.succeed()
        return result

    def _check_plan_counts(self, goal) -> None:
        """A goal's CEM counts (PlanTrajectory's, FollowRoute's; 0 = the default) against the node's limits."""
        if goal.num_candidates > self.param("max_candidates"):
            raise NwmError(f"num_candidates {goal.num_candidates} "
                           f"exceeds max_candidates={self.param('max_candidates')}")
        if goal.num_steps > self.param("max_steps"):
            raise NwmError(f"num_steps {goal.num_steps} exceeds max_steps={self.param('max_steps')}")
        if goal.iterations > self.param("max_iterations"):
            raise NwmError(f"iterations {goal.iterations} exceeds max_iterations={self.param('max_iterations')}")

    def _plan_toward(self, goal_rgb, goal, goal_handle, between_iterations,
                     goal_pose=None) -> tuple[Predictor, Plan, ScanCheck]:
        """CEM toward `goal_rgb` with `goal`'s counts over the current history, once a running prediction is done;
        clear of the scan's returns where a scan is subscribed; `goal_pose`: a metric goal in the robot's frame
        (a route's final node located by scan matching) ranks the candidates instead."""
        with self._compute:  # waits for a running prediction
            if goal_handle.is_cancel_requested:
                raise PlanCanceled("canceled before planning started")
            predictor = self._ready_predictor()
            snapshot = predictor.snapshot()  # the scan's returns are placed in this history's newest frame
            scan = self.scan_intake.check(snapshot)
            plan = predictor.plan(goal_rgb, num_candidates=goal.num_candidates or None,
                                  num_steps=goal.num_steps or None,
                                  top_k=goal.top_k or None, iterations=goal.iterations or None,
                                  euler_steps=self._euler_steps(predictor, goal.euler_steps),
                                  on_iteration=between_iterations, velocity=self.odometry_twist,
                                  motion_prior_weight=self.param("plan_motion_prior_weight"),
                                  goal_score=self.param("goal_score"), obstacles=scan.obstacles,
                                  clearance_m=scan.clearance_m, snapshot=snapshot, goal_pose=goal_pose)
        return predictor, plan, scan

    def _plan_path(self, plan: Plan) -> tuple[Path, str]:
        """The plan's poses as a Path, and what a message adds when they are not in the odometry frame."""
        stamp = ns_to_stamp(plan.history_stamp_ns)
        if plan.in_odometry_frame:
            return poses_to_path(plan.poses, stamp, self.odometry_frame), ""
        frame = self.param("base_frame") or "base_link"
        return poses_to_path(plan.poses, stamp, frame), (f"; no odometry for the newest frame: the path is in "
                                                         f"'{frame}' (the robot at the history stamp), not the "
                                                         "odometry frame")

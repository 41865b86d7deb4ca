"""`nwm_node`: a lifecycle node that keeps the history cache current and serves predictions.

It is a thin shell over `nwm_core.serving.Predictor`: this file converts messages, declares
parameters, and maps errors to replies. Configure loads the checkpoint; activate starts the
subscriptions. The service and action exist from construction so that a request made before
activation, or before the first frame, gets a clear "not ready" instead of silence.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import ExternalShutdownException
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image

from nwm_core.errors import NwmError
from nwm_core.serving import FrameSampler, OdometryBuffer, Predictor
from nwm_msgs.action import PlanTrajectory
from nwm_msgs.srv import PredictFutures
from nwm_ros.conversions import (
    array_to_action_sequence,
    candidates_to_array,
    compressed_to_rgb,
    image_to_rgb,
    ns_to_stamp,
    odometry_pose,
    poses_to_path,
    rgb_to_image,
    stamp_to_ns,
)
from nwm_ros.executor import ServingExecutor

MODES = {PredictFutures.Request.MODE_DIRECT: "direct", PredictFutures.Request.MODE_ROLLOUT: "rollout"}
IMAGE_TOPIC_TYPES = ("raw", "compressed", "both")


def _int_param(description: str, low: int, high: int) -> ParameterDescriptor:
    return ParameterDescriptor(description=description, integer_range=[IntegerRange(from_value=low, to_value=high, step=1)])


def _float_param(description: str, low: float, high: float) -> ParameterDescriptor:
    return ParameterDescriptor(description=description, floating_point_range=[FloatingPointRange(from_value=low, to_value=high)])


PARAMETERS = {
    "checkpoint": ("", ParameterDescriptor(description="world-model checkpoint (.safetensors with its .json); empty = the embedded default", read_only=True)),
    "device": ("cpu", ParameterDescriptor(description="torch device for the model, e.g. cpu or cuda:0", read_only=True)),
    "history_frames": (0, _int_param("history frames kept in the cache; 0 = the checkpoint's serving default", 0, 128)),
    "sample_rate_hz": (4.0, _float_param("rate at which camera frames enter the history (the model's 4 Hz)", 0.5, 30.0)),
    "euler_steps": (0, _int_param("Euler steps when a request says 0; 0 = the checkpoint's serving default", 0, 200)),
    "max_candidates": (256, _int_param("largest candidate batch a request may carry", 1, 4096)),
    "max_steps": (16, _int_param("most action steps per candidate", 1, 64)),
    "max_image_bytes": (8 * 1024 * 1024, _int_param("largest image (raw or compressed, bytes) accepted on any input", 1024, 256 * 1024 * 1024)),
    "image_topic_type": ("both", ParameterDescriptor(description="camera input: raw (image), compressed (image/compressed) or both", read_only=True)),
    "diagnostics_period_s": (1.0, _float_param("period of /diagnostics messages", 0.1, 60.0)),
}


class LatencyWindow:
    """The last few hundred latencies, for percentiles in diagnostics."""

    def __init__(self, size: int = 256):
        self._values: deque[float] = deque(maxlen=size)
        self._lock = threading.Lock()

    def add(self, value_ms: float) -> None:
        with self._lock:
            self._values.append(value_ms)

    def percentiles(self) -> tuple[float, float]:
        with self._lock:
            if not self._values:
                return float("nan"), float("nan")
            p50, p95 = np.percentile(np.asarray(self._values), [50, 95])
        return float(p50), float(p95)


class NwmNode(LifecycleNode):
    def __init__(self, **kwargs):
        super().__init__("nwm_node", **kwargs)
        for name, (default, descriptor) in PARAMETERS.items():
            self.declare_parameter(name, default, descriptor)
        self.predictor: Predictor | None = None
        self.state_label = "unconfigured"
        self.counters = {"images_received": 0, "frames_kept": 0, "images_rejected": 0, "odometry_received": 0,
                         "odometry_rejected": 0, "requests": 0, "requests_failed": 0}
        self.started_at = time.monotonic()
        self.latency = LatencyWindow()
        self.odometry = OdometryBuffer()
        self.odometry_frame = "odom"
        self.sampler = FrameSampler()
        self._runtime_entities: list = []

        # Requests take seconds and run one at a time (two cores gain nothing from concurrent
        # model calls); camera, odometry and diagnostics have their own groups, so they keep
        # flowing on the executor's other threads while a request computes.
        self.input_group = MutuallyExclusiveCallbackGroup()
        self.request_group = MutuallyExclusiveCallbackGroup()
        self.diagnostics_group = MutuallyExclusiveCallbackGroup()
        self.create_service(PredictFutures, "~/predict_futures", self.on_predict_futures, callback_group=self.request_group)
        self.plan_server = ActionServer(self, PlanTrajectory, "~/plan_trajectory", execute_callback=self.on_plan,
                                        goal_callback=lambda _: GoalResponse.ACCEPT,
                                        cancel_callback=lambda _: CancelResponse.ACCEPT, callback_group=self.request_group)

    def param(self, name: str):
        return self.get_parameter(name).value

    # --- lifecycle ---------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.state_label = "configuring"
        try:
            if self.param("image_topic_type") not in IMAGE_TOPIC_TYPES:
                raise NwmError(f"image_topic_type must be one of {IMAGE_TOPIC_TYPES}, got '{self.param('image_topic_type')}'")
            self.predictor = Predictor.load(self.param("checkpoint") or None, device=self.param("device"),
                                            history_frames=self.param("history_frames"),
                                            euler_steps=self.param("euler_steps"))
        except NwmError as error:
            self.get_logger().error(f"configure failed: {error}")
            self.predictor, self.state_label = None, "unconfigured"
            return TransitionCallbackReturn.FAILURE
        self.sampler = FrameSampler(rate_hz=self.param("sample_rate_hz"))
        self.get_logger().info(f"configured: {self.predictor.describe()}")
        self.state_label = "inactive"
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        kind = self.param("image_topic_type")
        entities = self._runtime_entities
        if kind in ("raw", "both"):
            entities.append(self.create_subscription(Image, "image", self.on_image, qos_profile_sensor_data, callback_group=self.input_group))
        if kind in ("compressed", "both"):
            entities.append(self.create_subscription(CompressedImage, "image/compressed", self.on_compressed_image,
                                                     qos_profile_sensor_data, callback_group=self.input_group))
        entities.append(self.create_subscription(Odometry, "odom", self.on_odometry, 50, callback_group=self.input_group))
        self.plan_publisher = self.create_publisher(Path, "~/plan", 10)
        self.image_publisher = self.create_publisher(Image, "~/predicted_image", 10)
        self.diagnostics_publisher = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        entities += [self.plan_publisher, self.image_publisher, self.diagnostics_publisher]
        entities.append(self.create_timer(self.param("diagnostics_period_s"), self.publish_diagnostics,
                                          callback_group=self.diagnostics_group))
        self.state_label = "active"
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._destroy_runtime_entities()
        self.state_label = "inactive"
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._destroy_runtime_entities()
        self.predictor, self.state_label = None, "unconfigured"
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._destroy_runtime_entities()
        self.state_label = "finalized"
        return TransitionCallbackReturn.SUCCESS

    def _destroy_runtime_entities(self) -> None:
        for entity in self._runtime_entities:
            entity.destroy()
        self._runtime_entities.clear()

    # --- inputs ------------------------------------------------------------------------------
    def on_image(self, message: Image) -> None:
        self._take_frame(message, lambda: image_to_rgb(message, self.param("max_image_bytes")))

    def on_compressed_image(self, message: CompressedImage) -> None:
        self._take_frame(message, lambda: compressed_to_rgb(message, self.param("max_image_bytes")))

    def _take_frame(self, message, decode) -> None:
        """Decode, sample to 4 Hz, pair with odometry, and add to the history once; reject bad frames."""
        self.counters["images_received"] += 1
        stamp_ns = stamp_to_ns(message.header.stamp)
        try:
            if not self.sampler.offer(stamp_ns):  # both camera callbacks share one exclusive group
                return
            rgb = decode()
            pose = self.odometry.pose_at(stamp_ns)
            self.predictor.add_frame(rgb, stamp_ns, pose, frame_id=message.header.frame_id)
        except NwmError as error:
            self.counters["images_rejected"] += 1
            self.get_logger().warning(f"rejected image: {error}", throttle_duration_sec=1.0)
            return
        self.counters["frames_kept"] += 1

    def on_odometry(self, message: Odometry) -> None:
        self.counters["odometry_received"] += 1
        try:
            self.odometry.add(stamp_to_ns(message.header.stamp), odometry_pose(message))
        except NwmError as error:
            self.counters["odometry_rejected"] += 1
            self.get_logger().warning(f"rejected odometry: {error}", throttle_duration_sec=1.0)
            return
        self.odometry_frame = message.header.frame_id or self.odometry_frame

    # --- requests ----------------------------------------------------------------------------
    def _ready_predictor(self) -> Predictor:
        predictor = self.predictor
        if predictor is None or self.state_label != "active":
            raise NwmError(f"not ready: node is {self.state_label}; configure and activate it first")
        if predictor.history_length == 0:
            raise NwmError("not ready: no camera frame has entered the history yet (topics image or image/compressed)")
        return predictor

    def _decode_goal(self, image: Image):
        return None if image.height == 0 else image_to_rgb(image, self.param("max_image_bytes"), "goal image")

    def _euler_steps(self, requested: int) -> int:
        steps = requested or self.predictor.euler_steps
        if not 1 <= steps <= 200:
            raise NwmError(f"euler_steps {steps} out of range 1..200")
        return steps

    def on_predict_futures(self, request: PredictFutures.Request, response: PredictFutures.Response):
        started = time.perf_counter()
        self.counters["requests"] += 1
        try:
            predictor = self._ready_predictor()
            if request.mode not in MODES:
                raise NwmError(f"mode {request.mode} unknown (MODE_DIRECT=0, MODE_ROLLOUT=1)")
            actions = candidates_to_array(request.candidates, self.param("max_candidates"), self.param("max_steps"))
            prediction = predictor.predict(actions, mode=MODES[request.mode], euler_steps=self._euler_steps(request.euler_steps),
                                           goal_rgb=self._decode_goal(request.goal), return_frames=request.return_frames)
        except NwmError as error:
            self.counters["requests_failed"] += 1
            response.success, response.message = False, str(error)
            return response
        stamp = ns_to_stamp(prediction.history_stamp_ns)
        response.success = True
        response.message = f"{len(actions)} candidates, {prediction.euler_steps} Euler steps, {MODES[request.mode]}"
        response.frames = [rgb_to_image(frame, stamp, prediction.frame_id) for frame in (prediction.frames if request.return_frames else [])]
        response.scores = [] if prediction.scores is None else prediction.scores.astype(np.float32).tolist()
        response.history_length = prediction.history_length
        response.history_stamp = stamp
        response.compute_ms = float(prediction.compute_ms)
        self.latency.add((time.perf_counter() - started) * 1e3)
        return response

    def on_plan(self, goal_handle):
        goal = goal_handle.request
        result = PlanTrajectory.Result()
        self.counters["requests"] += 1
        started = time.perf_counter()
        try:
            predictor = self._ready_predictor()
            goal_rgb = self._decode_goal(goal.goal_image)
            if goal_rgb is None:
                raise NwmError("goal_image is empty: planning needs a goal frame")
            if goal.num_candidates > self.param("max_candidates"):
                raise NwmError(f"num_candidates {goal.num_candidates} exceeds max_candidates={self.param('max_candidates')}")
            if goal.num_steps > self.param("max_steps"):
                raise NwmError(f"num_steps {goal.num_steps} exceeds max_steps={self.param('max_steps')}")
            plan = predictor.plan(goal_rgb, num_candidates=goal.num_candidates or None, num_steps=goal.num_steps or None,
                                  top_k=goal.top_k or None, iterations=goal.iterations or None,
                                  euler_steps=self._euler_steps(goal.euler_steps),
                                  on_iteration=lambda i, best: goal_handle.publish_feedback(
                                      PlanTrajectory.Feedback(iteration=i, best_score=float(best))))
        except NwmError as error:
            self.counters["requests_failed"] += 1
            goal_handle.abort()
            result.success, result.message = False, str(error)
            return result
        stamp = ns_to_stamp(plan.history_stamp_ns)
        result.success, result.message = True, f"planned {len(plan.actions)} steps in {plan.compute_ms:.0f} ms"
        result.path = poses_to_path(plan.poses, stamp, self.odometry_frame)
        result.actions = array_to_action_sequence(plan.actions)
        result.score = float(plan.score)
        result.predicted_goal = rgb_to_image(plan.predicted_goal, stamp, plan.frame_id)
        if self.state_label == "active":
            self.plan_publisher.publish(result.path)
            self.image_publisher.publish(result.predicted_goal)
        self.latency.add((time.perf_counter() - started) * 1e3)
        goal_handle.succeed()
        return result

    # --- diagnostics -------------------------------------------------------------------------
    def diagnostics(self) -> DiagnosticStatus:
        elapsed = max(time.monotonic() - self.started_at, 1e-9)
        p50, p95 = self.latency.percentiles()
        values = {**self.counters,
                  "image_rate_hz": f"{self.counters['images_received'] / elapsed:.2f}",
                  "kept_rate_hz": f"{self.counters['frames_kept'] / elapsed:.2f}",
                  "history_length": self.predictor.history_length if self.predictor else 0,
                  "cache_bytes": self.predictor.cache_nbytes() if self.predictor else 0,
                  "latency_p50_ms": f"{p50:.1f}", "latency_p95_ms": f"{p95:.1f}", "state": self.state_label}
        level = DiagnosticStatus.OK if self.predictor and self.predictor.history_length else DiagnosticStatus.WARN
        return DiagnosticStatus(level=level, name="nwm_node: world model", hardware_id="nwm",
                                message="serving" if level == DiagnosticStatus.OK else "waiting for camera frames",
                                values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])

    def publish_diagnostics(self) -> None:
        array = DiagnosticArray(status=[self.diagnostics()])
        array.header.stamp = self.get_clock().now().to_msg()
        self.diagnostics_publisher.publish(array)


def main(args: list[str] | None = None) -> int:
    """Run the node, configure and activate it, and spin until Ctrl-C."""
    rclpy.init(args=args)
    node = NwmNode()
    executor = ServingExecutor()
    executor.add_node(node)
    try:
        if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            return 1
        node.trigger_activate()
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())

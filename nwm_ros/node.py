"""`nwm_node`: a lifecycle node that keeps the history cache current and serves predictions.

It is a thin shell over `nwm_core.serving.Predictor`, split by concern: this file declares the
parameters and runs the lifecycle; `frame_intake` takes camera and odometry, `services` answers
~/predict_futures and ~/score_paths, `plan_action` runs ~/plan_trajectory, `route_action` runs
~/follow_route, `scan_intake` keeps the laser returns and `diagnostics` reports. Configure loads the
checkpoint, warms the model up and starts its background compile, and creates the publishers and the
diagnostics timer; activate waits for the planner's compile and creates the subscriptions; deactivate
destroys them; cleanup drops the model. The services and actions exist from construction so that a
request made before activation, or before the first frame, gets a clear "not ready".

Requests compute one at a time (one lock around every model call): a prediction or a path scoring
that arrives during a plan waits for it, and a second plan or route goal while one is accepted is
rejected. A plan checks for cancellation after every CEM iteration and then ends CANCELED.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, LaserScan

from nwm_core.errors import NwmError
from nwm_core.model.precision import CHOICES as DTYPE_CHOICES
from nwm_core.planning import PlanConfig
from nwm_core.planning.cem import GOAL_SCORES
from nwm_core.serving import FrameSampler, OdometryBuffer, Predictor, StreamCopies
from nwm_msgs.srv import PredictFutures, ScorePaths
from nwm_ros import diagnostics
from nwm_ros.camera_intake import PARAMETERS as CAMERA_PARAMETERS
from nwm_ros.camera_intake import CameraIntake, camera_info_topic
from nwm_ros.diagnostics import ArrivalWindow, LatencyWindow
from nwm_ros.executor import run_node
from nwm_ros.frame_intake import FrameIntake
from nwm_ros.lifecycle import guard_transition_ids
from nwm_ros.parameter_rules import ParameterRules, declare_parameters
from nwm_ros.parameters import float_range, int_range, read_only
from nwm_ros.plan_action import PlanAction
from nwm_ros.route_action import PARAMETERS as ROUTE_PARAMETERS
from nwm_ros.route_action import RouteAction, RouteViews
from nwm_ros.scan_intake import PARAMETERS as SCAN_PARAMETERS
from nwm_ros.scan_intake import ScanIntake
from nwm_ros.services import PredictionServices
from nwm_ros.shutdown import end_process

# The planner's candidates (and the demo's batch) alone by default: compiled, they are 1.2-1.3x faster, while a
# score_paths batch of 32 gains about 1.1x and a plan's final 1-candidate prediction ~10 ms. A compile running
# beside requests pauses for each, but they still take 1.5-1.9x their eager time, so none runs after activation
# unless asked for.
PLANNER_CANDIDATES = PlanConfig().candidates
COMPILE_DEFAULT = (PLANNER_CANDIDATES,)
IMAGE_TOPIC_TYPES = ("raw", "compressed", "both")
ZERO_STAMP_POLICIES = ("reject", "receive_time")
# Best effort takes both best-effort and reliable publishers (a reliable subscription refuses the former).
ODOMETRY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.VOLATILE)


PARAMETERS = {
    "checkpoint": ("", read_only("world-model checkpoint (.safetensors with its .json); "
                                 "empty = the embedded default")),
    "device": ("cpu", read_only("torch device for the model, e.g. cpu or cuda:0")),
    "image_topic_type": ("both", read_only("camera input: raw (image), compressed (image/compressed) or both")),
    "autostart": (True, read_only("configure and activate at start-up (false: wait for a lifecycle manager)")),
    "history_frames": (0, int_range("history frames kept in the cache; 0 = the checkpoint's serving default; "
                                    "set while unconfigured (read at configure)", 0, 128)),
    "dtype": ("auto", ParameterDescriptor(description="model precision: auto (bfloat16 where the hardware runs "
                                                      "it natively: AMX / AVX512-BF16 CPUs, bf16 CUDA GPUs; else "
                                                      "float32), float32 or bfloat16; set while unconfigured (read "
                                                      "at configure)")),
    "compile_candidates": (list(COMPILE_DEFAULT), ParameterDescriptor(description=(
        "candidate counts whose query path is compiled (inductor, 1.2-1.3x faster in bfloat16) on a background "
        "thread after configure, in this order; other counts, and these until compiled, run eagerly. Default: "
        "the planner's 120 (activation waits for it). A compile still running while requests are served pauses "
        "for each of them and runs on idle CPU, but requests meanwhile take 1.5-1.9x their eager time. [0] = never; "
        "set while unconfigured (read at configure)"))),
    "compile_wait_s": (180.0, float_range("activation waits up to this long for the planner's 120 candidates to be "
                                         "compiled (where listed), so the first plan runs as fast as later ones; "
                                         "0 = activate at once and serve eagerly until compiled", 0.0, 3600.0)),
    "sample_rate_hz": (4.0, float_range("rate at which camera frames enter the history (the model's 4 Hz)",
                                        0.5, 30.0)),
    "unseen_columns": ("serving", ParameterDescriptor(description="predicted frames where a candidate's turn brings "
                                                                  "new view in: predicted (the model's guess), "
                                                                  "hidden (the latents' mean, grey) or serving (the "
                                                                  "checkpoint's choice); scores and plans always read "
                                                                  "the whole prediction")),
    "euler_steps": (0, int_range("Euler steps when a request says 0; 0 = the checkpoint's serving default", 0, 200)),
    "max_candidates": (256, int_range("largest candidate batch a request may carry", 1, 4096)),
    "max_steps": (16, int_range("most action steps per candidate", 1, 64)),
    "max_iterations": (100, int_range("most CEM iterations a plan goal may ask for", 1, 1000)),
    "plan_motion_prior_weight": (PlanConfig().motion_prior_weight,
                                 float_range("CEM's prior on keeping the current motion: elites minimise goal score "
                                             "+ weight x squared deviation in prior stds (0 = goal score alone)",
                                             0.0, 100.0)),
    "goal_score": (PlanConfig().goal_score, ParameterDescriptor(description=(
        "what CEM ranks candidates by: cosine (1 - the pooled cosine to the goal latent) or learned (the learned "
        "goal distance, metres to go)"))),
    **SCAN_PARAMETERS,
    **CAMERA_PARAMETERS,
    **ROUTE_PARAMETERS,
    "max_image_bytes": (8 * 1024 * 1024, int_range("largest image (raw or compressed, bytes) accepted on any input",
                                                   1024, 256 * 1024 * 1024)),
    "base_frame": ("base_link", ParameterDescriptor(description="robot frame: odometry child_frame_id must match it "
                                                                "(empty child_frame_id is taken as it); plans without "
                                                                "odometry use it")),
    "predicted_frame_id": ("", ParameterDescriptor(description="frame id of predicted images and their CameraInfo; "
                                                               "empty = the camera's frame id")),
    "plan_action_name": ("~/plan_trajectory", read_only("name of the PlanTrajectory action server (rclpy applies "
                                                        "no -r remap to action names; set this instead)")),
    "hardware_id": ("nwm", ParameterDescriptor(description="hardware_id of the /diagnostics status (the status is "
                                                          "named after the node's fully qualified name)")),
    "zero_stamp": ("reject", ParameterDescriptor(description="inputs stamped 0 (unset): reject (counted; only the "
                                                             "first message of a stream may be stamped 0) or "
                                                             "receive_time (stamp them with the node clock on "
                                                             "arrival)")),
    "time_jump_threshold_s": (1.0, float_range("an image or odometry stamp this far behind the newest one resets the "
                                               "history (bag --loop, sim reset); smaller steps back are rejected",
                                               0.01, 3600.0)),
    "diagnostics_period_s": (1.0, float_range("period of /diagnostics messages", 0.1, 60.0)),
    "rate_window_s": (5.0, float_range("window of the input rates reported in /diagnostics", 0.5, 60.0)),
    "stale_warn_s": (1.0, float_range("diagnostics WARN when no frame entered the history for this long",
                                      0.05, 600.0)),
    "stale_error_s": (5.0, float_range("diagnostics ERROR when no frame entered the history for this long",
                                       0.1, 3600.0)),
}
UNSEEN_COLUMNS = {"serving": None, "predicted": False, "hidden": True}  # None: the checkpoint's serving choice
# settable only while unconfigured; everything not read-only applies at once
CONFIGURE_TIME = {"history_frames", "dtype", "compile_candidates", "scan_topic"}
RULES = ParameterRules(choices={"image_topic_type": IMAGE_TOPIC_TYPES, "dtype": DTYPE_CHOICES,
                                "unseen_columns": tuple(UNSEEN_COLUMNS), "goal_score": GOAL_SCORES,
                                "zero_stamp": ZERO_STAMP_POLICIES},
                       configure_time=frozenset(CONFIGURE_TIME), ordered=(("stale_warn_s", "stale_error_s"),),
                       checks={"compile_candidates": lambda counts: compile_counts_problem(list(counts))})


def compile_counts_problem(counts: list[int]) -> str | None:
    """Why `compile_candidates` cannot be used: [0] is "never", otherwise each count in 1..4096."""
    if counts == [0]:
        return None
    if not counts or not all(1 <= count <= 4096 for count in counts):
        return f"{counts} must be [0] (never) or counts in 1..4096"
    return None


class NwmNode(FrameIntake, PredictionServices, PlanAction, RouteAction, LifecycleNode):
    def __init__(self, **kwargs):
        super().__init__("nwm_node", **kwargs)
        guard_transition_ids(self)
        # start-up values rclpy refuses (type, range) are declared at their defaults; configure refuses them
        self.startup_problems = declare_parameters(self, PARAMETERS)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self.predictor: Predictor | None = None
        self.state_label = "unconfigured"
        self.counters = {"images_received": 0, "frames_kept": 0, "images_skipped": 0, "images_rejected": 0,
                         "odometry_received": 0, "odometry_rejected": 0, "requests": 0, "requests_failed": 0,
                         "plans_canceled": 0, "plans_rejected_busy": 0, "routes_canceled": 0, "routes_lost": 0,
                         "routes_rejected_busy": 0, "route_rejoin_plans": 0, "history_resets": 0}
        self.last_history_reset = ""
        self.warmup_s = 0.0  # seconds configure spent warming the eager path
        self.monotonic: Callable[[], float] = time.monotonic  # one clock for arrivals and diagnostics (tests move it)
        self.active_since = self.monotonic()
        self.latency = LatencyWindow()
        self.arrivals = {"image": ArrivalWindow(), "kept": ArrivalWindow(), "odometry": ArrivalWindow()}
        self.odometry = OdometryBuffer()
        self.odometry_frame = "odom"
        self.odometry_twist: tuple[float, float] | None = None  # (speed, yaw rate) of the newest odometry: CEM's centre
        self.sampler = FrameSampler()
        self.scan_intake = ScanIntake(self.param, lambda stamp_ns: self.odometry.pose_at(stamp_ns),
                                      lambda header, last_ns: self._input_stamp(header, "scan", last_ns),
                                      lambda: self.monotonic(), self.get_logger())
        self.camera_intake = CameraIntake(self.param, lambda: self.monotonic(), self.get_logger())
        self._input_subscriptions: list = []
        self.copies = StreamCopies()
        self.plan_publisher = self.image_publisher = self.image_info_publisher = None
        self.diagnostics_publisher = self.diagnostics_timer = None
        self._warned_child_frame = False

        # One request computes at a time (two cores gain nothing from concurrent model calls):
        # `_compute` serialises the service and the action's execute (which rclpy runs as an
        # executor task outside any callback group), and a second plan goal is rejected while one
        # is accepted. The service and the action server have their own groups, so a cancel
        # reaches the action server while a prediction waits; camera, odometry and diagnostics
        # have theirs, so they keep flowing on the executor's other threads while a request computes.
        self._compute = threading.Lock()
        self._plan_slot = threading.Lock()
        self._plan_busy = False
        # the diagnostics timer runs on another executor thread than the lifecycle transitions: a report being
        # published while cleanup destroyed its publisher raised InvalidHandle out of the executor's spin
        self._diagnostics_lock = threading.Lock()
        self.input_group = MutuallyExclusiveCallbackGroup()
        self.request_group = MutuallyExclusiveCallbackGroup()
        self.action_group = MutuallyExclusiveCallbackGroup()
        self.diagnostics_group = MutuallyExclusiveCallbackGroup()
        self.create_service(PredictFutures, "~/predict_futures", self.on_predict_futures,
                            callback_group=self.request_group)
        self.create_service(ScorePaths, "~/score_paths", self.on_score_paths, callback_group=self.request_group)
        self.plan_server = self._plan_server(self.param("plan_action_name"))
        self.route_views = RouteViews()  # the kept frames a followed route localises
        self.route_server = self._route_server(self.param("route_action_name"))

    def param(self, name: str):
        return self.get_parameter(name).value

    # --- parameters --------------------------------------------------------------------------
    def _check_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """Refuse, with a reason, what cannot take effect now; ranges are checked by the descriptors."""
        current = {name: self.param(name) for name in ("stale_warn_s", "stale_error_s")}
        reason = RULES.refusal({p.name: p.value for p in parameters}, current, self.state_label)
        return SetParametersResult(successful=reason is None, reason=reason or "")

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        """Apply accepted sets at once; the limits (max_*, frames, policies) are read on every use."""
        for parameter in parameters:
            name, value = parameter.name, parameter.value
            self.startup_problems.pop(name, None)  # a set that passed replaces a refused start-up value
            if name == "sample_rate_hz":
                self.sampler.rate_hz = value
            elif name == "euler_steps" and self.predictor is not None:
                self.predictor.set_default_euler_steps(value)
            elif name == "unseen_columns" and self.predictor is not None:
                self.predictor.set_hide_unseen(UNSEEN_COLUMNS[value])
            elif name == "diagnostics_period_s" and self.diagnostics_timer is not None:
                self.diagnostics_timer.timer_period_ns = int(value * 1e9)

    # --- lifecycle ---------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.state_label = "configuring"
        try:
            # start-up values skip the set callback: the same rules here, one line naming the parameter
            refusal = RULES.startup_refusal({name: self.param(name) for name in PARAMETERS}, self.startup_problems)
            if refusal:
                raise NwmError(refusal)
            self.predictor = Predictor.load(self.param("checkpoint") or None, device=self.param("device"),
                                            history_frames=self.param("history_frames"),
                                            euler_steps=self.param("euler_steps"), dtype=self.param("dtype"),
                                            hide_unseen=UNSEEN_COLUMNS[self.param("unseen_columns")])
            self._start_serving()
        except NwmError as error:
            self.get_logger().error(f"configure failed: {error}")
            self.predictor, self.state_label = None, "unconfigured"
            return TransitionCallbackReturn.FAILURE
        self._reset_inputs()
        self.plan_publisher = self.create_lifecycle_publisher(Path, "~/plan", 10)
        self.image_publisher = self.create_lifecycle_publisher(Image, "~/predicted_image", 10)
        self.image_info_publisher = self.create_lifecycle_publisher(CameraInfo, "~/predicted_image/camera_info", 10)
        self.diagnostics_publisher = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.diagnostics_timer = self.create_timer(self.param("diagnostics_period_s"), self.publish_diagnostics,
                                                   callback_group=self.diagnostics_group)
        self.get_logger().info(f"configured: {self.predictor.describe()}")
        self.state_label = "inactive"
        return TransitionCallbackReturn.SUCCESS

    def _start_serving(self) -> None:
        """Warm the eager path for the counts clients send first (so the first request pays no one-off costs),
        then compile `compile_candidates` on a background thread. A compile that fails (no C++ compiler, an
        inductor bug) costs that count its speed-up, not the node: it is served eagerly and the log says why."""
        counts = [count for count in self.param("compile_candidates") if count]
        # the compiled counts, and what a plan and a path scoring ask beside them: a plan's final single
        # prediction, a score_paths batch of 32 (a first call of an unwarmed shape paid ~0.4 s more)
        self.warmup_s = self.predictor.warm_up([*counts, *COMPILE_DEFAULT, 32, 1])  # warm_up takes each once
        message = f"warmed up in {self.warmup_s:.1f} s"
        if counts:
            self.predictor.compile_in_background(counts, on_done=self._compiled,
                                                 before_serving=self._counts_activation_waits_for(counts))
            message += f"; compiling the query path for {', '.join(map(str, counts))} candidates in the background"
        self.get_logger().info(message)

    def _compiled(self, count: int, state: str, seconds: float, error: str) -> None:
        if state == "failed":
            self.get_logger().warning(f"compiling for {count} candidates failed, serving them eagerly: {error}")
        elif state == "ready":
            self.get_logger().info(f"compiled the query path for {count} candidates in {seconds:.1f} s")

    def _counts_activation_waits_for(self, counts) -> list[int]:
        """The planner's count, where it is compiled and `compile_wait_s` is set (`_await_planner_compile`)."""
        return [PLANNER_CANDIDATES] if PLANNER_CANDIDATES in counts and self.param("compile_wait_s") else []

    def _await_planner_compile(self) -> None:
        """Activation waits (up to `compile_wait_s`) for the planner's candidate count, so its first plan and a
        predict of its size run as fast as later ones; the other counts keep compiling while the node serves."""
        background, wait_s = self.predictor.background_compile, self.param("compile_wait_s")
        if background is None or not self._counts_activation_waits_for(background.counts):
            return
        started = time.monotonic()
        done = background.wait([PLANNER_CANDIDATES], wait_s)
        waited = f"{time.monotonic() - started:.1f} s for the planner's compile ({background.describe()})"
        if done:
            self.get_logger().info(f"activating after {waited}")
        else:
            self.get_logger().warning(f"activating after {waited}: compile_wait_s={wait_s:g} passed; serving eagerly "
                                      "until it is ready")

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._await_planner_compile()
        kind = self.param("image_topic_type")
        if kind in ("raw", "both"):
            self._input_subscriptions.append(self.create_subscription(Image, "image", self.on_image,
                                                                      qos_profile_sensor_data,
                                                                      callback_group=self.input_group))
        if kind in ("compressed", "both"):
            self._input_subscriptions.append(self.create_subscription(CompressedImage, self.compressed_topic(),
                                                                      self.on_compressed_image, qos_profile_sensor_data,
                                                                      callback_group=self.input_group))
        self._input_subscriptions.append(self.create_subscription(Odometry, "odom", self.on_odometry, ODOMETRY_QOS,
                                                            callback_group=self.input_group))
        self._input_subscriptions.append(self.create_subscription(
            CameraInfo, camera_info_topic(self.param("camera_info_topic"), self.resolve_topic_name("image")),
            self.camera_intake.on_camera_info, qos_profile_sensor_data, callback_group=self.input_group))
        if self.param("scan_topic"):
            self._input_subscriptions.append(self.create_subscription(LaserScan, self.param("scan_topic"),
                                                                      self.scan_intake.on_scan, qos_profile_sensor_data,
                                                                      callback_group=self.input_group))
        self.active_since = self.monotonic()
        self.state_label = "active"
        return super().on_activate(state)  # activates the lifecycle publishers

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.state_label = "inactive"  # a running plan sees it and stops after its current iteration
        self._destroy_subscriptions()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._destroy_runtime_entities()
        if self.predictor is not None:
            self.predictor.stop()  # and the compiles not yet started
        self.predictor, self.state_label = None, "unconfigured"
        return TransitionCallbackReturn.SUCCESS

    def interrupt(self) -> None:
        """SIGINT / SIGTERM, with the context still up: model calls in flight (predictions and plans) end at their
        next Euler step and a plan between CEM iterations at once, each answered as failed; later requests are
        refused."""
        self.state_label = "shutting down"
        if self.predictor is not None:
            self.predictor.stop()

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._destroy_runtime_entities()
        self.state_label = "finalized"
        return TransitionCallbackReturn.SUCCESS

    def compressed_topic(self) -> str:
        """`image/compressed` follows a remapped `image` (image_transport's layout) unless remapped itself."""
        if self.resolve_topic_name("image/compressed") != self.resolve_topic_name("image/compressed", only_expand=True):
            return self.resolve_topic_name("image/compressed")
        return self.resolve_topic_name("image") + "/compressed"

    def _destroy_subscriptions(self) -> None:
        # through the node, so the executor drops them from its wait set (entity.destroy() alone left
        # them there, and the next wait raised InvalidHandle and ended the process)
        for subscription in self._input_subscriptions:
            self.destroy_subscription(subscription)
        self._input_subscriptions.clear()

    def _destroy_runtime_entities(self) -> None:
        self._destroy_subscriptions()
        for publisher in (self.plan_publisher, self.image_publisher, self.image_info_publisher):
            if publisher is not None:
                self.destroy_lifecycle_publisher(publisher)
        self.plan_publisher = self.image_publisher = self.image_info_publisher = None
        with self._diagnostics_lock:
            if self.diagnostics_publisher is not None:
                self.destroy_publisher(self.diagnostics_publisher)
            if self.diagnostics_timer is not None:
                self.destroy_timer(self.diagnostics_timer)
            self.diagnostics_publisher = self.diagnostics_timer = None

    # --- diagnostics -------------------------------------------------------------------------
    def diagnostics(self) -> DiagnosticStatus:
        return diagnostics.status(self, self.monotonic())

    def publish_diagnostics(self) -> None:
        with self._diagnostics_lock:  # never a publisher that cleanup is destroying
            if self.diagnostics_publisher is None:
                return
            array = DiagnosticArray(status=[self.diagnostics()])
            array.header.stamp = self.get_clock().now().to_msg()
            self.diagnostics_publisher.publish(array)


def bring_up(node: NwmNode) -> bool:
    """With `autostart` (the default) configure and activate; without it leave the node to a lifecycle
    manager (Nav2's lifecycle_manager drives ~/change_state). False when a transition failed."""
    if not node.param("autostart"):
        node.get_logger().info("autostart is false: unconfigured, waiting for a lifecycle manager")
        return True
    if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
        return False
    return node.trigger_activate() == TransitionCallbackReturn.SUCCESS


def main(args: list[str] | None = None) -> int:
    """Run the node, bring it up (configure and activate unless autostart is false), and spin until Ctrl-C."""
    return end_process(run_node(NwmNode, args, start=bring_up, interrupt=NwmNode.interrupt))


if __name__ == "__main__":
    sys.exit(main())

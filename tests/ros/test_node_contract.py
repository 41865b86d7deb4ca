"""nwm_node as a well-behaved Jazzy node, launch-free: lifecycle, cancel, one request at a
time, runtime parameters, time jumps, zero stamps, plans without odometry, stale inputs, names and QoS.

Each test drives the node the way a ROS 2 user would (topics, services, actions, lifecycle and
parameter services from a client node) on its own Context and domain id (see conftest.py).
"""

from __future__ import annotations

import ast
import threading
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import torch
from action_msgs.msg import GoalStatus
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from nav_msgs.msg import Odometry
from rclpy.action import ActionClient
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import qos_profile_sensor_data
from ros_graph import (
    STEP_NS,
    TIMEOUT_S,
    ComputeProbe,
    camera_info,
    activate,
    call,
    camera_frame,
    candidates,
    goal_image,
    odometry,
    send_plan,
    spin_until,
    stream,
    unconfigured_beside_manager,
    wait_result,
)
from sensor_msgs.msg import Image

from nwm_msgs.action import PlanTrajectory
from nwm_msgs.srv import PredictFutures
from nwm_ros.conversions import ns_to_stamp, rgb_to_image, stamp_to_ns
from nwm_ros.executor import ServingExecutor
from nwm_ros.node import NwmNode

ROOT = Path(__file__).resolve().parents[2]
QUICK_S = 5.0  # how long to wait for something that must not happen, or that happens at once when it works
BASE_NS = 10**9 * 100  # ros_graph.stream's first stamp


# --- 1: lifecycle ---------------------------------------------------------------------------------
def test_deactivate_cleanup_and_configure_again_keep_the_node_serving(graph):
    executor, node, client_node = graph
    activate(node)
    stream(executor, node, client_node, 2)
    images = client_node.create_publisher(Image, "image", qos_profile_sensor_data)
    assert spin_until(executor, lambda: images.get_subscription_count() == 1)

    assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    # the executor keeps waiting on the node: no destroyed handle may be left in its wait set
    assert spin_until(executor, lambda: images.get_subscription_count() == 0, timeout_s=QUICK_S)
    service = client_node.create_client(PredictFutures, "/nwm_node/predict_futures")
    response = call(executor, service, PredictFutures.Request(candidates=candidates(1)))
    assert not response.success and "inactive" in response.message

    assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
    assert node.predictor is None
    activate(node)
    stream(executor, node, client_node, 2, base_ns=BASE_NS + 10 * STEP_NS)
    response = call(executor, service, PredictFutures.Request(candidates=candidates(1)))
    assert response.success and response.history_length == 2, response.message
    assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS  # and back, twice over
    assert spin_until(executor, lambda: images.get_subscription_count() == 1)


def test_cleanup_while_a_diagnostics_report_is_built_waits_for_it_to_be_published(graph):
    """The diagnostics timer runs on its own executor thread: cleanup must not destroy the publisher under a report
    being published (a full run saw InvalidHandle raised out of the executor's spin)."""
    executor, node, client_node = graph
    activate(node)
    building, release, errors = threading.Event(), threading.Event(), []
    status = node.diagnostics

    def slow_status():
        building.set()
        release.wait(TIMEOUT_S)
        return status()

    def publish():
        try:
            node.publish_diagnostics()
        except Exception as error:  # noqa: BLE001 - the test reports it
            errors.append(error)

    node.diagnostics = slow_status
    reporter = threading.Thread(target=publish)
    reporter.start()
    assert building.wait(TIMEOUT_S)
    node.trigger_deactivate()
    cleanup = threading.Thread(target=node.trigger_cleanup)
    cleanup.start()
    cleanup.join(timeout=QUICK_S)  # without the lock, cleanup destroys the publisher now
    release.set()
    reporter.join(TIMEOUT_S)
    cleanup.join(TIMEOUT_S)
    assert not errors, errors
    assert node.predictor is None and node.diagnostics_publisher is None


def test_a_lifecycle_manager_drives_a_node_with_autostart_off(ros_context, checkpoint):
    """autostart:=false leaves the node unconfigured for Nav2's lifecycle manager, which uses these services."""
    from nwm_ros.node import bring_up

    executor, node, manager = unconfigured_beside_manager(ros_context, checkpoint)
    try:
        assert bring_up(node) is True and node.state_label == "unconfigured"
        get_state = manager.create_client(GetState, "/nwm_node/get_state")
        change_state = manager.create_client(ChangeState, "/nwm_node/change_state")
        assert call(executor, get_state, GetState.Request()).current_state.id == State.PRIMARY_STATE_UNCONFIGURED
        for transition in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
            assert call(executor, change_state, ChangeState.Request(transition=Transition(id=transition))).success
            if transition == Transition.TRANSITION_CONFIGURE:  # lifecycle publishers exist from configure ...
                assert spin_until(executor, lambda: node.count_publishers("/nwm_node/plan") == 1)
                assert node.count_subscribers("/image") == 0
        assert spin_until(executor, lambda: node.count_subscribers("/image") == 1)  # ... subscriptions from activate
        assert call(executor, get_state, GetState.Request()).current_state.id == State.PRIMARY_STATE_ACTIVE
    finally:
        executor.shutdown(timeout_sec=2.0)
        manager.destroy_node()
        node.destroy_node()


def test_autostart_configures_and_activates(ros_context, checkpoint):
    from nwm_ros.node import bring_up

    node = NwmNode(context=ros_context, parameter_overrides=[Parameter("checkpoint", value=checkpoint)])
    try:
        assert node.param("autostart") is True
        assert bring_up(node) is True and node.state_label == "active"
    finally:
        node.destroy_node()


def test_a_bad_unseen_columns_value_at_start_up_fails_configure_with_a_reason(ros_context, checkpoint):
    node = NwmNode(context=ros_context, parameter_overrides=[Parameter("checkpoint", value=checkpoint),
                                                             Parameter("autostart", value=False),
                                                             Parameter("unseen_columns", value="blurred")])
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert node.predictor is None and node.state_label == "unconfigured"
        node.set_parameters([Parameter("unseen_columns", value="hidden")])
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS and node.predictor.hide_unseen is True
    finally:
        node.destroy_node()


# --- 2, 3: cancel, one request at a time -----------------------------------------------------------
def test_cancel_ends_a_plan_canceled_between_iterations(graph):
    executor, node, client_node = graph
    activate(node)
    stream(executor, node, client_node, 2)
    assert node.set_parameters([Parameter("max_iterations", value=100)])[0].successful
    action = ActionClient(client_node, PlanTrajectory, "/nwm_node/plan_trajectory")
    feedback: list[int] = []
    handle = send_plan(executor, action, lambda m: feedback.append(m.feedback.iteration), goal_image=goal_image(),
                       num_candidates=4, iterations=100, euler_steps=2)
    assert handle.accepted
    assert spin_until(executor, lambda: feedback)  # the plan is computing
    cancel = handle.cancel_goal_async()
    outcome = wait_result(executor, handle)
    assert outcome.status == GoalStatus.STATUS_CANCELED, f"status {outcome.status}: {outcome.result.message}"
    assert not outcome.result.success and "cancel" in outcome.result.message
    assert cancel.done() and len(cancel.result().goals_canceling) == 1 and len(feedback) < 100
    # the node is free again: the next plan runs to the end
    assert wait_result(executor, send_plan(executor, action, goal_image=goal_image(), num_candidates=4,
                                           top_k=2)).status == GoalStatus.STATUS_SUCCEEDED


def test_requests_compute_one_at_a_time_and_a_second_plan_is_rejected(graph):
    executor, node, client_node = graph
    activate(node)
    stream(executor, node, client_node, 2)
    probe, release = ComputeProbe(), threading.Event()
    plan = node.predictor.plan

    def held_plan(*args, **kwargs):
        """The plan stays in compute until the test has sent the others, however fast this machine is."""
        result = plan(*args, **kwargs)
        release.wait(TIMEOUT_S)
        return result
    node.predictor.predict = probe.wrap(node.predictor.predict)
    node.predictor.plan = probe.wrap(held_plan)
    service = client_node.create_client(PredictFutures, "/nwm_node/predict_futures")
    assert service.wait_for_service(timeout_sec=TIMEOUT_S)
    action = ActionClient(client_node, PlanTrajectory, "/nwm_node/plan_trajectory")
    feedback: list[int] = []
    first = send_plan(executor, action, lambda m: feedback.append(m.feedback.iteration), goal_image=goal_image(),
                      num_candidates=4, iterations=2)
    assert first.accepted
    assert spin_until(executor, lambda: feedback)  # the plan is computing: ask for a prediction and a second plan
    requests = node.counters["requests"]
    prediction = service.call_async(PredictFutures.Request(candidates=candidates(8)))
    assert spin_until(executor, lambda: node.counters["requests"] > requests)  # the prediction reached the node
    second = action.send_goal_async(PlanTrajectory.Goal(goal_image=goal_image(), num_candidates=4, top_k=2))
    executor.spin_until_future_complete(second, timeout_sec=TIMEOUT_S)
    assert not prediction.done()  # ... and waits its turn ...
    release.set()
    assert wait_result(executor, first).status == GoalStatus.STATUS_SUCCEEDED
    executor.spin_until_future_complete(prediction, timeout_sec=TIMEOUT_S)
    assert prediction.result().success, prediction.result().message  # ... and is then answered
    assert not second.result().accepted  # a second plan while one runs is refused
    assert probe.peak == 1, "two requests computed at the same time"


# --- 4: parameters --------------------------------------------------------------------------------
def test_runtime_parameter_sets_take_effect_or_are_refused_with_a_reason(graph):
    executor, node, client_node = graph
    activate(node)
    stream(executor, node, client_node, 2)
    parameters = AsyncParameterClient(client_node, "nwm_node")
    assert parameters.wait_for_services(timeout_sec=TIMEOUT_S)

    def set_parameters(**values):
        future = parameters.set_parameters([Parameter(k, value=v) for k, v in values.items()])
        executor.spin_until_future_complete(future, timeout_sec=TIMEOUT_S)
        return future.result().results

    results = set_parameters(sample_rate_hz=2.0, euler_steps=3, diagnostics_period_s=0.2, max_candidates=4)
    assert all(r.successful for r in results), [r.reason for r in results]
    assert node.sampler.rate_hz == 2.0
    assert node.diagnostics_timer.timer_period_ns == 200_000_000
    service = client_node.create_client(PredictFutures, "/nwm_node/predict_futures")
    response = call(executor, service, PredictFutures.Request(candidates=candidates(2)))
    assert response.success and "3 Euler steps" in response.message, response.message
    response = call(executor, service, PredictFutures.Request(candidates=candidates(5)))
    assert not response.success and "max_candidates=4" in response.message

    (refused,) = set_parameters(history_frames=8)
    assert not refused.successful and "configure" in refused.reason
    assert node.param("history_frames") == 0 and node.predictor.history_frames == 4
    (back,) = set_parameters(euler_steps=0)  # 0 = the checkpoint's default again
    assert back.successful
    response = call(executor, service, PredictFutures.Request(candidates=candidates(2)))
    assert "2 Euler steps" in response.message, response.message
    serving = node.predictor.trained.serving["hide_unseen"]
    for choice, hide in (("hidden", True), ("predicted", False), ("serving", serving)):
        (accepted,) = set_parameters(unseen_columns=choice)
        assert accepted.successful and node.predictor.hide_unseen is hide, (choice, accepted.reason)
    (unknown,) = set_parameters(unseen_columns="blurred")
    assert not unknown.successful and "hidden" in unknown.reason
    (weight,) = set_parameters(plan_motion_prior_weight=-1.0)
    assert not weight.successful  # the descriptor's range

    # configure-time parameters can be set while unconfigured, and configure uses them
    assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
    (accepted,) = set_parameters(history_frames=8)
    assert accepted.successful, accepted.reason
    (unknown,) = set_parameters(dtype="float16")
    assert not unknown.successful and "bfloat16" in unknown.reason
    set_parameters(sample_rate_hz=4.0)  # every frame of `stream` enters the history
    # the precision and the compiled batch round-trip into the served model
    for round_, (dtype, compiled) in enumerate((("float32", [0]), ("bfloat16", [2])), 1):
        (accepted, compile_accepted) = set_parameters(dtype=dtype, compile_candidates=compiled)
        assert accepted.successful and compile_accepted.successful, (accepted.reason, compile_accepted.reason)
        activate(node)
        assert node.predictor.history_frames == 8 and node.predictor.model.dtype == getattr(torch, dtype)
        background = node.predictor.background_compile
        assert (background is None) == (compiled == [0])
        if background is not None:
            assert background.wait(compiled, 120.0) and background.states == {2: "ready"}, background.describe()
        assert node.predictor.compiled_candidates == [c for c in compiled if c]
        stream(executor, node, client_node, 2, start=10 * round_)  # stamps after the earlier streams'
        response = call(executor, service, PredictFutures.Request(candidates=candidates(2)))
        assert response.success, response.message
        for name, value in (("dtype", "float32"), ("compile_candidates", [3])):
            (refused,) = set_parameters(**{name: value})
            assert not refused.successful and "configure" in refused.reason
        assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS


# --- 5, 7: time -----------------------------------------------------------------------------------
def test_a_clock_jump_back_resets_the_history_with_a_log_line_and_diagnostics(graph, capfd):
    executor, node, client_node = graph
    activate(node)
    stream(executor, node, client_node, 3)
    assert node.predictor.history_length == 3
    stream(executor, node, client_node, 2, base_ns=10**9 * 5)  # a bag --loop or a sim reset: 95 s back
    assert node.predictor.history_length == 2
    service = client_node.create_client(PredictFutures, "/nwm_node/predict_futures")
    response = call(executor, service, PredictFutures.Request(candidates=candidates(1)))
    assert response.success and stamp_to_ns(response.history_stamp) == 10**9 * 5 + STEP_NS
    # the node's console log, read at the file descriptor: /rosout is keyed by logger name across the process,
    # and the many `nwm_node`s this suite creates made its delivery to a test subscriber unreliable
    console = []
    def logged() -> bool:
        console.append(capfd.readouterr().err)
        return "[nwm_node]: history reset: odometry stamp jumped back 95.500 s" in "".join(console)
    assert spin_until(executor, logged), "".join(console)
    values = {v.key: v.value for v in node.diagnostics().values}
    assert values["history_resets"] == "1" and "back" in values["last_history_reset"]


def test_zero_stamped_frames_after_the_first_are_counted_as_rejected_or_take_receive_time(graph):
    executor, node, client_node = graph
    activate(node)
    images = client_node.create_publisher(Image, "image", qos_profile_sensor_data)
    assert spin_until(executor, lambda: images.get_subscription_count() > 0)
    for i in range(4):  # a camera that never stamps: t = 0 is a time once (a bag or sim starting at 0), then not
        images.publish(rgb_to_image(camera_frame(i), ns_to_stamp(0), "camera"))
    assert spin_until(executor, lambda: node.counters["images_rejected"] == 3, timeout_s=QUICK_S)
    assert node.counters["frames_kept"] == 1 and node.counters["images_received"] == 4

    assert node.set_parameters([Parameter("zero_stamp", value="receive_time")])[0].successful
    before = node.get_clock().now().nanoseconds
    images.publish(rgb_to_image(camera_frame(5), ns_to_stamp(0), "camera"))
    assert spin_until(executor, lambda: node.counters["frames_kept"] == 2)
    assert node.predictor.snapshot().stamp_ns >= before
    assert not node.set_parameters([Parameter("zero_stamp", value="guess")])[0].successful


# --- 8: plan without odometry ---------------------------------------------------------------------
def test_a_plan_without_odometry_comes_back_in_the_robot_frame_and_says_so(graph):
    executor, node, client_node = graph
    activate(node)
    stream(executor, node, client_node, 2, with_odometry=False)
    action = ActionClient(client_node, PlanTrajectory, "/nwm_node/plan_trajectory")
    outcome = wait_result(executor, send_plan(executor, action, goal_image=goal_image(), num_candidates=6, top_k=2))
    result = outcome.result
    assert result.success and "no odometry" in result.message, result.message
    assert result.path.header.frame_id == "base_link"
    first, step = result.path.poses[0].pose.position, result.actions.steps[0]
    assert (first.x, first.y) == pytest.approx((step.dx, step.dy), abs=1e-6)  # starts at the robot, not odom's origin


# --- 6: diagnostics -------------------------------------------------------------------------------
def test_diagnostics_use_windowed_rates_and_go_warn_then_error_when_the_camera_falls_silent(graph):
    executor, node, client_node = graph
    activate(node)
    assert node.diagnostics().level == DiagnosticStatus.WARN  # no frame yet
    stream(executor, node, client_node, 3)
    status = node.diagnostics()
    assert status.level == DiagnosticStatus.WARN and "no valid camera info" in status.message  # none published
    node.camera_intake.on_camera_info(camera_info(64, 48, 90.0))  # the stream's frames are 64 x 48
    status = node.diagnostics()
    values = {v.key: v.value for v in status.values}
    assert status.level == DiagnosticStatus.OK, status.message
    assert float(values["image_rate_hz"]) > 0 and float(values["image_age_s"]) < 1.0

    now = time.monotonic()
    node.monotonic = lambda: now + 2.0  # the camera silent for 2 s: WARN
    status = node.diagnostics()
    assert status.level == DiagnosticStatus.WARN and "camera" in status.message, status.message
    node.monotonic = lambda: now + 6.0  # silent for 6 s: ERROR, and the windowed rate has gone to 0
    status = node.diagnostics()
    values = {v.key: v.value for v in status.values}
    assert status.level == DiagnosticStatus.ERROR and "camera silent" in status.message, status.message
    assert float(values["image_rate_hz"]) == 0.0 and float(values["image_age_s"]) >= 6.0

    reports: list[DiagnosticArray] = []
    client_node.create_subscription(DiagnosticArray, "/diagnostics", reports.append, 10)
    assert spin_until(executor, lambda: any(r.status[0].level == DiagnosticStatus.ERROR for r in reports))


# --- 10: names, QoS, package.xml ------------------------------------------------------------------
def test_remapping_image_moves_image_compressed_with_it(ros_context, checkpoint):
    executor = ServingExecutor(context=ros_context)
    node = NwmNode(context=ros_context, cli_args=["--ros-args", "-r", "image:=/camera/image_raw"],
                   parameter_overrides=[Parameter("checkpoint", value=checkpoint)])
    executor.add_node(node)
    try:
        activate(node)
        assert spin_until(executor, lambda: node.count_subscribers("/camera/image_raw") == 1)
        assert spin_until(executor, lambda: node.count_subscribers("/camera/image_raw/compressed") == 1,
                          timeout_s=QUICK_S)
        assert node.count_subscribers("/image/compressed") == 0
    finally:
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()


def test_an_explicit_image_compressed_remap_still_wins(ros_context, checkpoint):
    executor = ServingExecutor(context=ros_context)
    node = NwmNode(context=ros_context, cli_args=["--ros-args", "-r", "image:=/camera/image_raw",
                                                  "-r", "image/compressed:=/jpeg"],
                   parameter_overrides=[Parameter("checkpoint", value=checkpoint)])
    executor.add_node(node)
    try:
        activate(node)
        assert spin_until(executor, lambda: node.count_subscribers("/jpeg") == 1)
        assert node.count_subscribers("/camera/image_raw/compressed") == 0
    finally:
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()


def test_a_best_effort_odometry_publisher_connects(graph):
    executor, node, client_node = graph
    activate(node)
    odom = client_node.create_publisher(Odometry, "odom", qos_profile_sensor_data)
    assert spin_until(executor, lambda: odom.get_subscription_count() == 1, timeout_s=QUICK_S)
    odom.publish(odometry(BASE_NS, 0.5))
    assert spin_until(executor, lambda: node.counters["odometry_received"] == 1)


def test_package_xml_declares_every_ros_package_nwm_ros_imports():
    declared = {e.text for e in ET.parse(ROOT / "package.xml").getroot()
                if e.tag in ("depend", "exec_depend", "build_depend")}
    imported = set()
    for source in (ROOT / "nwm_ros").glob("*.py"):
        for item in ast.walk(ast.parse(source.read_text())):
            names = [a.name for a in item.names] if isinstance(item, ast.Import) else \
                [item.module] if isinstance(item, ast.ImportFrom) and item.module and not item.level else []
            imported |= {n.split(".")[0] for n in names}
    ros = {n for n in imported if n == "rclpy" or n.endswith(("_msgs", "_interfaces"))}
    ros.add("lifecycle_msgs")  # the lifecycle node's own services and messages (rclpy.lifecycle)
    assert ros <= declared, f"imported but not declared in package.xml: {sorted(ros - declared)}"


# --- gaps: base frame, predicted stamps, example parameters ----------------------------------------
def test_odometry_of_another_child_frame_is_rejected(graph):
    executor, node, client_node = graph
    activate(node)
    odom = client_node.create_publisher(Odometry, "odom", 50)
    assert spin_until(executor, lambda: odom.get_subscription_count() == 1)
    odom.publish(odometry(BASE_NS, 0.5, child_frame_id="left_wheel"))
    assert spin_until(executor, lambda: node.counters["odometry_rejected"] == 1, timeout_s=QUICK_S)
    for count, child in ((2, "base_link"), (3, "")):  # unset: taken as base_frame (best effort: one at a time)
        odom.publish(odometry(BASE_NS + count, 0.5, child_frame_id=child))
        assert spin_until(executor, lambda: node.counters["odometry_received"] == count)
    # the counter ticks as a callback starts; wait for the pool thread to finish storing the pose
    assert spin_until(executor, lambda: len(node.odometry) == 2, timeout_s=QUICK_S)
    assert node.counters["odometry_rejected"] == 1


def test_predicted_frames_carry_the_time_they_predict_and_a_settable_frame_id(graph):
    executor, node, client_node = graph
    activate(node)
    stream(executor, node, client_node, 2)
    service = client_node.create_client(PredictFutures, "/nwm_node/predict_futures")
    response = call(executor, service, PredictFutures.Request(candidates=candidates(2, steps=8), return_frames=True))
    assert response.success, response.message
    history_ns = stamp_to_ns(response.history_stamp)
    assert [stamp_to_ns(f.header.stamp) for f in response.frames] == [history_ns + 8 * STEP_NS] * 2
    assert response.frames[0].header.frame_id == "camera"  # default: the camera's own frame
    assert node.set_parameters([Parameter("predicted_frame_id", value="camera_predicted")])[0].successful
    response = call(executor, service, PredictFutures.Request(candidates=candidates(1, steps=3), return_frames=True))
    assert response.frames[0].header.frame_id == "camera_predicted"
    assert stamp_to_ns(response.frames[0].header.stamp) == history_ns + 3 * STEP_NS


def test_the_example_parameter_file_loads_and_is_installed(ros_context, checkpoint):
    import setuptools
    import yaml

    example = ROOT / "config" / "nwm_node.yaml"
    values = yaml.safe_load(example.read_text())["/**/nwm_node"]["ros__parameters"]
    node = NwmNode(context=ros_context, cli_args=["--ros-args", "--params-file", str(example)],
                   parameter_overrides=[Parameter("checkpoint", value=checkpoint)])
    try:
        assert all(node.has_parameter(name) for name in values), sorted(values)
        for name, value in values.items():
            if name != "checkpoint":
                assert node.get_parameter(name).value == value, name
        activate(node)
    finally:
        node.destroy_node()

    captured = {}
    original = setuptools.setup
    setuptools.setup = lambda **kwargs: captured.update(kwargs)
    try:
        exec(compile((ROOT / "setup.py").read_text(), "setup.py", "exec"), {"__name__": "__main__"})
    finally:
        setuptools.setup = original
    installed = {(folder, f) for folder, files in captured["data_files"] for f in files}
    assert ("share/nwm/config", "config/nwm_node.yaml") in installed
    assert {("share/nwm/config", f"config/{p.name}") for p in (ROOT / "config").glob("*.yaml")} <= installed

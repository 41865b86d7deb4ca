"""nwm_node end to end, launch-free: topics -> history cache -> service/action -> published results."""

from __future__ import annotations

import pytest
from nav_msgs.msg import Odometry, Path
from rclpy.action import ActionClient
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from ros_graph import TIMEOUT_S, call, camera_frame, candidates, odometry, spin_until, stream
from sensor_msgs.msg import Image

from nwm_msgs.action import PlanTrajectory
from nwm_msgs.msg import PlanarAction
from nwm_msgs.srv import PredictFutures
from nwm_ros.conversions import ns_to_stamp, rgb_to_image
from nwm_ros.node import NwmNode


def test_requests_before_configure_and_before_any_frame_get_not_ready(graph):
    executor, node, client_node = graph
    client = client_node.create_client(PredictFutures, "/nwm_node/predict_futures")
    response = call(executor, client, PredictFutures.Request(candidates=candidates(2)))
    assert not response.success and "not ready" in response.message and "unconfigured" in response.message

    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    node.trigger_activate()
    response = call(executor, client, PredictFutures.Request(candidates=candidates(2)))
    assert not response.success and "no camera frame" in response.message


def test_topic_to_cache_to_service_and_action(graph):
    executor, node, client_node = graph
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    node.trigger_activate()
    stream(executor, node, client_node, 3)
    stream(executor, node, client_node, 2, start=3, compressed=True)
    assert node.predictor.history_length == 4  # window of 4 after 5 frames

    client = client_node.create_client(PredictFutures, "/nwm_node/predict_futures")
    goal = rgb_to_image(camera_frame(99), ns_to_stamp(0), "camera")
    response = call(executor, client, PredictFutures.Request(candidates=candidates(5), return_frames=True, goal=goal))
    assert response.success, response.message
    assert len(response.frames) == 5 and len(response.scores) == 5
    assert all(f.height == 64 and f.width == 64 and f.encoding == "rgb8" for f in response.frames)
    assert response.history_length == 4 and response.compute_ms > 0
    assert (response.history_stamp.sec, response.history_stamp.nanosec) == (101, 0)  # frame 4 at 100 s + 1 s

    plans: list[Path] = []
    client_node.create_subscription(Path, "/nwm_node/plan", plans.append, 10)
    action = ActionClient(client_node, PlanTrajectory, "/nwm_node/plan_trajectory")
    assert action.wait_for_server(timeout_sec=TIMEOUT_S)
    feedback = []
    sent = action.send_goal_async(PlanTrajectory.Goal(goal_image=goal, num_candidates=6, top_k=2),
                                  feedback_callback=lambda m: feedback.append(m.feedback.iteration))
    executor.spin_until_future_complete(sent, timeout_sec=TIMEOUT_S)
    result_future = sent.result().get_result_async()
    executor.spin_until_future_complete(result_future, timeout_sec=TIMEOUT_S)
    result = result_future.result().result
    assert result.success, result.message
    assert len(result.path.poses) == 8 and len(result.actions.steps) == 8
    assert result.path.header.frame_id == "odom"
    # the path starts from the newest frame's odometry pose (x = 0.4) and follows the planned steps
    first = result.path.poses[0].pose.position
    step = result.actions.steps[0]
    assert (first.x, first.y) == pytest.approx((0.4 + step.dx, step.dy), abs=1e-6)
    assert spin_until(executor, lambda: feedback)  # the result can be handed over before the feedback callback ran
    assert feedback == [1]
    assert spin_until(executor, lambda: len(plans) == 1)


def test_malformed_inputs_are_rejected_and_the_node_keeps_serving(graph):
    executor, node, client_node = graph
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    node.trigger_activate()
    stream(executor, node, client_node, 2)
    before = node.predictor.snapshot()

    images = client_node.create_publisher(Image, "image", qos_profile_sensor_data)
    bad = rgb_to_image(camera_frame(7), ns_to_stamp(10**9 * 200), "camera")
    bad.encoding = "yuv422"
    images.publish(bad)
    short = rgb_to_image(camera_frame(8), ns_to_stamp(10**9 * 201), "camera")
    short.data = bytes(short.data[:-5])
    images.publish(short)
    assert spin_until(executor, lambda: node.counters["images_rejected"] == 2)
    odom = client_node.create_publisher(Odometry, "odom", 50)
    odom.publish(odometry(10**9 * 300, float("nan")))
    assert spin_until(executor, lambda: node.counters["odometry_rejected"] == 1)
    assert node.predictor.snapshot() is before  # rejected input left the history untouched

    client = client_node.create_client(PredictFutures, "/nwm_node/predict_futures")
    nan_action = candidates(1)
    nan_action[0].steps[0] = PlanarAction(dx=float("nan"))
    for request, expected in [
        (PredictFutures.Request(candidates=[]), "no candidates"),
        (PredictFutures.Request(candidates=candidates(257)), "max_candidates"),
        (PredictFutures.Request(candidates=nan_action), "not finite"),
        (PredictFutures.Request(candidates=candidates(1), euler_steps=500), "euler_steps"),
        (PredictFutures.Request(candidates=candidates(1), mode=7), "mode 7"),
    ]:
        response = call(executor, client, request)
        assert not response.success and expected in response.message, response.message
    response = call(executor, client, PredictFutures.Request(candidates=candidates(2), return_frames=False))
    assert response.success and len(response.frames) == 0


def test_corrupt_checkpoint_leaves_node_unconfigured_until_fixed(ros_context, checkpoint, tmp_path):
    import shutil

    from nwm_core.checkpoint import checkpoint_paths

    tensors, sidecar = checkpoint_paths(checkpoint)
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(tensors.read_bytes()[:1000])
    shutil.copy(sidecar, tmp_path / "broken.json")
    node = NwmNode(context=ros_context, parameter_overrides=[Parameter("checkpoint", value=str(broken))])
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert node.predictor is None and node.state_label == "unconfigured"
        shutil.copy(tensors, broken)
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert node.predictor is not None
    finally:
        node.destroy_node()


def test_a_120_candidate_batch_returns_120_frames_and_diagnostics_report_it(graph):
    from diagnostic_msgs.msg import DiagnosticArray

    executor, node, client_node = graph
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    node.trigger_activate()
    stream(executor, node, client_node, 2)
    reports: list[DiagnosticArray] = []
    client_node.create_subscription(DiagnosticArray, "/diagnostics", reports.append, 10)
    client = client_node.create_client(PredictFutures, "/nwm_node/predict_futures")
    response = call(executor, client,
                    PredictFutures.Request(candidates=candidates(120), euler_steps=1, return_frames=True))
    assert response.success and len(response.frames) == 120 and len(response.scores) == 0
    def answered_report() -> dict | None:
        for report in reversed(reports):
            values = {v.key: v.value for v in report.status[0].values}
            if values["requests"] == "1" and values["latency_p50_ms"] != "nan":
                return values
        return None

    assert spin_until(executor, lambda: answered_report() is not None)
    values = answered_report()
    assert int(values["frames_kept"]) == 2 and int(values["history_length"]) == 2
    assert int(values["cache_bytes"]) == node.predictor.cache_nbytes() > 0
    assert float(values["latency_p50_ms"]) > 0

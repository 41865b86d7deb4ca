"""nwm_node end to end, launch-free: topics -> history cache -> service/action -> published results."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from nav_msgs.msg import Odometry, Path
from rclpy.action import ActionClient
from rclpy.executors import MultiThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image

from nwm_core.data.jpeg import encode_jpeg
from nwm_core.model import ModelConfig, WorldModel
from nwm_core.representation import load_representation
from nwm_core.trained_model import TrainedModel
from nwm_msgs.action import PlanTrajectory
from nwm_msgs.msg import ActionSequence, PlanarAction
from nwm_msgs.srv import PredictFutures
from nwm_ros.conversions import ns_to_stamp, rgb_to_image
from nwm_ros.node import NwmNode

TIMEOUT_S = 60.0
STEP_NS = 250_000_000


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A tiny random-weight model on the weights-free pixel representation: fast and self-contained."""
    torch.manual_seed(0)
    representation = load_representation("pixel")
    model = WorldModel(ModelConfig.preset("tiny", latent_channels=representation.channels))
    serving = {"history_frames": 4, "euler_steps": 2, "action_prior": "go_stanford"}
    return str(TrainedModel(model, representation, "pixel", serving).save(tmp_path_factory.mktemp("ckpt") / "tiny"))


def spin_until(executor, predicate, timeout_s: float = TIMEOUT_S) -> bool:
    """Spin callbacks until `predicate()` holds; bounded by `timeout_s` of executor time, no sleeping."""
    import time

    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return predicate()


def camera_frame(index: int) -> np.ndarray:
    rng = np.random.default_rng(index)
    return rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)


def odometry(stamp_ns: int, x: float, yaw: float = 0.0) -> Odometry:
    message = Odometry()
    message.header.stamp, message.header.frame_id = ns_to_stamp(stamp_ns), "odom"
    message.pose.pose.position.x = x
    message.pose.pose.orientation.z, message.pose.pose.orientation.w = np.sin(yaw / 2), np.cos(yaw / 2)
    return message


def candidates(n: int, steps: int = 8) -> list[ActionSequence]:
    return [ActionSequence(steps=[PlanarAction(dx=0.1, dy=0.01 * i, dtheta=0.02 * i)] * steps, step_dt=0.25) for i in range(n)]


@pytest.fixture
def graph(ros_context, checkpoint):
    """(executor, nwm node, client node) with the nwm node configured and active."""
    executor = MultiThreadedExecutor(num_threads=4, context=ros_context)
    node = NwmNode(context=ros_context, parameter_overrides=[Parameter("checkpoint", value=checkpoint)])
    client = Node("test_client", context=ros_context)
    executor.add_node(node)
    executor.add_node(client)
    try:
        yield executor, node, client
    finally:
        executor.shutdown(timeout_sec=2.0)
        client.destroy_node()
        node.destroy_node()


def call(executor, client, request) -> PredictFutures.Response:
    assert client.wait_for_service(timeout_sec=TIMEOUT_S)
    future = client.call_async(request)
    executor.spin_until_future_complete(future, timeout_sec=TIMEOUT_S)
    assert future.done(), "no response within the timeout"
    return future.result()


def stream(executor, node, client, count: int, start: int = 0, compressed: bool = False) -> None:
    """Publish `count` frames 0.25 s apart with odometry, and wait until the node has taken them."""
    images = client.create_publisher(CompressedImage if compressed else Image, "image/compressed" if compressed else "image",
                                     qos_profile_sensor_data)
    odom = client.create_publisher(Odometry, "odom", 50)
    assert spin_until(executor, lambda: images.get_subscription_count() > 0 and odom.get_subscription_count() > 0)
    for i in range(start, start + count):
        stamp_ns = 10**9 * 100 + i * STEP_NS
        received, kept = node.counters["odometry_received"], node.counters["frames_kept"]
        odom.publish(odometry(stamp_ns, 0.1 * i))
        assert spin_until(executor, lambda: node.counters["odometry_received"] > received)
        if compressed:
            message = CompressedImage(format="jpeg", data=encode_jpeg(camera_frame(i)))
            message.header.stamp, message.header.frame_id = ns_to_stamp(stamp_ns), "camera"
        else:
            message = rgb_to_image(camera_frame(i), ns_to_stamp(stamp_ns), "camera")
        images.publish(message)
        assert spin_until(executor, lambda: node.counters["frames_kept"] > kept), f"frame {i} never entered the history"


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

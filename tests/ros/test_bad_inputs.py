"""The bad-input catalogue for the live node: every rejected input gets a clear answer, the
history cache is left exactly as it was, and the node keeps serving.

Topic inputs are rejected with a logged warning and a counter; service and action inputs get
`success=false` and a message naming the problem.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import rclpy
from rclpy.action import ActionClient
from rclpy.context import Context
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from ros_graph import TIMEOUT_S, call, camera_frame, candidates, next_domain_id, odometry, spin_until, stream
from sensor_msgs.msg import CompressedImage, Image

from nwm_core.data.image_codecs import encode_jpeg
from nwm_msgs.action import PlanTrajectory
from nwm_msgs.msg import ActionSequence, PlanarAction
from nwm_msgs.srv import PredictFutures
from nwm_ros.conversions import ns_to_stamp, rgb_to_image
from nwm_ros.executor import ServingExecutor
from nwm_ros.node import NwmNode

LATE = itertools.count(10**9 * 1000, 10**9)  # stamps after the streamed history, one second apart
BACK_NS = 100_000_000  # "time going backwards": 0.1 s behind the newest stamp, below time_jump_threshold_s


@pytest.fixture(scope="module")
def served(checkpoint):
    """One active node with two frames of history, shared by the whole catalogue."""
    context = Context()
    rclpy.init(context=context, domain_id=next_domain_id())
    executor = ServingExecutor(context=context)
    node = NwmNode(context=context, parameter_overrides=[Parameter("checkpoint", value=checkpoint),
                                                         Parameter("max_image_bytes", value=1 << 20)])
    client = Node("bad_input_client", context=context)
    executor.add_node(node)
    executor.add_node(client)
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        node.trigger_activate()
        stream(executor, node, client, 2)
        yield executor, node, client, client.create_client(PredictFutures, "/nwm_node/predict_futures")
    finally:
        executor.shutdown(timeout_sec=2.0)
        client.destroy_node()
        node.destroy_node()
        context.try_shutdown()


def image(**fields) -> Image:
    message = rgb_to_image(camera_frame(5), ns_to_stamp(next(LATE)), "camera")
    for name, value in fields.items():
        setattr(message, name, value)
    return message


def compressed(data: bytes, fmt: str = "jpeg") -> CompressedImage:
    message = CompressedImage(format=fmt, data=data)
    message.header.stamp = ns_to_stamp(next(LATE))
    return message


JPEG = encode_jpeg(camera_frame(3))
TOPIC_CASES = {
    "wrong image encoding": lambda node: ("image", image(encoding="yuv422")),
    "step/size mismatch": lambda node: ("image", image(step=64 * 3 + 8)),
    "data shorter than step*height": lambda node: ("image", image(data=bytes(100))),
    "zero-size image": lambda node: ("image", image(height=0, width=0, step=0, data=b"")),
    "50 MB image": lambda node: ("image", image(height=5000, width=3334, step=3334 * 3, data=bytes(5000 * 3334 * 3))),
    "truncated JPEG": lambda node: ("image/compressed", compressed(JPEG[: len(JPEG) // 2])),
    "garbage compressed bytes": lambda node: ("image/compressed", compressed(b"\x00not an image" * 10)),
    "unsupported compressed format": lambda node: ("image/compressed", compressed(JPEG, fmt="tiff")),
    "NaN odometry": lambda node: ("odom", odometry(next(LATE), float("nan"))),
    "inf odometry": lambda node: ("odom", odometry(next(LATE), float("inf"))),
    "image stamped 0": lambda node: ("image", rgb_to_image(camera_frame(6), ns_to_stamp(0), "camera")),
    "odometry stamped 0": lambda node: ("odom", odometry(0, 0.0)),
    # a little back (within time_jump_threshold_s); further back is a jump that resets the history (test_node_contract)
    "image time going backwards": lambda node: ("image", rgb_to_image(
        camera_frame(6), ns_to_stamp(node.sampler.last_stamp_ns - BACK_NS), "camera")),
    "odometry time going backwards": lambda node: ("odom", odometry(node.odometry.last_stamp_ns - BACK_NS, 0.0)),
}


@pytest.mark.parametrize("case", TOPIC_CASES)
def test_bad_topic_input_is_rejected_and_history_untouched(served, case):
    executor, node, client, service = served
    topic, message = TOPIC_CASES[case](node)
    publisher = client.create_publisher(type(message), topic, 50 if topic == "odom" else qos_profile_sensor_data)
    try:
        assert spin_until(executor, lambda: publisher.get_subscription_count() > 0)
        counter = "odometry_rejected" if topic == "odom" else "images_rejected"
        before_count, before_history = node.counters[counter], node.predictor.snapshot()
        publisher.publish(message)
        assert spin_until(executor, lambda: node.counters[counter] == before_count + 1), f"{case} was not rejected"
        assert node.predictor.snapshot() is before_history
        assert call(executor, service, PredictFutures.Request(candidates=candidates(1))).success
    finally:
        client.destroy_publisher(publisher)


def steps(*actions) -> ActionSequence:
    return ActionSequence(steps=[PlanarAction(dx=float(a[0]), dy=float(a[1]), dtheta=float(a[2])) for a in actions],
                          step_dt=0.25)


OTHER_CAMERA = rgb_to_image(np.zeros((30, 40, 3), np.uint8), ns_to_stamp(0), "camera")
SERVICE_CASES = {
    "empty candidate list": (dict(candidates=[]), "no candidates"),
    "more than max_candidates": (dict(candidates=candidates(257)), "max_candidates"),
    "NaN action": (dict(candidates=[steps((float("nan"), 0, 0))]), "not finite"),
    "inf action": (dict(candidates=[steps((0, float("inf"), 0))]), "not finite"),
    "ragged candidates": (dict(candidates=[steps((0.1, 0, 0)), steps((0.1, 0, 0), (0.1, 0, 0))]),
                          "same number of steps"),
    "too many steps": (dict(candidates=candidates(1, steps=17)), "1..16 steps"),
    "wrong step_dt": (dict(candidates=[ActionSequence(steps=[PlanarAction(dx=0.1)], step_dt=0.1)]), "step_dt"),
    "euler_steps out of range": (dict(candidates=candidates(1), euler_steps=500), "euler_steps"),
    "unknown mode": (dict(candidates=candidates(1), mode=9), "mode 9"),
    "goal image of another size": (dict(candidates=candidates(1), goal=OTHER_CAMERA), "same camera"),
    "goal image with bad encoding": (dict(candidates=candidates(1), goal=image(encoding="bayer_rggb8")), "encoding"),
}


@pytest.mark.parametrize("case", SERVICE_CASES)
def test_bad_request_gets_a_clear_failure_and_the_node_keeps_serving(served, case):
    executor, node, client, service = served
    fields, expected = SERVICE_CASES[case]
    before = node.predictor.snapshot()
    response = call(executor, service, PredictFutures.Request(**fields))
    assert not response.success and expected in response.message, response.message
    assert node.predictor.snapshot() is before
    assert call(executor, service, PredictFutures.Request(candidates=candidates(2))).success


ACTION_CASES = {
    "plan without a goal image": (dict(), "goal_image is empty"),
    "plan with too many candidates": (dict(goal_image=image(), num_candidates=5000), "max_candidates"),
    "plan with too many iterations": (dict(goal_image=image(), num_candidates=4, iterations=5000), "max_iterations"),
    "plan with top_k above candidates": (dict(goal_image=image(), num_candidates=4, top_k=9), "top_k"),
    "plan with a goal of another size": (dict(goal_image=OTHER_CAMERA), "same camera"),
}


@pytest.mark.parametrize("case", ACTION_CASES)
def test_bad_plan_goal_is_aborted_with_a_message(served, case):
    executor, node, client, service = served
    fields, expected = ACTION_CASES[case]
    action = ActionClient(client, PlanTrajectory, "/nwm_node/plan_trajectory")
    try:
        assert action.wait_for_server(timeout_sec=TIMEOUT_S)
        sent = action.send_goal_async(PlanTrajectory.Goal(**fields))
        executor.spin_until_future_complete(sent, timeout_sec=TIMEOUT_S)
        result_future = sent.result().get_result_async()
        executor.spin_until_future_complete(result_future, timeout_sec=TIMEOUT_S)
        result = result_future.result().result
        assert not result.success and expected in result.message, result.message
    finally:
        action.destroy()
    assert call(executor, service, PredictFutures.Request(candidates=candidates(1))).success

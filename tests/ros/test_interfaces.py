"""Every field of the nwm_msgs interfaces survives a real DDS round trip between two nodes."""

from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from rclpy.action import ActionClient, ActionServer
from rclpy.node import Node
from sensor_msgs.msg import Image

from nwm_msgs.action import PlanTrajectory
from nwm_msgs.msg import ActionSequence, PlanarAction
from nwm_msgs.srv import PredictFutures

TIMEOUT_S = 10.0


def make_image(seed: int, height: int = 6, width: int = 5) -> Image:
    pixels = np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)
    image = Image(height=height, width=width, encoding="rgb8", is_bigendian=0, step=width * 3)
    image.header.frame_id = f"camera_{seed}"
    image.header.stamp = Time(sec=100 + seed, nanosec=250_000_000)
    image.data = pixels.tobytes()
    return image


def image_fields(image: Image) -> tuple:
    return (image.header.frame_id, image.header.stamp.sec, image.header.stamp.nanosec, image.height,
            image.width, image.encoding, image.is_bigendian, image.step, bytes(image.data))


def make_candidates() -> list[ActionSequence]:
    return [
        ActionSequence(steps=[PlanarAction(dx=0.5 * i, dy=-0.25 * j, dtheta=0.125 * (i - j)) for j in range(3)],
                       step_dt=0.25)
        for i in range(4)
    ]


def steps_fields(sequence: ActionSequence) -> list[tuple]:
    return [(s.dx, s.dy, s.dtheta) for s in sequence.steps] + [sequence.step_dt]


def test_constants_match_the_contract():
    assert PredictFutures.Request.MODE_DIRECT == 0
    assert PredictFutures.Request.MODE_ROLLOUT == 1


def test_predict_futures_round_trips_every_field(executor):
    seen: list[PredictFutures.Request] = []

    def handle(request, response):
        seen.append(request)
        response.success = True
        response.message = "ok: echo"
        response.frames = [make_image(10 + i) for i in range(len(request.candidates))]
        response.scores = [0.5 + i for i in range(len(request.candidates))]
        response.history_length = 8
        response.history_stamp = Time(sec=1_700_000_000, nanosec=123)
        response.compute_ms = 12.5
        return response

    server = Node("interface_server", context=executor.context)
    client_node = Node("interface_client", context=executor.context)
    executor.add_node(server)
    executor.add_node(client_node)
    server.create_service(PredictFutures, "predict_futures", handle)
    client = client_node.create_client(PredictFutures, "predict_futures")
    assert client.wait_for_service(timeout_sec=TIMEOUT_S)

    request = PredictFutures.Request(candidates=make_candidates(), mode=PredictFutures.Request.MODE_ROLLOUT,
                                     euler_steps=7, return_frames=True, goal=make_image(1))
    future = client.call_async(request)
    executor.spin_until_future_complete(future, timeout_sec=TIMEOUT_S)
    assert future.done(), "no PredictFutures response within the timeout"
    response = future.result()

    (received,) = seen
    assert [steps_fields(c) for c in received.candidates] == [steps_fields(c) for c in request.candidates]
    assert (received.mode, received.euler_steps, received.return_frames) == (1, 7, True)
    assert image_fields(received.goal) == image_fields(request.goal)

    assert response.success is True and response.message == "ok: echo"
    assert [image_fields(f) for f in response.frames] == [image_fields(make_image(10 + i)) for i in range(4)]
    assert list(response.scores) == pytest.approx([0.5, 1.5, 2.5, 3.5])
    assert response.history_length == 8
    assert (response.history_stamp.sec, response.history_stamp.nanosec) == (1_700_000_000, 123)
    assert response.compute_ms == pytest.approx(12.5)


def make_path(n: int) -> Path:
    path = Path()
    path.header.frame_id = "odom"
    path.header.stamp = Time(sec=42, nanosec=7)
    for i in range(n):
        pose = PoseStamped()
        pose.header.frame_id = "odom"
        pose.header.stamp = Time(sec=42 + i, nanosec=0)
        pose.pose.position.x, pose.pose.position.y = 0.3 * i, -0.1 * i
        pose.pose.orientation.z, pose.pose.orientation.w = np.sin(0.05 * i), np.cos(0.05 * i)
        path.poses.append(pose)
    return path


def path_fields(path: Path) -> list[tuple]:
    return [(path.header.frame_id, path.header.stamp.sec, path.header.stamp.nanosec)] + [
        (p.header.frame_id, p.header.stamp.sec, p.pose.position.x, p.pose.position.y,
         p.pose.orientation.z, p.pose.orientation.w) for p in path.poses]


def test_plan_trajectory_round_trips_goal_feedback_and_result(executor):
    goals: list[PlanTrajectory.Goal] = []

    def execute(goal_handle):
        goals.append(goal_handle.request)
        for iteration in range(2):
            goal_handle.publish_feedback(PlanTrajectory.Feedback(iteration=iteration,
                                                                 best_score=0.25 / (iteration + 1)))
        goal_handle.succeed()
        return PlanTrajectory.Result(success=True, message="planned", path=make_path(8),
                                     actions=make_candidates()[2], score=0.125, predicted_goal=make_image(3))

    server = Node("plan_server", context=executor.context)
    client_node = Node("plan_client", context=executor.context)
    executor.add_node(server)
    executor.add_node(client_node)
    ActionServer(server, PlanTrajectory, "plan_trajectory", execute)
    client = ActionClient(client_node, PlanTrajectory, "plan_trajectory")
    assert client.wait_for_server(timeout_sec=TIMEOUT_S)

    feedback: list[tuple[int, float]] = []
    goal = PlanTrajectory.Goal(goal_image=make_image(2), num_candidates=120, num_steps=8, top_k=3, iterations=1,
                               euler_steps=10)
    send = client.send_goal_async(goal, feedback_callback=lambda m: feedback.append(
        (m.feedback.iteration, m.feedback.best_score)))
    executor.spin_until_future_complete(send, timeout_sec=TIMEOUT_S)
    assert send.done() and send.result().accepted
    result_future = send.result().get_result_async()
    executor.spin_until_future_complete(result_future, timeout_sec=TIMEOUT_S)
    assert result_future.done(), "no PlanTrajectory result within the timeout"
    result = result_future.result().result

    (received,) = goals
    assert image_fields(received.goal_image) == image_fields(goal.goal_image)
    assert (received.num_candidates, received.num_steps, received.top_k, received.iterations,
            received.euler_steps) == (120, 8, 3, 1, 10)
    assert feedback == [(0, pytest.approx(0.25)), (1, pytest.approx(0.125))]
    assert result.success is True and result.message == "planned"
    assert path_fields(result.path) == path_fields(make_path(8))  # float64 fields: exact
    assert len(result.path.poses) == 8
    assert steps_fields(result.actions) == steps_fields(make_candidates()[2])
    assert result.score == pytest.approx(0.125)
    assert image_fields(result.predicted_goal) == image_fields(make_image(3))

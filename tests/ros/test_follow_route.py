"""nwm_node's ~/follow_route, launch-free: bad routes refused with the reason while the node keeps serving; a route
followed with a plan in every feedback, canceled, lost, arrived; one goal at a time beside ~/plan_trajectory.

The node runs the tiny random-weight pixel model: localisation is exact on a frame the route holds (score 0) and
far (about 1) on any other random frame, which is all these tests need. The camera repeats one frame at 30 Hz."""

from __future__ import annotations

import json
import shutil
import time

import numpy as np
import pytest
from action_msgs.msg import GoalStatus
from rclpy.action import ActionClient
from rclpy.parameter import Parameter
from ros_graph import TIMEOUT_S, Camera30Hz, activate, camera_frame, goal_image, send_plan, spin_until, stream, \
    wait_result

from nwm_core.route import Route, RouteCamera
from nwm_msgs.action import FollowRoute, PlanTrajectory
from nwm_ros.conversions import ns_to_stamp, rgb_to_image

ACTION = "/nwm_node/follow_route"


def saved_route(folder, frames: list[np.ndarray], representation: str = "pixel"):
    frames = np.stack(frames)
    poses = np.array([[float(i), 0.0, 0.0] for i in range(len(frames))])
    camera = RouteCamera(frames.shape[2], frames.shape[1], 90.0)
    return Route(frames, poses, np.arange(len(frames), dtype=np.int64), camera, representation).save(folder)


def inline(indices: list[int]) -> list:
    return [rgb_to_image(camera_frame(i), ns_to_stamp(i), "camera") for i in indices]


def send_route(executor, action: ActionClient, feedback=None, **fields):
    """Send a FollowRoute goal; returns its goal handle (accepted or not)."""
    assert action.wait_for_server(timeout_sec=TIMEOUT_S)
    sent = action.send_goal_async(FollowRoute.Goal(**{"start_node": -1, "goal_node": -1, **fields}),
                                  feedback_callback=feedback)
    executor.spin_until_future_complete(sent, timeout_sec=TIMEOUT_S)
    assert sent.done(), "the route goal was neither accepted nor rejected"
    return sent.result()


@pytest.fixture
def route_graph(graph):
    executor, node, client = graph
    activate(node)
    stream(executor, node, client, 2)  # the history has 64x48 frames: the camera's size
    return executor, node, client, ActionClient(client, FollowRoute, ACTION)


def test_bad_routes_are_refused_with_the_reason_and_the_node_keeps_serving(route_graph, tmp_path):
    executor, node, client, action = route_graph
    good = saved_route(tmp_path / "good", [camera_frame(i) for i in range(3)])
    missing = shutil.copytree(good, tmp_path / "missing")
    (missing / "001.png").unlink()
    malformed = shutil.copytree(good, tmp_path / "malformed")
    (malformed / "manifest.json").write_text("{\"format\": \"nwm-route\", \"version\": 1, \"nodes\": [")
    unfinished = shutil.copytree(good, tmp_path / "unfinished")
    (unfinished / "manifest.json").unlink()
    no_nodes = shutil.copytree(good, tmp_path / "no_nodes")
    manifest = json.loads((no_nodes / "manifest.json").read_text())
    (no_nodes / "manifest.json").write_text(json.dumps({**manifest, "nodes": []}))
    small = saved_route(tmp_path / "small", [np.zeros((24, 32, 3), np.uint8)] * 2)
    other = saved_route(tmp_path / "other", [camera_frame(i) for i in range(2)], representation="ae")
    wrong_size = [rgb_to_image(np.zeros((24, 32, 3), np.uint8), ns_to_stamp(0), "camera")]
    cases = [
        ({"route_folder": str(missing)}, "node frame 001.png is missing"),
        ({"route_folder": str(malformed)}, "malformed manifest"),
        ({"route_folder": str(unfinished)}, "no manifest.json"),
        ({"route_folder": str(no_nodes)}, "the route has no nodes"),
        ({"route_folder": str(tmp_path / "nowhere")}, "no such route folder"),
        ({"route_folder": str(small)}, "taught with 32x24 frames, the camera now sends 64x48"),
        ({"route_folder": str(other)}, "taught with representation 'ae', the model reads 'pixel'"),
        ({}, "no route: route_folder is empty and images has no frames"),
        ({"images": wrong_size}, "image 0 is 32x24, the camera sends 64x48"),
        ({"route_folder": str(good), "images": inline([0])}, "route_folder or images, not both"),
        ({"route_folder": str(good), "start_node": 5}, "start node 5 is not on the route"),
        ({"route_folder": str(good), "goal_node": 3}, "goal node 3 is not on a route of 3 nodes"),
        ({"route_folder": str(good), "num_candidates": 5000}, "exceeds max_candidates"),
    ]
    for fields, expected in cases:
        handle = send_route(executor, action, **fields)
        assert handle.accepted, fields
        response = wait_result(executor, handle)
        result = response.result
        assert response.status == GoalStatus.STATUS_ABORTED, (fields, result.message)
        assert not result.success and result.stop_reason == "error", fields
        assert expected in result.message, (fields, result.message)
        assert result.reached_node == -1 and result.distance_m == 0.0
    assert node.counters["requests_failed"] == len(cases)

    plan = send_plan(executor, ActionClient(client, PlanTrajectory, "/nwm_node/plan_trajectory"),
                     goal_image=goal_image(), num_candidates=6, top_k=2)
    assert plan.accepted and wait_result(executor, plan).result.success  # the node keeps serving


def test_a_route_is_followed_with_a_plan_in_each_feedback_one_goal_at_a_time_and_canceled(route_graph, ros_context):
    executor, node, client, action = route_graph
    feedback = []
    with Camera30Hz(ros_context):  # the view is frame 0: node 0 of the route, the subgoal route_lookahead on
        handle = send_route(executor, action, lambda m: feedback.append(m.feedback), images=inline([0, 5, 6, 7]),
                            num_candidates=6, top_k=2)
        assert handle.accepted
        assert spin_until(executor, lambda: len(feedback) >= 2), "no plans came as feedback"
        last = feedback[-1]
        lookahead = node.get_parameter("route_lookahead").value
        assert (last.current_node, last.subgoal_node, last.plans) == (0, lookahead, len(feedback))
        assert last.node_score == pytest.approx(0.0, abs=1e-4) and last.subgoal_score > 0.5
        assert last.progress == 0.0 and len(last.actions.steps) == 8 and len(last.path.poses) == 8

        # one goal at a time: another route, or a plan, is rejected while the route runs
        assert not send_route(executor, action, images=inline([0, 1])).accepted
        assert not send_plan(executor, ActionClient(client, PlanTrajectory, "/nwm_node/plan_trajectory"),
                             goal_image=goal_image()).accepted
        assert node.counters["routes_rejected_busy"] == 1 and node.counters["plans_rejected_busy"] == 1

        cancel = handle.cancel_goal_async()
        executor.spin_until_future_complete(cancel, timeout_sec=TIMEOUT_S)
        response = wait_result(executor, handle)
        assert response.status == GoalStatus.STATUS_CANCELED
        assert response.result.stop_reason == "canceled" and not response.result.success
        assert response.result.reached_node == 0 and node.counters["routes_canceled"] == 1

        # the slot is free again: a route whose goal node is the view arrives at once, without a plan
        handle = send_route(executor, action, images=inline([5, 6, 0]))
        response = wait_result(executor, handle)
    assert response.status == GoalStatus.STATUS_SUCCEEDED, response.result.message
    assert response.result.success and response.result.stop_reason == "arrived"
    assert response.result.reached_node == 2 and "0 plans" in response.result.message


def test_a_view_far_from_every_node_stops_the_route_as_lost(graph, ros_context):
    executor, node, client = graph
    node.set_parameters([Parameter("route_lost_views", value=3)])
    activate(node)
    stream(executor, node, client, 2)
    action = ActionClient(client, FollowRoute, ACTION)
    with Camera30Hz(ros_context):  # frame 0 scores about 1 against frames 5, 6, 7: above route_lost_score 0.5
        handle = send_route(executor, action, images=inline([5, 6, 7]), start_node=0, num_candidates=6, top_k=2)
        response = wait_result(executor, handle)
    assert response.status == GoalStatus.STATUS_ABORTED
    assert response.result.stop_reason == "lost" and "lost near node 0" in response.result.message
    assert node.counters["routes_lost"] == 1


def test_the_follower_stops_for_good_when_nwm_node_refuses_its_route(ros_context, checkpoint, tmp_path):
    from nwm_ros.navigate import Navigation

    navigation = Navigation(ros_context, 940_000, checkpoint,
                            follower_parameters={"route_folder": str(tmp_path / "nowhere")},
                            sim_parameters={"camera_width": 64, "camera_height": 48})
    follower = navigation.follower
    try:
        follower.route_ended.wait(TIMEOUT_S)
        result = follower.route_result
        assert result is not None and result.stop_reason == "error" and "no such route folder" in result.message
        assert follower.failures == 1 and not follower.arrived and follower.route_sent
        assert follower.follower.command(follower.now_s()) == (0.0, 0.0)  # standing still, no plan to execute
        time.sleep(1.0)
        assert navigation.sim.robot.distance_m == 0.0 and navigation.model.counters["requests_failed"] == 1
    finally:
        navigation.close()


class _Done:
    """A finished action result future, as `get_result_async` hands one to its callback."""

    def __init__(self, result: FollowRoute.Result):
        self._result = type("Response", (), {"result": result})()

    def result(self):
        return self._result


def test_the_follower_sends_its_route_again_while_nwm_node_is_not_ready_and_stops_on_any_other_error(ros_context):
    from rclpy.parameter import Parameter as RosParameter

    from nwm_ros.follower import FollowerNode

    follower = FollowerNode(context=ros_context, parameter_overrides=[
        RosParameter("route_folder", value="/routes/lab")])
    try:
        follower.route_sent = True  # as request_route leaves it
        follower.idle.clear()
        follower.on_route_done(_Done(FollowRoute.Result(
            success=False, stop_reason="error",
            message="not ready: no camera frame has entered the history yet (topics image or image/compressed)")))
        assert not follower.route_sent and follower.idle.is_set()  # the next request sends it again
        assert follower.failures == 0 and follower.route_result is None and not follower.route_ended.is_set()

        follower.route_sent = True
        follower.on_route_done(_Done(FollowRoute.Result(success=False, stop_reason="error",
                                                        message="no such route folder: /routes/lab")))
        assert follower.route_sent and follower.failures == 1 and follower.route_ended.is_set()
        assert follower.route_result.message.startswith("no such route folder")
    finally:
        follower.destroy_node()

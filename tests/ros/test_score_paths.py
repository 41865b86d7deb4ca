"""`~/score_paths`, launch-free: Nav2-style paths scored index-aligned, timed by stamps or a speed, in the
odometry or the robot frame, bad requests refused with a reason, one model call at a time.

The node has two frames of history from `ros_graph.stream`: odometry x = 0.1 m a frame, so the robot is at
(0.1, 0, 0) in `odom` at the newest frame. Its tiny model has every weight perturbed: freshly initialised, its
zeroed adaLN gates make every action predict the same frame, and scores could not tell paths apart.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from action_msgs.msg import GoalStatus
from nav_msgs.msg import Path
from rclpy.action import ActionClient
from rclpy.parameter import Parameter
from ros_graph import (
    STEP_NS,
    TIMEOUT_S,
    ComputeProbe,
    activate,
    call,
    camera_frame,
    goal_image,
    next_domain_id,
    send_plan,
    spin_until,
    stream,
    wait_result,
)

from nwm_core.data.trajectory import arc_action, compose_pose
from nwm_core.planning.paths import resample_path
from nwm_core.sim.follower import path_actions
from nwm_core.trained_model import load_trained_model
from nwm_msgs.action import PlanTrajectory
from nwm_msgs.srv import PredictFutures, ScorePaths
from nwm_ros.conversions import array_to_action_sequence, ns_to_stamp, poses_to_path, rgb_to_image, stamp_to_ns

ROBOT = np.array([0.1, 0.0, 0.0])  # odometry pose of the newest history frame
SPACING_S = 0.1  # pose spacing of the stamped paths, 0.1 m at 1 m/s


def arc(yaw_rate: float, seconds: float = 2.0, speed: float = 1.0, origin=np.zeros(3)) -> np.ndarray:
    """Poses every 0.1 s of an arc from `origin`; a planner's path at 1 m/s is 0.1 m apart."""
    times = np.linspace(0.0, seconds, round(seconds / SPACING_S) + 1)
    return compose_pose(origin, arc_action(speed, yaw_rate, times))


def path(poses: np.ndarray, frame: str = "odom", stamped: bool = False) -> Path:
    """A nav_msgs/Path of the poses; unstamped (every stamp 0, as Nav2 planners leave them) unless `stamped`
    (0.1 s apart, from 0.1 s: only the differences count)."""
    return poses_to_path(poses, ns_to_stamp(0), frame, step_ns=int(SPACING_S * 1e9) if stamped else 0)


@pytest.fixture(scope="module")
def checkpoint(checkpoint, tmp_path_factory):
    """The shared tiny checkpoint with every weight perturbed, so the action reaches the prediction."""
    trained = load_trained_model(checkpoint)
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for parameter in trained.model.parameters():
            parameter.add_(torch.randn(parameter.shape, generator=generator) * 0.05)
    return str(trained.save(tmp_path_factory.mktemp("ckpt") / "perturbed"))


@pytest.fixture
def served(graph):
    executor, node, client_node = graph
    activate(node)
    stream(executor, node, client_node, 2)
    return executor, node, client_node, client_node.create_client(ScorePaths, "/nwm_node/score_paths")


def score(executor, service, paths: list[Path], goal=True, **fields) -> ScorePaths.Response:
    """Call score_paths; `goal` is True (the test goal image), False (none) or an Image."""
    goal = goal_image() if goal is True else goal or ScorePaths.Request().goal
    return call(executor, service, ScorePaths.Request(paths=paths, goal=goal, **fields))


def test_scores_are_index_aligned_identical_paths_score_alike_and_different_ones_differ(served):
    executor, node, _, service = served
    straight, left, right = (path(arc(w, origin=ROBOT)) for w in (0.0, 0.4, -0.4))
    response = score(executor, service, [straight, left, straight, right], speed=1.0)
    assert response.success, response.message
    assert "4 paths of 8 steps, predicted at 2 s" in response.message
    scores = np.array(response.scores)
    assert scores.shape == (4,) and np.isfinite(scores).all()
    assert scores[0] == pytest.approx(scores[2], abs=1e-6)  # one flow noise for every path: same path, same score
    assert min(abs(scores[0] - scores[1]), abs(scores[0] - scores[3]), abs(scores[1] - scores[3])) > 1e-5
    reordered = np.array(score(executor, service, [right, straight, left], speed=1.0).scores)
    np.testing.assert_allclose(reordered, scores[[3, 0, 1]], atol=1e-6)  # a score follows its path, not its row
    assert node.counters["requests_failed"] == 0


def test_a_path_scores_as_predict_futures_scores_its_steps_in_either_frame(served):
    executor, _, client_node, service = served
    in_robot_frame = arc(0.3)
    in_odom = compose_pose(ROBOT, in_robot_frame)
    response = score(executor, service, [path(in_odom)], speed=1.0, return_frames=True)
    assert response.success, response.message
    actions = path_actions(ROBOT, resample_path(in_odom, np.zeros(len(in_odom)), speed=1.0))
    predict = client_node.create_client(PredictFutures, "/nwm_node/predict_futures")
    expected = call(executor, predict, PredictFutures.Request(
        candidates=[array_to_action_sequence(actions)], goal=goal_image(), mode=PredictFutures.Request.MODE_DIRECT))
    assert response.scores[0] == pytest.approx(expected.scores[0], abs=1e-6)
    (frame,) = response.frames
    assert stamp_to_ns(frame.header.stamp) == stamp_to_ns(response.history_stamp) + 8 * STEP_NS
    assert frame.header.frame_id == "camera" and response.compute_ms > 0
    robot_frame = score(executor, service, [path(in_robot_frame, frame="base_link")], speed=1.0)
    assert robot_frame.scores[0] == pytest.approx(expected.scores[0], abs=1e-6)  # base_link: from the robot


def test_stamped_paths_are_timed_by_their_stamps_and_unstamped_ones_by_the_speed(served):
    executor, _, _, service = served
    poses = arc(0.3, origin=ROBOT)
    by_stamps = score(executor, service, [path(poses, stamped=True)], return_frames=True)  # speed 0: stamps
    by_speed = score(executor, service, [path(poses)], speed=1.0, return_frames=True)
    assert by_stamps.success and by_speed.success, (by_stamps.message, by_speed.message)
    assert by_stamps.scores[0] == pytest.approx(by_speed.scores[0], abs=1e-6)  # 0.1 m per 0.1 s is 1 m/s
    slow = score(executor, service, [path(poses)], speed=0.5, return_frames=True)
    assert slow.success and "of 16 steps, predicted at 4 s" in slow.message, slow.message
    assert abs(slow.scores[0] - by_speed.scores[0]) > 1e-5
    history_ns = stamp_to_ns(by_speed.history_stamp)
    assert [stamp_to_ns(r.frames[0].header.stamp) - history_ns for r in (by_stamps, by_speed, slow)] == \
        [8 * STEP_NS, 8 * STEP_NS, 16 * STEP_NS]
    stamps_win = score(executor, service, [path(poses, stamped=True)], speed=0.5)
    assert "of 8 steps" in stamps_win.message and stamps_win.scores[0] == pytest.approx(by_stamps.scores[0], abs=1e-6)
    # paths of different lengths share the longest horizon: the short one waits at its end
    mixed = score(executor, service, [path(arc(0.0, seconds=1.0, origin=ROBOT)), path(poses)], speed=1.0)
    assert mixed.success and "2 paths of 4..8 steps, predicted at 2 s" in mixed.message, mixed.message


def test_bad_requests_get_a_clear_message_and_the_node_keeps_serving(served):
    executor, node, _, service = served
    assert node.set_parameters([Parameter("max_candidates", value=3)])[0].successful
    good = path(arc(0.0, origin=ROBOT))
    nan_pose = path(arc(0.0, origin=ROBOT))
    nan_pose.poses[2].pose.position.y = float("nan")
    stray = path(arc(0.0, origin=ROBOT))
    stray.poses[1].header.frame_id = "map"
    small_goal = rgb_to_image(camera_frame(1)[:24], ns_to_stamp(0), "camera")
    cases = [
        (dict(paths=[]), "no paths"),
        (dict(paths=[good] * 4), "4 paths exceeds max_candidates=3"),
        (dict(paths=[good, nan_pose]), "path 1 pose 2 is not finite"),
        (dict(paths=[good, path(arc(0.0, seconds=5.0, origin=ROBOT))]), "path 1 lasts 5.00 s, 20 steps of 0.25 s, "
                                                                        "over max_steps=16"),
        (dict(paths=[path(arc(0.0), frame="map")]), "path 0 is in frame 'map'; accepted are 'odom'"),
        (dict(paths=[path(arc(0.0), frame="")]), "path 0 is in frame ''"),
        (dict(paths=[stray]), "one of its poses is in 'map'"),
        (dict(paths=[good], speed=0.0), "path 0: its poses carry no stamps"),
        (dict(paths=[good], speed=float("nan")), "speed must be a finite number"),
        (dict(paths=[path(arc(0.0)[:1])]), "path 0 has 1 pose(s)"),
        (dict(paths=[good], goal=False), "nothing to return"),
        (dict(paths=[good], goal=small_goal), "goal image is 64x24 but the camera frames are 64x48"),
    ]
    for request, message in cases:
        response = score(executor, service, **{"speed": 1.0, **request})
        assert not response.success and message in response.message, (message, response.message)
        assert not response.scores and not response.frames
    assert node.counters["requests_failed"] == len(cases)
    response = score(executor, service, [good] * 3, speed=1.0)
    assert response.success and len(response.scores) == 3, response.message


def test_odometry_frame_paths_need_odometry_and_robot_frame_ones_do_not(graph):
    executor, node, client_node = graph
    activate(node)
    stream(executor, node, client_node, 2, with_odometry=False)
    service = client_node.create_client(ScorePaths, "/nwm_node/score_paths")
    refused = score(executor, service, [path(arc(0.0), frame="base_link"), path(arc(0.0))], speed=1.0)
    assert not refused.success and "path 1 is in the odometry frame" in refused.message, refused.message
    assert "no odometry pose" in refused.message
    assert score(executor, service, [path(arc(0.0), frame="base_link")], speed=1.0).success


def test_not_ready_before_activation(graph):
    executor, _, client_node = graph
    service = client_node.create_client(ScorePaths, "/nwm_node/score_paths")
    response = score(executor, service, [path(arc(0.0))], speed=1.0)
    assert not response.success and "not ready" in response.message


def test_score_paths_waits_for_a_running_plan(served):
    executor, node, client_node, service = served
    probe = ComputeProbe()
    assert node.set_parameters([Parameter("max_iterations", value=20)])[0].successful
    node.predictor.predict_paths = probe.wrap(node.predictor.predict_paths)
    node.predictor.plan = probe.wrap(node.predictor.plan)
    action = ActionClient(client_node, PlanTrajectory, "/nwm_node/plan_trajectory")
    feedback: list[int] = []
    plan = send_plan(executor, action, lambda m: feedback.append(m.feedback.iteration), goal_image=goal_image(),
                     num_candidates=4, iterations=20)
    assert plan.accepted
    assert spin_until(executor, lambda: feedback)  # the plan is computing: score paths now
    assert service.wait_for_service(timeout_sec=TIMEOUT_S)
    scoring = service.call_async(ScorePaths.Request(paths=[path(arc(0.0, origin=ROBOT))], goal=goal_image(), speed=1.0))
    assert wait_result(executor, plan).status == GoalStatus.STATUS_SUCCEEDED
    executor.spin_until_future_complete(scoring, timeout_sec=TIMEOUT_S)
    assert scoring.done() and scoring.result().success, scoring.result().message  # it waited its turn
    assert probe.peak == 1, "score_paths computed during a plan"


def test_the_latency_benchmark_writes_its_figures(checkpoint, tmp_path, capsys):
    import json

    from nwm_ros.cli import run as nwm

    out = tmp_path / "score_paths.json"
    assert nwm(["bench", "score-paths", "--checkpoint", checkpoint, "--paths", "3", "--repeats", "1",
                "--domain-id", str(next_domain_id()), "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["paths"] == 3 and len(report["round_trip_ms"]["3"]) == 1 and report["euler_steps"] == 2
    assert report["median_round_trip_ms"] > 0 and np.isfinite(report["marginal_ms_per_path"])
    assert "3 paths of 8 steps" in capsys.readouterr().out


def test_the_round_trip_benchmark_splits_each_request_into_parts_that_add_up(checkpoint, tmp_path):
    import json
    import subprocess
    import sys

    out = tmp_path / "node.json"
    ended = subprocess.run([sys.executable, "-m", "nwm_ros.cli", "bench", "node", "--checkpoint", checkpoint,
                            "--counts", "2", "--rounds", "2", "--node-parameters", "compile_candidates:=[0]",
                            "--domain-id", str(next_domain_id()), "--json", str(out)],
                           capture_output=True, text=True, timeout=600)
    assert ended.returncode == 0, ended.stderr
    report = json.loads(out.read_text())
    assert report["compile"] == "off" and set(report["first"]) == {"predict 120 + frames", "plan"}
    assert set(report["steady"]) == {"predict 2 + frames", "predict 2", "predict 120 + frames", "predict 120",
                                     "score_paths 32", "plan"}
    for name, parts in report["steady"].items():
        assert all(parts[part]["median"] >= 0 for part in parts), name
    first = report["first"]["predict 120 + frames"]
    assert first["decode"] > 0 and first["model"] > 0 and first["goal_encode"] > 0
    total = sum(first[part] for part in ("conversion", "goal_encode", "model", "decode", "message", "transport"))
    assert total <= first["round_trip"] + 1e-6  # the parts are disjoint pieces of the round trip
    assert report["steady"]["predict 2"]["decode"]["median"] == 0  # no frames asked, none decoded
    assert "| request | round trip median (p95) ms |" in ended.stdout

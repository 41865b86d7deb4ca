"""Faults: a client that vanishes mid-call, a compile that fails, SIGINT / SIGTERM during a prediction, during a
plan and while a follower drives, a truncated bag."""

from __future__ import annotations

import os
import signal
import subprocess
import time
import sys
from contextlib import contextmanager

import pytest
import rclpy
from action_msgs.msg import GoalStatus
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from rclpy.action import ActionClient, ActionServer
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from ros_graph import TIMEOUT_S, call, camera_frame, candidates, next_domain_id, send_plan, spin_until, stream
from sensor_msgs.msg import Image

from nwm_msgs.action import PlanTrajectory
from nwm_msgs.msg import ActionSequence, PlanarAction
from nwm_msgs.srv import PredictFutures
from nwm_core.serving import Predictor
from nwm_ros.cli import run as nwm
from nwm_ros.conversions import ns_to_stamp, rgb_to_image
from nwm_ros.sim import LATCHED


# rclpy warns that the vanished client will not get its response: that is the fault being injected
@pytest.mark.filterwarnings("ignore:failed to send response:RuntimeWarning")
def test_a_client_that_disappears_mid_call_does_not_hurt_the_node(graph):
    executor, node, client_node = graph
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    node.trigger_activate()
    stream(executor, node, client_node, 2)
    leaving = Node("leaving_client", context=executor.context)
    service = leaving.create_client(PredictFutures, "/nwm_node/predict_futures")
    assert service.wait_for_service(timeout_sec=TIMEOUT_S)
    requests_before = node.counters["requests"]
    service.call_async(PredictFutures.Request(candidates=candidates(32), euler_steps=4))
    executor.add_node(leaving)
    executor.spin_once(timeout_sec=1.0)  # let the request reach the node
    executor.remove_node(leaving)
    leaving.destroy_node()
    staying = client_node.create_client(PredictFutures, "/nwm_node/predict_futures")
    response = call(executor, staying, PredictFutures.Request(candidates=candidates(2)))
    assert response.success, response.message
    assert node.counters["requests"] == requests_before + 2


def test_a_compile_that_fails_leaves_the_node_serving_eagerly(graph, monkeypatch):
    executor, node, client_node = graph

    def no_compiler(self, candidates):
        raise RuntimeError("no C++ compiler")

    monkeypatch.setattr(Predictor, "compile_queries", no_compiler)
    assert node.set_parameters([Parameter("compile_candidates", value=[2])])[0].successful
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS  # the speed-up is lost, not the node
    node.trigger_activate()
    background = node.predictor.background_compile
    assert background.wait([2], 60.0) and background.states == {2: "failed"}
    assert node.predictor.compiled_candidates == []
    values = {kv.key: kv.value for kv in node.diagnostics().values}
    assert values["compile"] == "2 failed" and "no C++ compiler" in values["compile_errors"]
    stream(executor, node, client_node, 2)
    service = client_node.create_client(PredictFutures, "/nwm_node/predict_futures")
    response = call(executor, service, PredictFutures.Request(candidates=candidates(2)))
    assert response.success, response.message


@contextmanager
def node_process(module: str, *parameters: str):
    """`python -m module --ros-args -p ...` on a domain id of its own, and (process, client node, executor) beside
    it; the process is killed if it is still running at the end."""
    domain_id = next_domain_id()
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    command = [sys.executable, "-m", module, "--ros-args", *(a for p in parameters for a in ("-p", p))]
    process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    client = Node("signal_client", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(client)
    try:
        yield process, client, executor
    finally:
        if process.poll() is None:
            process.kill()
        executor.shutdown(timeout_sec=1.0)
        client.destroy_node()
        context.try_shutdown()


@pytest.mark.parametrize("request_kind", ["predict", "plan"])
@pytest.mark.parametrize("signal_number", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_during_a_request_answers_it_as_failed_and_exits_cleanly(checkpoint, signal_number, request_kind):
    with node_process("nwm_ros.node", f"checkpoint:={checkpoint}", "compile_candidates:=[0]") as (process, client,
                                                                                                  executor):
        requests = [0]  # the node's request count, from its diagnostics
        client.create_subscription(DiagnosticArray, "/diagnostics", lambda message: requests.__setitem__(
            0, int({v.key: v.value for v in message.status[0].values}["requests"])), 10)
        service = client.create_client(PredictFutures, "/nwm_node/predict_futures")
        assert service.wait_for_service(timeout_sec=TIMEOUT_S), "nwm_node did not come up"
        images = client.create_publisher(Image, "image", 10)
        ready = None
        for i in range(50):  # until the node has a frame: each answer tells
            images.publish(rgb_to_image(camera_frame(i), ns_to_stamp(10**9 * (1 + i)), "camera"))
            ready = call(executor, service, PredictFutures.Request(candidates=candidates(1), euler_steps=1))
            if ready.success:
                break
        assert ready is not None and ready.success, ready.message if ready else "no answer"
        answered = i + 1
        if request_kind == "predict":  # 120 candidates x 50 Euler steps: long enough to be inside it
            answer = service.call_async(PredictFutures.Request(candidates=candidates(120), euler_steps=50))
        else:
            action = ActionClient(client, PlanTrajectory, "/nwm_node/plan_trajectory")
            handle = send_plan(executor, action, goal_image=rgb_to_image(camera_frame(99), ns_to_stamp(0), "camera"),
                               num_candidates=120, euler_steps=50, iterations=100)
            assert handle.accepted
            answer = handle.get_result_async()
        assert spin_until(executor, lambda: requests[0] > answered), "the node never started the request"
        assert not answer.done()  # the node is inside the request
        process.send_signal(signal_number)
        executor.spin_until_future_complete(answer, timeout_sec=TIMEOUT_S)
        _, stderr = process.communicate(timeout=120)
    assert process.returncode == 0, stderr
    assert "Traceback" not in stderr and "publisher is invalid" not in stderr, stderr
    assert "Goal state not set" not in stderr, stderr
    assert answer.done(), "the request in flight got no answer"
    if request_kind == "predict":
        response = answer.result()
        assert not response.success and "shutting down" in response.message, response.message
    else:
        outcome = answer.result()
        assert outcome.status == GoalStatus.STATUS_ABORTED and not outcome.result.success, outcome.result.message


def test_a_signal_while_the_node_compiles_in_the_background_exits_cleanly_and_at_once(checkpoint):
    with node_process("nwm_ros.node", f"checkpoint:={checkpoint}", "compile_candidates:=[120, 7]",
                      "compile_wait_s:=0.0") as (process, client, executor):
        compile_state = [""]
        client.create_subscription(DiagnosticArray, "/diagnostics", lambda message: compile_state.__setitem__(
            0, {v.key: v.value for v in message.status[0].values}["compile"]), 10)
        assert spin_until(executor, lambda: "120 compiling" in compile_state[0]), compile_state[0]
        process.send_signal(signal.SIGINT)
        signalled = time.monotonic()
        _, stderr = process.communicate(timeout=120)
    assert process.returncode == 0, stderr
    assert time.monotonic() - signalled < 10.0  # a compile is not waited out
    assert "Traceback" not in stderr and "terminate called" not in stderr, stderr


class PlanServer:
    """Stands in for nwm_node's action: every goal gets a 16 s plan at 1 m/s."""

    def __init__(self, node: Node):
        steps = [PlanarAction(dx=0.25, dy=0.0, dtheta=0.0)] * 64
        self.result = PlanTrajectory.Result(success=True, actions=ActionSequence(steps=steps, step_dt=0.25))
        self.server = ActionServer(node, PlanTrajectory, "/nwm_node/plan_trajectory", execute_callback=self.execute)

    def execute(self, goal_handle):
        goal_handle.succeed()
        return self.result


@pytest.mark.parametrize("signal_number", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_to_a_driving_follower_leaves_cmd_vel_at_zero(checkpoint, signal_number):
    parameters = (f"checkpoint:={checkpoint}", "stop_threshold:=-1.0", "execute_steps:=64")
    with node_process("nwm_ros.follower", *parameters) as (process, robot, executor):
        commands: list[Twist] = []
        PlanServer(robot)  # the node keeps its action server
        robot.create_subscription(Twist, "cmd_vel", commands.append, 100)
        goal = robot.create_publisher(Image, "/nwm_sim/goal_image", LATCHED)
        goal.publish(rgb_to_image(camera_frame(99), ns_to_stamp(0), "camera"))
        camera = robot.create_publisher(Image, "image", qos_profile_sensor_data)
        frame = rgb_to_image(camera_frame(0), ns_to_stamp(10**9), "camera")
        robot.create_timer(0.2, lambda: camera.publish(frame))  # a 5 Hz camera
        assert spin_until(executor, lambda: commands and commands[-1].linear.x > 0.5), "the follower never drove"
        process.send_signal(signal_number)
        _, stderr = process.communicate(timeout=120)
        stopped = spin_until(executor, lambda: commands[-1].linear.x == 0.0 and commands[-1].angular.z == 0.0,
                             timeout_s=5.0)  # what it sent before exiting may still be on its way
    assert process.returncode == 0, stderr
    assert "Traceback" not in stderr, stderr
    assert stopped, f"the last cmd_vel is {commands[-1]}"


def test_a_truncated_source_bag_is_reported_and_nothing_is_written(shared_data, tmp_path, capsys):
    source = tmp_path / "source"
    assert nwm(["bag", "convert", str(shared_data / "go_stanford" / "no1vc_10_0"), str(source)]) == 0
    (mcap,) = source.glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])  # recording cut off mid-write
    capsys.readouterr()
    out = tmp_path / "converted"
    assert nwm(["bag", "convert", str(source), str(out)]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("nwm bag: error:") and str(source) in error and len(error.splitlines()) == 1
    assert not out.exists() and not (tmp_path / ".converted.partial").exists()

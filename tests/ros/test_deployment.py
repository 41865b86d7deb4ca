"""nwm_node as a robot stack deploys it: under Nav2's lifecycle manager (transitions by id), beside a second
robot (namespaces, the shipped parameter files, diagnostics told apart), with start-up values from a file,
both camera transports, a renamed action, and the follower stopping its robot.

Launch-free like the rest of tests/ros: one Context and domain id per test (conftest.py), executors spun
with timeouts, teardown in `finally`.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from action_msgs.msg import GoalStatus
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.action import ActionClient, ActionServer
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from ros_graph import (
    STEP_NS,
    TIMEOUT_S,
    activate,
    call,
    camera_frame,
    candidates,
    goal_image,
    next_domain_id,
    send_plan,
    spin_until,
    stream,
    unconfigured_beside_manager,
    wait_result,
)
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from nwm_core.data.image_codecs import encode_jpeg
from nwm_msgs.action import PlanTrajectory
from nwm_msgs.msg import ActionSequence, PlanarAction
from nwm_msgs.srv import PredictFutures
from nwm_ros.conversions import ns_to_stamp, rgb_to_image
from nwm_ros.executor import ServingExecutor
from nwm_ros.follower import PARAMETERS as FOLLOWER_PARAMETERS
from nwm_ros.follower import FollowerNode
from nwm_ros.node import PARAMETERS, NwmNode
from nwm_ros.sim import LATCHED, SimNode
from nwm_ros.sim import PARAMETERS as SIM_PARAMETERS

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config"
QUICK_S = 5.0  # how long to wait for something that happens at once when it works
BASE_NS = 10**9 * 100  # ros_graph.stream's first stamp


def change_state(executor, client, transition_id: int) -> bool:
    return call(executor, client, ChangeState.Request(transition=Transition(id=transition_id))).success


def state_id(executor, client) -> int:
    return call(executor, client, GetState.Request()).current_state.id


# --- 1: transitions by id ---------------------------------------------------------------------------
def test_a_transition_id_the_state_does_not_offer_is_answered_false_and_the_node_lives_on(ros_context, checkpoint):
    executor, node, manager = unconfigured_beside_manager(ros_context, checkpoint)
    try:
        changes = manager.create_client(ChangeState, "/nwm_node/change_state")
        states = manager.create_client(GetState, "/nwm_node/get_state")
        assert not change_state(executor, changes, Transition.TRANSITION_ACTIVATE)  # unconfigured: no activate
        assert not change_state(executor, changes, 99)  # no such transition at all
        assert state_id(executor, states) == State.PRIMARY_STATE_UNCONFIGURED  # the node still answers
        assert change_state(executor, changes, Transition.TRANSITION_CONFIGURE)
        assert not change_state(executor, changes, Transition.TRANSITION_CONFIGURE)  # inactive: configured already
        assert change_state(executor, changes, Transition.TRANSITION_ACTIVATE)
        assert state_id(executor, states) == State.PRIMARY_STATE_ACTIVE
    finally:
        executor.shutdown(timeout_sec=2.0)
        manager.destroy_node()
        node.destroy_node()


# --- Done when: two namespaced nodes from the shipped parameter file ------------------------------------
def test_two_namespaced_nodes_from_the_shipped_file_are_driven_by_id_and_told_apart(ros_context, checkpoint):
    executor = ServingExecutor(context=ros_context)
    robots = ("robot1", "robot2")
    nodes, clients = {}, {}
    try:
        for robot in robots:
            nodes[robot] = NwmNode(context=ros_context,
                                   cli_args=["--ros-args", "-r", f"__ns:=/{robot}",
                                             "--params-file", str(CONFIG / "nwm_node.yaml")],
                                   parameter_overrides=[Parameter("checkpoint", value=checkpoint),
                                                        Parameter("hardware_id", value=f"{robot}_cpu"),
                                                        Parameter("diagnostics_period_s", value=0.2),
                                                        Parameter("compile_candidates", value=[0])])  # eager: fast
            clients[robot] = Node("manager", namespace=f"/{robot}", context=ros_context)
            executor.add_node(nodes[robot])
            executor.add_node(clients[robot])
        reports: dict[str, DiagnosticArray] = {}
        clients["robot1"].create_subscription(
            DiagnosticArray, "/diagnostics", lambda m: reports.update({s.name: s for s in m.status}), 10)

        def drive(robot: str, transition_id: int) -> bool:
            client = clients[robot].create_client(ChangeState, f"/{robot}/nwm_node/change_state")
            return change_state(executor, client, transition_id)

        def predict(robot: str) -> PredictFutures.Response:
            client = clients[robot].create_client(PredictFutures, f"/{robot}/nwm_node/predict_futures")
            return call(executor, client, PredictFutures.Request(candidates=candidates(2)))

        for round_ in range(2):  # configure / activate / deactivate / cleanup, then the same again
            for robot in robots:
                assert not drive(robot, Transition.TRANSITION_ACTIVATE)  # unconfigured: not offered
                assert drive(robot, Transition.TRANSITION_CONFIGURE)
                assert not drive(robot, Transition.TRANSITION_CONFIGURE)  # inactive: not offered
                assert drive(robot, Transition.TRANSITION_ACTIVATE)
                stream(executor, nodes[robot], clients[robot], 2, base_ns=BASE_NS + round_ * 10 * STEP_NS)
            for robot in robots:
                response = predict(robot)
                assert response.success and response.history_length == 2, (robot, response.message)
            names = {f"/{robot}/nwm_node: world model" for robot in robots}
            assert spin_until(executor, lambda: names <= reports.keys()), sorted(reports)
            assert {reports[f"/{robot}/nwm_node: world model"].hardware_id for robot in robots} == \
                {"robot1_cpu", "robot2_cpu"}
            for robot in robots:
                assert not drive(robot, Transition.TRANSITION_CLEANUP)  # active: deactivate first
                assert drive(robot, Transition.TRANSITION_DEACTIVATE)
                assert "inactive" in predict(robot).message  # answered, not hung
                assert drive(robot, Transition.TRANSITION_CLEANUP)
                assert "unconfigured" in predict(robot).message
    finally:
        executor.shutdown(timeout_sec=2.0)
        for node in [*clients.values(), *nodes.values()]:
            node.destroy_node()


# --- 4: diagnostics named after the node ------------------------------------------------------------------
def test_the_diagnostics_status_carries_the_full_node_name_and_the_hardware_id_parameter(ros_context, checkpoint):
    node = NwmNode(context=ros_context, namespace="/robot7",
                   parameter_overrides=[Parameter("checkpoint", value=checkpoint),
                                        Parameter("hardware_id", value="jetson_orin")])
    try:
        status = node.diagnostics()
        assert (status.name, status.hardware_id) == ("/robot7/nwm_node: world model", "jetson_orin")
        assert node.describe_parameter("hardware_id").description
        assert node.set_parameters([Parameter("hardware_id", value="nuc")])[0].successful
        assert node.diagnostics().hardware_id == "nuc"
    finally:
        node.destroy_node()


# --- 5: the shipped parameter files apply in a namespace ---------------------------------------------------
@pytest.mark.parametrize("name, make, parameters, changed", [
    ("nwm_node", NwmNode, PARAMETERS, ("max_candidates", 100)),
    ("nwm_sim", SimNode, SIM_PARAMETERS, ("cmd_vel_timeout_s", 1.5)),
    ("nwm_follower", FollowerNode, FOLLOWER_PARAMETERS, ("replan_period_s", 2.5)),
], ids=["nwm_node", "nwm_sim", "nwm_follower"])
@pytest.mark.declared_defaults
def test_a_shipped_parameter_file_applies_in_a_namespace(ros_context, checkpoint, tmp_path, name, make, parameters,
                                                          changed):
    shipped = yaml.safe_load((CONFIG / f"{name}.yaml").read_text())
    assert list(shipped) == [f"/**/{name}"]
    values = shipped[f"/**/{name}"]["ros__parameters"]
    declared = {key for key, (default, _) in parameters.items() if not isinstance(default, Parameter.Type)}
    assert set(values) == declared  # every parameter that has a default
    parameter, value = changed
    assert values[parameter] != value
    values[parameter] = value  # one value off its default, so that applying the file shows
    copy = tmp_path / f"{name}.yaml"
    copy.write_text(yaml.safe_dump(shipped))
    node = make(context=ros_context, cli_args=["--ros-args", "-r", "__ns:=/robot2", "--params-file", str(copy)],
                parameter_overrides=[Parameter("checkpoint", value=checkpoint)] if name != "nwm_sim" else [])
    try:
        assert node.get_fully_qualified_name() == f"/robot2/{name}"
        for key, expected in values.items():
            if key != "checkpoint":
                assert node.get_parameter(key).value == expected, key
    finally:
        node.destroy_node()


# --- 6: the action's name is a parameter ------------------------------------------------------------------
def test_the_plan_action_is_renamed_by_its_parameter(ros_context, checkpoint):
    executor = ServingExecutor(context=ros_context)
    node = NwmNode(context=ros_context, cli_args=["--ros-args", "-p", "plan_action_name:=/robot1/planner"],
                   parameter_overrides=[Parameter("checkpoint", value=checkpoint)])
    client = Node("client", context=ros_context)
    executor.add_node(node)
    executor.add_node(client)
    try:
        activate(node)
        renamed = ActionClient(client, PlanTrajectory, "/robot1/planner")
        outcome = wait_result(executor, send_plan(executor, renamed, goal_image=goal_image()))
        assert not outcome.result.success and "no camera frame" in outcome.result.message  # this node answered
        assert not ActionClient(client, PlanTrajectory, "/nwm_node/plan_trajectory").wait_for_server(timeout_sec=1.0)
    finally:
        executor.shutdown(timeout_sec=2.0)
        client.destroy_node()
        node.destroy_node()


def test_an_invalid_plan_action_name_fails_configure_naming_it(ros_context, checkpoint, capfd):
    node = NwmNode(context=ros_context, parameter_overrides=[Parameter("checkpoint", value=checkpoint),
                                                             Parameter("plan_action_name", value="two words")])
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert "configure failed: plan_action_name:" in capfd.readouterr().err
    finally:
        node.destroy_node()


# --- 7: raw and compressed copies of one frame --------------------------------------------------------------
def test_the_copy_of_a_frame_on_the_other_transport_is_skipped_without_a_warning(graph, capfd):
    executor, node, client = graph
    activate(node)
    raw = client.create_publisher(Image, "image", qos_profile_sensor_data)
    jpeg = client.create_publisher(CompressedImage, "image/compressed", qos_profile_sensor_data)
    assert spin_until(executor, lambda: raw.get_subscription_count() == 1 and jpeg.get_subscription_count() == 1)

    def publish(transport: str, index: int) -> None:
        received = node.counters["images_received"]
        stamp = ns_to_stamp(BASE_NS + index * STEP_NS)
        if transport == "raw":
            raw.publish(rgb_to_image(camera_frame(index), stamp, "camera"))
        else:
            message = CompressedImage(format="jpeg", data=encode_jpeg(camera_frame(index)))
            message.header.stamp, message.header.frame_id = stamp, "camera"
            jpeg.publish(message)
        assert spin_until(executor, lambda: node.counters["images_received"] > received)

    # each compressed copy arrives after the next raw frame (the order a loaded driver gives), the last at once
    for transport, index in (("raw", 0), ("raw", 1), ("compressed", 0), ("raw", 2), ("compressed", 1),
                             ("compressed", 2)):
        publish(transport, index)
    assert spin_until(executor, lambda: node.counters["images_skipped"] + node.counters["images_rejected"] == 3)
    assert node.counters["frames_kept"] == 3 and node.counters["images_rejected"] == 0, node.counters
    assert "went backwards" not in capfd.readouterr().err
    publish("raw", 1)  # a frame going back on its own transport is still refused, with the warning
    assert spin_until(executor, lambda: node.counters["images_rejected"] == 1)


# --- 8: start-up values get the runtime rules ----------------------------------------------------------------
@pytest.mark.parametrize("values, named", [
    ({"zero_stamp": "drop"}, "zero_stamp must be one of"),
    ({"stale_warn_s": 6.0, "stale_error_s": 5.0}, "stale_warn_s (6.0) must be below stale_error_s (5.0)"),
    ({"sample_rate_hz": 100.0}, "sample_rate_hz: 100.0 is outside its range 0.5..30"),
    ({"sample_rate_hz": 4}, "sample_rate_hz: 4 is an integer where a double is expected"),
], ids=["choice", "order", "range", "type"])
def test_a_bad_start_up_value_fails_configure_with_one_line_naming_it(ros_context, checkpoint, tmp_path, capfd,
                                                                       values, named):
    parameters = tmp_path / "bad.yaml"
    parameters.write_text(yaml.safe_dump({"/**/nwm_node": {"ros__parameters": values}}))
    node = NwmNode(context=ros_context, cli_args=["--ros-args", "--params-file", str(parameters)],
                   parameter_overrides=[Parameter("checkpoint", value=checkpoint)])
    try:
        capfd.readouterr()
        assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert node.predictor is None and node.state_label == "unconfigured"
        lines = [line for line in capfd.readouterr().err.splitlines() if "configure failed" in line]
        assert len(lines) == 1 and named in lines[0], lines
        name = next(iter(values))
        assert node.set_parameters([Parameter(name, value=PARAMETERS[name][0])])[0].successful  # a good value ...
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS  # ... and it configures
    finally:
        node.destroy_node()


def test_a_bad_start_up_value_ends_nwm_node_with_one_line_and_exit_code_1(checkpoint, tmp_path):
    parameters = tmp_path / "bad.yaml"
    parameters.write_text(yaml.safe_dump({"/**/nwm_node": {"ros__parameters": {"sample_rate_hz": 4}}}))
    env = {**os.environ, "ROS_DOMAIN_ID": str(next_domain_id()), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    ended = subprocess.run([sys.executable, "-m", "nwm_ros.node", "--ros-args", "--params-file", str(parameters),
                            "-p", f"checkpoint:={checkpoint}"], env=env, capture_output=True, text=True, timeout=120)
    lines = ended.stderr.strip().splitlines()
    assert ended.returncode == 1 and len(lines) == 1, ended.stderr
    assert "configure failed: sample_rate_hz: 4 is an integer where a double is expected" in lines[0]


# --- 9: top_k's default, a finalized node, the predicted image's CameraInfo ------------------------------------
def test_a_one_candidate_plan_with_top_k_0_takes_that_one_candidate(graph):
    executor, node, client = graph
    activate(node)
    stream(executor, node, client, 2)
    action = ActionClient(client, PlanTrajectory, "/nwm_node/plan_trajectory")
    outcome = wait_result(executor, send_plan(executor, action, goal_image=goal_image(), num_candidates=1, top_k=0,
                                              iterations=1))
    assert outcome.status == GoalStatus.STATUS_SUCCEEDED and outcome.result.success, outcome.result.message


def test_a_finalized_node_says_it_serves_no_more(graph):
    executor, node, client = graph
    activate(node)
    assert node.trigger_shutdown() == TransitionCallbackReturn.SUCCESS
    response = call(executor, client.create_client(PredictFutures, "/nwm_node/predict_futures"),
                    PredictFutures.Request(candidates=candidates(1)))
    assert not response.success and "finalized" in response.message, response.message
    assert "configure and activate" not in response.message


def test_the_predicted_image_comes_with_a_camera_info_of_its_own_size(graph):
    executor, node, client = graph
    activate(node)
    stream(executor, node, client, 2)
    images, infos = [], []
    client.create_subscription(Image, "/nwm_node/predicted_image", images.append, 10)
    client.create_subscription(CameraInfo, "/nwm_node/predicted_image/camera_info", infos.append, 10)
    action = ActionClient(client, PlanTrajectory, "/nwm_node/plan_trajectory")
    outcome = wait_result(executor, send_plan(executor, action, goal_image=goal_image(), num_candidates=6, top_k=2,
                                              iterations=1))
    assert outcome.result.success, outcome.result.message
    assert spin_until(executor, lambda: images and infos)
    image, info = images[-1], infos[-1]
    assert (info.width, info.height) == (image.width, image.height)  # the predicted frame's size, not the camera's
    assert info.header == image.header
    fx, cx, fy, cy = info.k[0], info.k[2], info.k[4], info.k[5]
    assert fx == fy > 0 and (cx, cy) == (image.width / 2, image.height / 2) and info.k[8] == 1.0


# --- 2: the follower stops its robot ---------------------------------------------------------------------------
class PlanServer:
    """A stand-in for nwm_node's action: the first goal gets a 16 s plan at 1 m/s, every later one is aborted."""

    def __init__(self, context):
        self.node = Node("nwm_node", context=context)
        self.goals = 0
        self.server = ActionServer(self.node, PlanTrajectory, "~/plan_trajectory", execute_callback=self.execute)

    def execute(self, goal_handle):
        self.goals += 1
        if self.goals > 1:
            goal_handle.abort()
            return PlanTrajectory.Result(success=False, message="node inactive during planning; aborted")
        goal_handle.succeed()
        steps = [PlanarAction(dx=0.25, dy=0.0, dtheta=0.0)] * 64
        return PlanTrajectory.Result(success=True, actions=ActionSequence(steps=steps, step_dt=0.25))


def test_the_follower_publishes_zero_when_a_plan_is_aborted_and_on_halt(ros_context, checkpoint):
    executor = ServingExecutor(context=ros_context)
    server = PlanServer(ros_context)
    robot = Node("robot", context=ros_context)
    commands: list[Twist] = []
    robot.create_subscription(Twist, "cmd_vel", commands.append, 100)
    goal = robot.create_publisher(Image, "/nwm_sim/goal_image", LATCHED)
    goal.publish(goal_image())
    camera = robot.create_publisher(Image, "image", qos_profile_sensor_data)
    follower = FollowerNode(context=ros_context, parameter_overrides=[
        Parameter("checkpoint", value=checkpoint), Parameter("stop_threshold", value=-1.0),
        Parameter("execute_steps", value=64), Parameter("replan_period_s", value=0.5)])
    for node in (server.node, robot, follower):
        executor.add_node(node)
    try:
        assert spin_until(executor, lambda: camera.get_subscription_count() == 1)
        camera.publish(rgb_to_image(camera_frame(0), ns_to_stamp(BASE_NS), "camera"))
        assert spin_until(executor, lambda: follower.plans == 1 and commands and commands[-1].linear.x > 0.5)
        # the second plan is aborted: the 16 s plan being driven is dropped at once, not run out
        assert spin_until(executor, lambda: follower.failures >= 1, timeout_s=TIMEOUT_S)
        assert spin_until(executor, lambda: commands[-1].linear.x == 0.0, timeout_s=QUICK_S), commands[-1]

        server.goals = 0  # the next plan is driven again, then halt stops it
        assert spin_until(executor, lambda: commands[-1].linear.x > 0.5)
        follower.halt(timeout_s=QUICK_S)
        count = len(commands)
        assert spin_until(executor, lambda: len(commands) > count, timeout_s=QUICK_S)
        assert commands[count].linear.x == 0.0 and commands[count].angular.z == 0.0
    finally:
        executor.shutdown(timeout_sec=2.0)
        for node in (follower, robot, server.node):
            node.destroy_node()

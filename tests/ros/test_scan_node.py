"""nwm_node with a scan, launch-free: plans keep clear of what the scan sees, say when they could not check,
and malformed scans are counted while the node keeps serving; the goal_score parameter."""

from __future__ import annotations

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.action import ActionClient
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from ros_graph import STEP_NS, activate, goal_image, odometry, send_plan, spin_until, stream, wait_result
from sensor_msgs.msg import LaserScan

from nwm_core.sim.scan import ScanConfig
from nwm_msgs.action import PlanTrajectory
from nwm_ros.conversions import ns_to_stamp, path_poses
from nwm_ros.node import NwmNode
from nwm_ros.scan_intake import NOT_CHECKED
from nwm_ros.sim import laser_scan

BASE_NS = 100 * 10**9  # stream()'s first frame; frame i is at BASE_NS + i * STEP_NS, x = 0.1 i, facing +x
FRAMES = 4
NEWEST_NS = BASE_NS + (FRAMES - 1) * STEP_NS
WALL_X = 1.1  # odometry frame: 0.8 m ahead of the newest frame's pose
CLEARANCE = 0.3 + 0.15  # robot_radius + the safety_margin set below


def wall_scan(stamp_ns: int, robot_x: float) -> tuple[LaserScan, np.ndarray]:
    """A full-turn scan from (robot_x, 0) facing +x of a wall along x = WALL_X for |y| <= 2; its returns in the
    odometry frame."""
    config = ScanConfig()
    distance = WALL_X - robot_x
    with np.errstate(divide="ignore"):
        ranges = np.where(np.abs(np.tan(config.angles)) * distance <= 2.0, distance / np.cos(config.angles), np.inf)
    ranges = np.where(np.cos(config.angles) > 0, ranges, np.inf)
    hits = np.isfinite(ranges)
    points = np.stack([robot_x + ranges[hits] * np.cos(config.angles[hits]),
                       ranges[hits] * np.sin(config.angles[hits])], axis=-1)
    return laser_scan(ranges, config, ns_to_stamp(stamp_ns), "base_scan"), points


@pytest.fixture
def scan_graph(graph):
    """The graph with scan_topic "scan", active, FRAMES frames in the history; (executor, node, client, scans)."""
    executor, node, client = graph
    assert node.set_parameters([Parameter("scan_topic", value="scan"),
                                Parameter("safety_margin", value=0.15)])[0].successful
    activate(node)
    stream(executor, node, client, FRAMES, base_ns=BASE_NS)
    frozen = node.monotonic()
    node.monotonic = lambda: frozen  # the frames stay fresh in diagnostics however long a plan takes
    scans = client.create_publisher(LaserScan, "scan", qos_profile_sensor_data)
    assert spin_until(executor, lambda: scans.get_subscription_count() > 0)
    return executor, node, client, scans


def publish_scan(executor, node, scans, message: LaserScan) -> None:
    received = node.scan_intake.received
    scans.publish(message)
    assert spin_until(executor, lambda: node.scan_intake.received > received)


def plan(executor, client, **fields) -> PlanTrajectory.Result:
    action = ActionClient(client, PlanTrajectory, "/nwm_node/plan_trajectory")
    handle = send_plan(executor, action, goal_image=goal_image(), num_candidates=40, top_k=3, **fields)
    assert handle.accepted
    return wait_result(executor, handle).result


def test_a_plan_keeps_clear_of_a_wall_the_scan_sees_ahead(scan_graph):
    executor, node, client, scans = scan_graph
    # the robot drives on at 0.5 m/s: CEM centres its samples on 1 m in 2 s, through the wall 0.8 m ahead
    moving = odometry(NEWEST_NS + 10**7, 0.1 * (FRAMES - 1))
    moving.twist.twist.linear.x = 0.5
    received = node.counters["odometry_received"]
    odom = client.create_publisher(Odometry, "odom", 50)
    assert spin_until(executor, lambda: odom.get_subscription_count() > 0)
    odom.publish(moving)
    assert spin_until(executor, lambda: node.counters["odometry_received"] > received)
    calls = []
    original = node.predictor.plan
    node.predictor.plan = lambda *args, **kwargs: calls.append(kwargs) or original(*args, **kwargs)
    # taken one frame earlier, 0.1 m further back: the node moves the returns to the newest frame's pose
    message, wall = wall_scan(NEWEST_NS - STEP_NS, 0.1 * (FRAMES - 2))
    publish_scan(executor, node, scans, message)

    result = plan(executor, client)
    assert result.success, result.message
    assert calls[0]["clearance_m"] == pytest.approx(CLEARANCE) and calls[0]["goal_score"] == "cosine"
    np.testing.assert_allclose(calls[0]["obstacles"], wall - [0.1 * (FRAMES - 1), 0.0], atol=1e-5)
    dropped = int(result.message.split("; obstacles: ")[1].split()[0])
    assert dropped > 0, result.message  # candidates CEM sampled would have hit the wall
    poses = path_poses(result.path)[:, :2]
    nearest = np.linalg.norm(poses[:, None] - wall[None], axis=-1).min()
    assert nearest >= CLEARANCE - 1e-6, (nearest, poses.tolist())
    values = {kv.key: kv.value for kv in node.diagnostics().values}
    assert values["plans_checked"] == "1" and values["scans_rejected"] == "0"


def test_a_plan_without_a_scan_says_so_and_diagnostics_warn(scan_graph):
    executor, node, client, _ = scan_graph
    result = plan(executor, client)
    assert result.success, result.message
    assert f"no scan within scan_timeout_s: {NOT_CHECKED}" in result.message
    status = node.diagnostics()
    assert status.level == DiagnosticStatus.WARN and "no valid scan on 'scan' yet" in status.message
    assert {kv.key: kv.value for kv in status.values}["plans_unchecked"] == "1"


def test_a_stale_scan_is_not_used(scan_graph):
    executor, node, client, scans = scan_graph
    message, _ = wall_scan(BASE_NS, 0.0)  # the first frame's: 0.75 s before the newest
    publish_scan(executor, node, scans, message)
    result = plan(executor, client)
    assert result.success, result.message
    assert f"no scan within scan_timeout_s: {NOT_CHECKED}" in result.message and "0.75 s older" in result.message
    status = node.diagnostics()
    assert status.level == DiagnosticStatus.WARN and "made without obstacles" in status.message


def test_malformed_scans_are_counted_and_the_node_keeps_serving(scan_graph):
    executor, node, client, scans = scan_graph
    bad = []
    for fields in ({"ranges": [1.0] * 10}, {"angle_increment": float("nan")}, {"range_min": 20.0}):
        message, _ = wall_scan(NEWEST_NS, 0.1 * (FRAMES - 1))
        for name, value in fields.items():
            setattr(message, name, value)
        bad.append(message)
    for message in bad:
        publish_scan(executor, node, scans, message)
    assert node.scan_intake.latest is None
    values = {kv.key: kv.value for kv in node.diagnostics().values}
    assert values["scans_rejected"] == "3"
    assert values["scan_rejections"] == "non_finite_limits=1, range_limits=1, ranges_length=1"
    publish_scan(executor, node, scans, wall_scan(NEWEST_NS, 0.1 * (FRAMES - 1))[0])  # a good one after them
    result = plan(executor, client)
    assert result.success and "; obstacles: " in result.message, result.message


def test_goal_score_accepts_only_known_scores_and_scan_topic_waits_for_unconfigured(ros_context, checkpoint):
    node = NwmNode(context=ros_context, parameter_overrides=[Parameter("checkpoint", value=checkpoint)])
    try:
        refused = node.set_parameters([Parameter("goal_score", value="euclidean")])[0]
        assert not refused.successful and "goal_score must be one of ('cosine', 'learned')" in refused.reason
        assert node.set_parameters([Parameter("goal_score", value="learned")])[0].successful
        activate(node)
        assert not node.set_parameters([Parameter("scan_topic", value="scan")])[0].successful
    finally:
        node.destroy_node()
    started = NwmNode(context=ros_context, parameter_overrides=[Parameter("checkpoint", value=checkpoint),
                                                                Parameter("goal_score", value="nearest")])
    try:  # a start-up value skips the set callback: configure refuses it
        assert started.trigger_configure() == TransitionCallbackReturn.FAILURE
    finally:
        started.destroy_node()

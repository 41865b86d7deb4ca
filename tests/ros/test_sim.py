"""nwm_sim, launch-free: cmd_vel in, odometry that integrates it exactly out, collisions stop it, paths, goal image,
the range scan."""

from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from ros_graph import spin_until
from sensor_msgs.msg import Image, LaserScan

from nwm_core.data.synth.paths import arc_is_free, free_points
from nwm_core.data.trajectory import arc_action, compose_pose
from nwm_core.errors import NwmError
from nwm_core.sim.scan import ScanConfig, simulated_scan
from nwm_core.sim.tasks import navigation_task
from nwm_ros.conversions import image_to_rgb, odometry_pose, poses_to_path, stamp_to_ns
from nwm_ros.sim import LATCHED, SimNode

SEED = 940_000
FAST = {"physics_rate_hz": 50.0, "odom_rate_hz": 50.0, "camera_rate_hz": 1.0, "publish_clock": True,
        "cmd_vel_timeout_s": 0.0, "camera_width": 32, "camera_height": 24}


def start_sim(executor, context, **parameters):
    overrides = [Parameter(k, value=v) for k, v in {**FAST, **parameters}.items()]
    sim = SimNode(context=context, parameter_overrides=overrides)
    client = Node("sim_test_client", context=context)
    executor.add_node(sim)
    executor.add_node(client)
    odometry: list[Odometry] = []
    client.create_subscription(Odometry, "odom", odometry.append, 100)
    commands = client.create_publisher(Twist, "cmd_vel", 10)
    assert spin_until(executor, lambda: commands.get_subscription_count() > 0 and len(odometry) > 0)
    return sim, client, odometry, commands


def twist(speed: float, yaw_rate: float) -> Twist:
    message = Twist()
    message.linear.x, message.angular.z = speed, yaw_rate
    return message


def test_odometry_integrates_cmd_vel_exactly(executor, ros_context):
    world, task = navigation_task(SEED)
    speed, yaw_rate = 0.4, 0.3
    assert arc_is_free(world, task.start, speed, yaw_rate, 3.0)  # nothing in the way
    sim, _, odometry, commands = start_sim(executor, ros_context)
    commands.publish(twist(speed, yaw_rate))
    def moving():
        return [m for m in odometry if m.twist.twist.linear.x != 0.0]
    assert spin_until(executor, lambda: len(moving()) >= 50)  # one simulated second at 50 Hz
    first = odometry.index(moving()[0]) - 1  # the last odometry before the command took effect
    origin, origin_ns = odometry_pose(odometry[first]), stamp_to_ns(odometry[first].header.stamp)
    for message in odometry[first + 1 :]:
        seconds = (stamp_to_ns(message.header.stamp) - origin_ns) / 1e9
        np.testing.assert_allclose(odometry_pose(message), compose_pose(origin, arc_action(speed, yaw_rate, seconds)),
                                   atol=1e-9)
        assert (message.twist.twist.linear.x, message.twist.twist.angular.z) == (speed, yaw_rate)
        assert message.header.frame_id == "odom" and message.child_frame_id == "base_link"
    stamps = np.diff([stamp_to_ns(m.header.stamp) for m in odometry])
    assert (stamps == 20_000_000).all()  # simulated time: one message per 20 ms tick, none lost or doubled
    assert sim.robot.collisions == 0


def test_a_collision_stops_the_robot(executor, ros_context):
    world, task = navigation_task(SEED)
    sim, _, odometry, commands = start_sim(executor, ros_context, start_pose=[*task.start[:2], task.start[2] + np.pi])
    commands.publish(twist(1.0, 0.0))
    assert spin_until(executor, lambda: sim.robot.collisions == 1)
    stopped = len(odometry)
    assert spin_until(executor, lambda: len(odometry) > stopped + 10)
    last = [odometry_pose(m) for m in odometry[stopped:]]
    assert np.ptp(np.array(last), axis=0).max() == 0.0  # pressing on: it does not move
    assert odometry[-1].twist.twist.linear.x == 0.0
    assert sim.robot.collisions == 1 and not arc_is_free(world, sim.robot.pose, 1.0, 0.0, 0.05, checks=2)


def test_the_sim_drives_a_path_and_publishes_camera_and_goal_image(executor, ros_context):
    sim, client, odometry, _ = start_sim(executor, ros_context, cmd_vel_timeout_s=0.5)
    images, goals = [], []
    client.create_subscription(Image, "image", images.append, qos_profile_sensor_data)
    client.create_subscription(Image, "/nwm_sim/goal_image", goals.append, LATCHED)  # subscribed late: latched
    path = compose_pose(sim.robot.pose, arc_action(0.4, 0.2, 0.25 * np.arange(1, 5)))
    paths = client.create_publisher(type(poses_to_path(path, odometry[0].header.stamp, "odom")), "/nwm_sim/path", 10)
    assert spin_until(executor, lambda: paths.get_subscription_count() > 0 and goals and images)
    paths.publish(poses_to_path(path, odometry[-1].header.stamp, "odom"))
    assert spin_until(executor, lambda: sim.robot.twist[0] != 0.0)
    assert spin_until(executor, lambda: sim.robot.twist[0] == 0.0)  # the path's four steps are done
    np.testing.assert_allclose(sim.robot.pose, path[-1], atol=1e-9)
    np.testing.assert_array_equal(image_to_rgb(goals[0], 1 << 20), sim.robot.renderer.render(sim.goal)[0])
    assert (images[0].width, images[0].height) == (32, 24)


def facing_the_east_wall(world, distance: float) -> np.ndarray:
    """A pose `distance` m west of the arena's east wall, facing it, with nothing else within 0.3 m of the line."""
    east = world.ends[:, 0].max()
    along = np.arange(east - distance, east - 0.3, 0.05)
    for y in np.linspace(-8.0, 8.0, 65):
        if free_points(world, np.stack([along, np.full_like(along, y)], axis=-1), 0.3).all():
            return np.array([east - distance, y, 0.0])
    raise AssertionError("no clear line to the east wall")


def test_the_scan_is_the_ray_caster_at_the_published_pose_and_reads_the_wall_ahead(executor, ros_context):
    world, _ = navigation_task(SEED)
    start = facing_the_east_wall(world, 1.5)
    sim, client, odometry, _ = start_sim(executor, ros_context, start_pose=start.tolist(), scan_beams=180,
                                         scan_range_max=6.0, scan_frame_id="laser")
    scans: list[LaserScan] = []
    client.create_subscription(LaserScan, "scan", scans.append, qos_profile_sensor_data)
    assert spin_until(executor, lambda: len(scans) >= 2)
    config = ScanConfig(beams=180, range_max=6.0)
    for scan in scans:
        pose = next(odometry_pose(m) for m in odometry if m.header.stamp == scan.header.stamp)
        np.testing.assert_allclose(scan.ranges, simulated_scan(world, pose, config).astype(np.float32))
        assert scan.header.frame_id == "laser" and len(scan.ranges) == 180
        assert (scan.angle_min, scan.range_min, scan.range_max) == pytest.approx((-np.pi, 0.05, 6.0))
        assert scan.angle_increment == pytest.approx(2 * np.pi / 180)
        assert scan.angle_max == pytest.approx(scan.angle_min + 179 * scan.angle_increment)
        assert scan.ranges[90] == pytest.approx(1.5, abs=1e-5)  # beam 90 points straight ahead, at the wall
    assert np.isinf(np.array(scans[0].ranges)).any()  # the far walls are beyond range_max: +inf, no return
    stamps = [stamp_to_ns(s.header.stamp) for s in scans]
    assert np.diff(stamps).tolist() == [100_000_000] * (len(stamps) - 1)  # 10 Hz of simulated time


def test_bad_parameters_are_one_clear_error(ros_context):
    with pytest.raises(NwmError, match="start_pose must be"):
        SimNode(context=ros_context, parameter_overrides=[Parameter("start_pose", value=[1.0, 2.0])])
    with pytest.raises(NwmError, match="not free"):
        SimNode(context=ros_context, parameter_overrides=[Parameter("start_pose", value=[100.0, 0.0, 0.0])])
    with pytest.raises(NwmError, match="scan_range_min"):
        SimNode(context=ros_context, parameter_overrides=[Parameter("scan_range_min", value=9.0)])

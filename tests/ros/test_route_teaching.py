"""Teaching a route: `nwm_route_recorder` records live frames and odometry into a folder `load_route` reads, on
~/save and at shutdown; `nwm route from-bag` writes one from a bag and refuses bad input in one line."""

from __future__ import annotations

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from ros_graph import camera_frame, camera_info, odometry, spin_until
from sensor_msgs.msg import CameraInfo, Image, LaserScan
from std_srvs.srv import Trigger

from nwm_core.data.rosbag import write_bag_trajectory
from nwm_core.data.trajectory import Trajectory
from nwm_core.errors import NwmError
from nwm_core.route.folder import load_route
from nwm_core.sim.scan import ScanConfig
from nwm_ros.cli import run as nwm
from nwm_ros.conversions import ns_to_stamp, rgb_to_image
from nwm_ros.route_recorder import RouteRecorderNode
from nwm_ros.sim import laser_scan

START_NS = 1_700_000_000 * 1_000_000_000
TIMEOUT_S = 30.0


def recording_graph(ros_context, executor, checkpoint, tmp_path, topics: dict, **parameters):
    """(recorder, teacher node, its publishers in `topics` order): nwm_route_recorder on raw images writing
    tmp_path/route (`parameters` set besides), and a teacher publishing each topic name -> message type, both on
    `executor` and connected."""
    recorder = RouteRecorderNode(context=ros_context, parameter_overrides=[
        Parameter("out", value=str(tmp_path / "route")), Parameter("checkpoint", value=checkpoint),
        Parameter("image_topic_type", value="raw"), *(Parameter(k, value=v) for k, v in parameters.items())])
    teacher = Node("teacher", context=ros_context)
    publishers = [teacher.create_publisher(kind, name, qos_profile_sensor_data) for name, kind in topics.items()]
    executor.add_node(recorder)
    executor.add_node(teacher)
    assert spin_until(executor, lambda: all(p.get_subscription_count() for p in publishers), TIMEOUT_S)
    return recorder, teacher, publishers


@pytest.fixture
def taught(ros_context, executor, checkpoint, tmp_path):
    """(recorder, publish(step, x), teacher node): the recorder on raw images, writing tmp_path/route."""
    recorder, teacher, (images, poses, infos) = recording_graph(
        ros_context, executor, checkpoint, tmp_path, {"image": Image, "odom": Odometry, "camera_info": CameraInfo})

    def publish(step: int, x: float) -> None:
        """Odometry at `x`, then the camera frame, both stamped `step` quarter seconds on; each one taken."""
        stamp_ns = START_NS + step * 250_000_000
        poses.publish(odometry(stamp_ns, x))
        assert spin_until(executor, lambda: recorder.recording.odometry.last_stamp_ns == stamp_ns, TIMEOUT_S)
        taken = recorder.recording.frames_seen + recorder.rejected["no_camera"]
        images.publish(rgb_to_image(camera_frame(step), ns_to_stamp(stamp_ns), "camera"))
        assert spin_until(executor, lambda: recorder.recording.frames_seen + recorder.rejected["no_camera"] > taken,
                          TIMEOUT_S)

    def send_camera_info() -> None:
        infos.publish(camera_info(64, 48, 80.0))
        assert spin_until(executor, lambda: recorder.camera is not None, TIMEOUT_S)

    return recorder, publish, send_camera_info, teacher


def test_the_recorder_keeps_a_node_a_metre_and_saves_a_folder_that_loads(taught, executor, tmp_path):
    recorder, publish, send_camera_info, teacher = taught
    publish(0, 0.0)
    assert recorder.rejected["no_camera"] == 1 and recorder.recording.frames_seen == 0  # no camera model yet
    send_camera_info()
    for step in range(1, 14):  # 3 m in 25 cm steps
        publish(step, 0.25 * (step - 1))
    client = teacher.create_client(Trigger, "/nwm_route_recorder/save")
    assert client.wait_for_service(timeout_sec=TIMEOUT_S)
    future = client.call_async(Trigger.Request())
    executor.spin_until_future_complete(future, timeout_sec=TIMEOUT_S)
    assert future.done() and future.result().success, future.result()
    assert "saved 4 nodes (3.0 m, 64x48 frames at 80.0 deg)" in future.result().message
    route = load_route(tmp_path / "route", representation="pixel", image_size=(64, 48))
    np.testing.assert_allclose(route.poses[:, 0], [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(route.frames[1], camera_frame(5))  # raw rgb8 in, PNG out: exact
    assert route.stamps_ns[0] == START_NS + 250_000_000 and route.camera.fov_degrees == pytest.approx(80.0)

    publish(14, 3.5)  # half a metre on: not a node, but the goal when the recorder stops now
    recorder.save_at_exit()
    again = load_route(tmp_path / "route")
    assert len(again) == 5 and again.poses[-1, 0] == pytest.approx(3.5) and len(recorder.recording) == 4


def test_with_scan_topic_each_node_keeps_its_scan_and_a_malformed_scan_is_counted(ros_context, executor, checkpoint,
                                                                                 tmp_path):
    recorder, _, (images, poses, scans) = recording_graph(
        ros_context, executor, checkpoint, tmp_path, {"image": Image, "odom": Odometry, "scan": LaserScan},
        scan_topic="scan", camera_fov_degrees=80.0)
    config = ScanConfig(beams=8)
    ranges = np.full(8, 2.0)
    scans.publish(laser_scan(ranges[:3], config, ns_to_stamp(START_NS), "base_scan"))  # 3 ranges for 8 beams
    assert spin_until(executor, lambda: recorder.rejected["scan"] == 1, TIMEOUT_S)
    for step, x in enumerate((0.0, 1.0)):
        stamp_ns = START_NS + step * 1_000_000_000
        poses.publish(odometry(stamp_ns, x))
        scans.publish(laser_scan(ranges, config, ns_to_stamp(stamp_ns), "base_scan"))
        assert spin_until(executor, lambda: recorder.recording.odometry.last_stamp_ns == stamp_ns
                          and recorder.recording._recent_scans and recorder.recording._recent_scans[-1][0] == stamp_ns,
                          TIMEOUT_S)
        images.publish(rgb_to_image(camera_frame(step), ns_to_stamp(stamp_ns), "camera"))
        assert spin_until(executor, lambda: recorder.recording.frames_seen == step + 1, TIMEOUT_S)
    recorder.save_at_exit()
    route = load_route(tmp_path / "route")
    assert len(route) == 2 and [len(points) for points in route.scans] == [8, 8]
    np.testing.assert_allclose(np.hypot(*route.scans[1].T), 2.0, atol=1e-6)  # every beam's return, 2 m out


def test_a_recorder_with_nothing_recorded_says_why_it_saves_nothing(taught, tmp_path):
    recorder, *_ = taught
    response = recorder.on_save(Trigger.Request(), Trigger.Response())
    assert not response.success and "no field of view" in response.message
    assert not (tmp_path / "route").exists()


def test_the_recorder_needs_a_folder(ros_context):
    with pytest.raises(NwmError, match="needs out:=FOLDER"):
        RouteRecorderNode(context=ros_context)


def test_from_bag_writes_a_route_and_refuses_bad_input_in_one_line(checkpoint, tmp_path, capsys):
    rng = np.random.default_rng(0)
    drive = Trajectory("drive", np.stack([np.arange(9) * 0.25, np.zeros(9), np.zeros(9)], axis=1),
                       1_700_000_000.0 + np.arange(9) * 0.25, rng.integers(0, 256, (9, 24, 32, 3), dtype=np.uint8))
    bag = write_bag_trajectory(drive, tmp_path / "drive")
    out = tmp_path / "route"
    assert nwm(["route", "from-bag", str(bag), "--out", str(out), "--checkpoint", checkpoint]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("nwm route: error:") and "--fov-degrees" in error and len(error.splitlines()) == 1
    assert nwm(["route", "from-bag", str(bag), "--out", str(out), "--checkpoint", checkpoint,
                "--fov-degrees", "90"]) == 0
    assert "wrote" in capsys.readouterr().out and len(load_route(out, representation="pixel")) == 3
    assert nwm(["route", "from-bag", str(bag), "--out", str(out), "--fov-degrees", "90"]) == 2
    assert "exists; pass --force" in capsys.readouterr().err
    assert nwm(["route", "from-bag", str(bag), "--out", str(out), "--fov-degrees", "90", "--image-topic", "/x",
                "--force"]) == 2
    error = capsys.readouterr().err.strip()
    assert "no image topic /x" in error and len(error.splitlines()) == 1


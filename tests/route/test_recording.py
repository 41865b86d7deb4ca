"""`route.recording`: a bag's drive becomes a route folder that loads back with the nodes `select_nodes` keeps and
the odometry poses of their frames; bags a route cannot come from are refused with the reason."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from nwm_core.data.image_codecs import decode_jpeg, encode_jpeg
from nwm_core.data.rosbag import (
    COMPRESSED_IMAGE,
    LASER_SCAN,
    ODOMETRY,
    odometry_message,
    stamped_header,
    write_bag_trajectory,
)
from nwm_core.data.trajectory import Trajectory
from nwm_core.errors import CheckpointError, DataError
from nwm_core.route.folder import RouteError, load_route, select_nodes
from nwm_core.route.recording import RouteRecording, checkpoint_representation, route_from_bag

JAZZY = get_typestore(Stores.ROS2_JAZZY)
EPOCH_S = 1_700_000_000.0


@pytest.fixture(scope="module")
def drive() -> Trajectory:
    """3 m straight ahead in 25 cm steps at 4 Hz, then a turn in place of 60 degrees in 12-degree steps."""
    rng = np.random.default_rng(3)
    ahead = np.stack([np.arange(13) * 0.25, np.zeros(13), np.zeros(13)], axis=1)
    turn = np.stack([np.full(5, 3.0), np.zeros(5), np.radians(np.arange(1, 6) * 12.0)], axis=1)
    poses = np.concatenate([ahead, turn])
    frames = rng.integers(0, 256, (len(poses), 24, 32, 3), dtype=np.uint8)
    return Trajectory("drive", poses, EPOCH_S + np.arange(len(poses)) * 0.25, frames, fov_degrees=80.0)


def test_a_bag_becomes_the_route_of_its_nodes(drive, tmp_path):
    bag = write_bag_trajectory(drive, tmp_path / "drive")
    route = route_from_bag(bag, "pixel")
    kept = select_nodes(drive.poses)
    np.testing.assert_array_equal(kept, [0, 4, 8, 12, 15, 17])  # a metre apart, then each 36 degrees, the goal
    back = load_route(route.save(tmp_path / "route"), representation="pixel", image_size=(32, 24))
    assert len(back) == len(kept) and back.camera.fov_degrees == pytest.approx(80.0)
    np.testing.assert_allclose(back.poses, drive.poses[kept], atol=1e-9)  # the odometry stamped with each frame
    np.testing.assert_array_equal(back.stamps_ns, np.round(drive.timestamps[kept] * 1e9).astype(np.int64))
    np.testing.assert_array_equal(back.frames, [decode_jpeg(encode_jpeg(f), "x") for f in drive.frames[kept]])
    assert back.spacing_m == 1.0 and back.frame_id == "odom"


def test_spacing_and_the_field_of_view_are_options(drive, tmp_path):
    blind = write_bag_trajectory(replace(drive, fov_degrees=None), tmp_path / "blind")
    with pytest.raises(DataError, match=r"blind: no CameraInfo on /camera_info: give the camera's field of view "
                                        r"with --fov-degrees"):
        route_from_bag(blind, "pixel")
    route = route_from_bag(blind, "pixel", fov_degrees=70.0, spacing_m=2.0, spacing_deg=90.0)
    assert route.camera.fov_degrees == 70.0 and len(route) == len(select_nodes(drive.poses, 2.0, 90.0)) == 3
    with pytest.raises(DataError, match="has a CameraInfo on /camera_info .* --fov-degrees is for bags without one"):
        route_from_bag(write_bag_trajectory(drive, tmp_path / "seen"), "pixel", fov_degrees=70.0)
    with pytest.raises(DataError, match=r"--fov-degrees 200.0: must be finite degrees"):
        route_from_bag(blind, "pixel", fov_degrees=200.0)


def laser_scan(stamp_ns: int, ranges, angle_increment: float = np.pi / 2):
    """A LaserScan of `ranges` from angle 0 on (a bag's message type)."""
    return JAZZY.types[LASER_SCAN](
        header=stamped_header(JAZZY, stamp_ns, "base_link"), angle_min=0.0,
        angle_max=(len(ranges) - 1) * angle_increment, angle_increment=angle_increment, time_increment=0.0,
        scan_time=0.0, range_min=0.1, range_max=10.0, ranges=np.asarray(ranges, np.float32),
        intensities=np.zeros(0, np.float32))


def write_bag(path, odometry_poses, with_image: bool = True, scans=None):
    """A bag of one odometry message per pose (and one camera frame after each), 4 Hz from EPOCH_S; `scans`: one
    LaserScan message per pose, before its frame."""
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        odometry = writer.add_connection("/odom", ODOMETRY, typestore=JAZZY)
        image = writer.add_connection("/image/compressed", COMPRESSED_IMAGE, typestore=JAZZY) if with_image else None
        scan = writer.add_connection("/scan", LASER_SCAN, typestore=JAZZY) if scans is not None else None
        jpeg = np.frombuffer(encode_jpeg(np.zeros((24, 32, 3), np.uint8)), np.uint8)
        for step, pose in enumerate(odometry_poses):
            stamp_ns = int(EPOCH_S * 1e9) + step * 250_000_000
            writer.write(odometry, stamp_ns, JAZZY.serialize_cdr(odometry_message(JAZZY, np.asarray(pose), stamp_ns),
                                                                 ODOMETRY))
            if scan is not None:
                writer.write(scan, stamp_ns, JAZZY.serialize_cdr(scans[step](stamp_ns), LASER_SCAN))
            if image is not None:
                message = JAZZY.types[COMPRESSED_IMAGE](header=stamped_header(JAZZY, stamp_ns, "camera"),
                                                        format="jpeg", data=jpeg)
                writer.write(image, stamp_ns, JAZZY.serialize_cdr(message, COMPRESSED_IMAGE))
    return path


def test_bags_a_route_cannot_come_from_are_refused_with_the_reason(drive, tmp_path):
    poses = [(0.25 * i, 0.0, 0.0) for i in range(6)]
    with pytest.raises(DataError, match=r"no image topic .* the bag has /odom$"):
        route_from_bag(write_bag(tmp_path / "odometry_only", poses, with_image=False), "pixel", fov_degrees=90.0)
    with pytest.raises(DataError, match=r"no image topic /front/image; the bag has /image/compressed, /odom"):
        route_from_bag(write_bag(tmp_path / "named", poses), "pixel", image_topic="/front/image")
    nan = poses[:3] + [(float("nan"), 0.0, 0.0)] + poses[4:]
    with pytest.raises(DataError, match=r"nan: /odom message 3: odometry pose is not finite"):
        route_from_bag(write_bag(tmp_path / "nan", nan), "pixel", fov_degrees=90.0)
    garbage = tmp_path / "garbage.bag"
    garbage.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 4)
    with pytest.raises(DataError, match=r"garbage.bag: not a readable bag"):
        route_from_bag(garbage, "pixel", fov_degrees=90.0)
    bag = write_bag_trajectory(drive, tmp_path / "cut")
    (mcap,) = bag.glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])  # recording cut off mid-write
    with pytest.raises(DataError, match=r"cut: not a readable bag"):
        route_from_bag(bag, "pixel")
    with pytest.raises(DataError, match=r"nowhere: bag not found"):
        route_from_bag(tmp_path / "nowhere", "pixel")


def test_a_bag_with_a_scan_topic_gives_each_node_its_scan(tmp_path):
    poses = [(0.25 * i, 0.0, 0.0) for i in range(9)]  # 2 m straight: nodes at 0, 1 and 2 m
    scans = [lambda stamp_ns, i=i: laser_scan(stamp_ns, [1.0 + i, 2.0]) for i in range(9)]  # ahead, then left
    route = route_from_bag(write_bag(tmp_path / "scanned", poses, scans=scans), "pixel", fov_degrees=90.0,
                           scan_topic="/scan")
    assert len(route) == 3 and [len(points) for points in route.scans] == [2, 2, 2]
    np.testing.assert_allclose([points[0, 0] for points in route.scans], [1.0, 5.0, 9.0], atol=1e-6)  # each its own
    np.testing.assert_allclose(route.scans[0][1], [0.0, 2.0], atol=1e-6)  # the second beam, 90 degrees left
    assert route_from_bag(tmp_path / "scanned", "pixel", fov_degrees=90.0).scans is None  # no topic: no scans
    with pytest.raises(DataError, match=r"no scan topic /lidar; the bag has /image/compressed, /odom, /scan"):
        route_from_bag(tmp_path / "scanned", "pixel", fov_degrees=90.0, scan_topic="/lidar")
    with pytest.raises(DataError, match=r"topic /odom has type nav_msgs/msg/Odometry, expected sensor_msgs/msg/Lase"):
        route_from_bag(tmp_path / "scanned", "pixel", fov_degrees=90.0, scan_topic="/odom")
    broken = scans[:4] + [lambda stamp_ns: laser_scan(stamp_ns, [1.0, 2.0], angle_increment=0.0)] + scans[5:]
    with pytest.raises(DataError, match=r"broken: /scan message 4: angle_increment 0.0 does not step"):
        route_from_bag(write_bag(tmp_path / "broken", poses, scans=broken), "pixel", fov_degrees=90.0,
                       scan_topic="/scan")


def test_frames_pair_with_the_nearest_odometry_and_wait_for_one():
    recording, decoded = RouteRecording(), []
    frame = np.zeros((4, 6, 3), np.uint8)

    def decode(stamp_ns: int, shape=frame.shape):
        return lambda: decoded.append(stamp_ns) or np.zeros(shape, np.uint8)

    assert recording.add_frame(0, decode(0)) is None  # no odometry yet
    recording.add_odometry(100, (0.0, 0.0, 0.0))
    recording.add_odometry(300, (0.3, 0.0, 0.0))
    assert recording.add_frame(250, decode(250)) is True  # nearest: the pose stamped 300
    assert recording.add_frame(400, decode(400)) is False  # 0 m on: the goal, if the drive ends here
    recording.add_odometry(2_000_000_000, (0.3, 0.0, 0.0))
    assert recording.add_frame(1_100_000_000, decode(1_100_000_000)) is None  # 0.9 s from the nearest pose
    assert decoded == [250]  # only nodes are decoded as they come
    with pytest.raises(DataError, match="not finite"):
        recording.add_odometry(2_100_000_000, (np.nan, 0.0, 0.0))
    with pytest.raises(DataError, match="went backwards"):
        recording.add_odometry(1_000, (0.0, 0.0, 0.0))
    recording.add_odometry(2_200_000_000, (5.0, 0.0, 0.0))
    with pytest.raises(RouteError, match=r"node 1: a uint8 \(4, 5, 3\) frame in a route of uint8 \(4, 6, 3\) frames"):
        recording.add_frame(2_200_000_000, decode(2_200_000_000, (4, 5, 3)))
    route = recording.route(60.0, "pixel")
    np.testing.assert_allclose(route.poses[:, 0], [0.3, 0.3])  # the node and the newest frame, the goal
    assert route.stamps_ns.tolist() == [250, 400] and decoded[-1] == 400 and len(recording) == 1
    assert (recording.frames_seen, recording.frames_without_pose) == (5, 2)
    empty = RouteRecording()
    empty.add_frame(0, decode(0))
    with pytest.raises(RouteError, match=r"no frame had an odometry pose within 0.5 s of its stamp \(1 frames, 1 "):
        empty.route(60.0, "pixel")


def test_the_representation_comes_from_the_checkpoint_sidecar(checkpoint, tmp_path):
    assert checkpoint_representation(checkpoint) == "pixel"
    assert checkpoint_representation(None) == checkpoint_representation("")  # the embedded model's
    (tmp_path / "other.json").write_text(json.dumps({"config": {"kind": "representation"}}))
    with pytest.raises(CheckpointError, match="other.json: not a world-model checkpoint"):
        checkpoint_representation(tmp_path / "other")
    with pytest.raises(CheckpointError, match="missing.json: checkpoint file not found"):
        checkpoint_representation(tmp_path / "missing")


def test_each_node_keeps_the_scan_stamped_nearest_its_frame():
    recording = RouteRecording()
    frame = lambda: np.zeros((4, 6, 3), np.uint8)  # noqa: E731
    second = 1_000_000_000
    for step in range(4):
        recording.add_odometry(step * second, (float(step), 0.0, 0.0))
    recording.add_frame(0, frame)  # node 0, before any scan: it has none
    recording.add_scan(int(0.9 * second), np.full((5, 2), 1.0))
    recording.add_scan(int(1.2 * second), np.full((7, 2), 2.0))
    assert recording.add_frame(second, frame) is True  # node 1: the scan 0.1 s before beats the one 0.2 s after
    assert recording.add_frame(3 * second, frame) is True  # node 3 m on: the nearest scan is 1.8 s old, so none
    recording.add_scan(int(3.3 * second), np.full((3, 2), 3.0))
    recording.add_odometry(int(3.4 * second), (3.2, 0.0, 0.0))
    assert recording.add_frame(int(3.4 * second), frame) is False  # the goal-to-be keeps its scan too
    route = recording.route(60.0, "pixel")
    assert [len(points) for points in route.scans] == [0, 5, 0, 3]
    assert route.scans[1][0, 0] == 1.0 and route.scans[3].dtype == np.float32
    assert RouteRecording().scans is None  # a recording without scans makes a route without them

"""ROS bags (rosbag2 sqlite3/mcap, ROS 1 `.bag`) <-> trajectories, through `rosbags` (no ROS install needed).

Reading takes the first present topic of each default list (SCAND and RECON-style names) or
the topics the caller names, and resamples to 4 Hz by "latest image and latest odometry
every 0.25 s". Message time is the header stamp, or the recording time when a stamp is zero.
A `sensor_msgs/CameraInfo` beside the image topic (image_transport's `camera_info`, or the topic named) gives
the trajectory its camera's field of view; writing a trajectory that has one writes a CameraInfo per frame.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Sequence

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin, Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore

from nwm_core.data.camera import camera_info_topic_of, focal_from_fov, fov_from_focal
from nwm_core.data.image_codecs import decode_jpeg, encode_jpeg, raw_image_to_rgb
from nwm_core.data.trajectory import Trajectory, latest_at_ticks, wrap_angle
from nwm_core.errors import DataError

# SCAND / RECON layouts first, then the topics nwm_node subscribes to (what `nwm bag convert` writes)
IMAGE_TOPICS = ("/image_raw/compressed", "/camera/rgb/image_raw/compressed", "/image_raw", "/camera/rgb/image_raw",
                "/image/compressed", "/image")
ODOMETRY_TOPICS = ("/odom", "/jackal_velocity_controller/odom")
COMPRESSED_IMAGE, RAW_IMAGE, ODOMETRY = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image",
                                         "nav_msgs/msg/Odometry")
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
STORAGES = ("mcap", "sqlite3", "ros1")

@contextmanager
def open_bag(path: Path):
    """(reader, typestore) of a rosbag2 folder or ROS 1 `.bag`; a damaged bag is a DataError.

    rosbags allocates whatever size a record header claims, so a corrupted length field
    surfaces as a MemoryError rather than a reader error.
    """
    typestore = get_typestore(Stores.ROS1_NOETIC if Path(path).suffix == ".bag" else Stores.ROS2_JAZZY)
    try:
        with AnyReader([Path(path)], default_typestore=typestore) as reader:
            yield reader, typestore
    except AnyReaderError as error:
        raise DataError(f"{path}: not a readable bag: {error}") from None
    except MemoryError:
        raise DataError(f"{path}: damaged bag: a record claims more bytes than fit in memory") from None


def yaw_from_quaternion(q) -> float:
    return float(np.arctan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z)))


def header_stamp_ns(message, recorded_ns: int) -> int:
    stamp = message.header.stamp
    stamp_ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return stamp_ns or recorded_ns


def pick_topic(available: dict, requested: str | None, defaults: Sequence[str], kind: str, path: Path) -> str:
    candidates = (requested,) if requested else defaults
    for topic in candidates:
        if topic in available:
            return topic
    raise DataError(f"{path}: no {kind} topic {' or '.join(candidates)}; "
                    f"the bag has {', '.join(sorted(available)) or 'no topics'}")


def _increasing(stamps: list[int], topic: str, path: Path) -> np.ndarray:
    stamps = np.asarray(stamps, dtype=np.int64)
    backwards = np.flatnonzero(np.diff(stamps) <= 0)
    if backwards.size:
        index = backwards[0] + 1
        raise DataError(f"{path}: {topic} stamps not increasing at message {index} "
                        f"({stamps[index - 1]} ns then {stamps[index]} ns)")
    return stamps


def camera_fov(infos: list, topic: str, path: Path) -> float | None:
    """The field of view across the width of the camera the CameraInfo messages describe (the same in all)."""
    if not infos:
        return None
    described = set()
    for index, info in enumerate(infos):
        k = np.asarray(info.k if hasattr(info, "k") else info.K, dtype=np.float64)  # ROS 2 / ROS 1 names
        if k.shape != (9,) or not np.isfinite(k).all() or not k[0] > 0 or not info.width > 0:
            raise DataError(f"{path}: {topic} message {index}: K must be 9 finite numbers with a positive focal "
                            f"and the width positive, got K={k.tolist()}, width {info.width}")
        described.add((int(info.width), int(info.height), round(float(k[0]), 6)))
    if len(described) > 1:
        raise DataError(f"{path}: {topic} describes {len(described)} different cameras "
                        f"(width, height, fx): {sorted(described)}")
    width, height, focal = described.pop()
    return width, height, fov_from_focal(focal, width)


def read_bag_trajectory(path: Path, image_topic: str | None = None, odometry_topic: str | None = None,
                        camera_info_topic: str | None = None) -> Trajectory:
    """A rosbag2 directory or ROS 1 `.bag` file as a 4 Hz trajectory; its camera's field of view from the
    `camera_info` beside the image topic (or `camera_info_topic`) when the bag has one."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: bag not found")
    with open_bag(path) as (reader, _):
        topics = {c.topic: c for c in reader.connections}
        image_name = pick_topic(topics, image_topic, IMAGE_TOPICS, "image", path)
        odometry_name = pick_topic(topics, odometry_topic, ODOMETRY_TOPICS, "odometry", path)
        info_name = camera_info_topic or camera_info_topic_of(image_name)
        if camera_info_topic and info_name not in topics:
            raise DataError(f"{path}: no camera info topic {info_name}; the bag has {', '.join(sorted(topics))}")
        checks = [(image_name, (COMPRESSED_IMAGE, RAW_IMAGE)), (odometry_name, (ODOMETRY,))]
        checks += [(info_name, (CAMERA_INFO,))] if info_name in topics else []
        for topic, expected in checks:
            if topics[topic].msgtype not in expected:
                raise DataError(f"{path}: topic {topic} has type {topics[topic].msgtype}, "
                                f"expected {' or '.join(expected)}")
        connections = [c for c in reader.connections if c.topic in (image_name, odometry_name, info_name)]
        images, image_stamps, poses, odometry_stamps, infos = [], [], [], [], []
        for connection, recorded_ns, raw in reader.messages(connections=connections):
            message = reader.deserialize(raw, connection.msgtype)
            if connection.topic == info_name:
                infos.append(message)
            elif connection.topic == image_name:
                images.append((connection.msgtype, message))
                image_stamps.append(header_stamp_ns(message, recorded_ns))
            else:
                pose = message.pose.pose
                poses.append((pose.position.x, pose.position.y, yaw_from_quaternion(pose.orientation)))
                odometry_stamps.append(header_stamp_ns(message, recorded_ns))
    for topic, stamps in ((image_name, image_stamps), (odometry_name, odometry_stamps)):
        if not stamps:
            raise DataError(f"{path}: topic {topic} has no messages")
    ticks, (image_index, odometry_index) = latest_at_ticks(
        [_increasing(image_stamps, image_name, path), _increasing(odometry_stamps, odometry_name, path)]
    )
    frames = []
    for step, index in enumerate(image_index):
        msgtype, message = images[index]
        where = f"{path}:{image_name} (message {index}, step {step})"
        frames.append(decode_jpeg(message.data, where) if msgtype == COMPRESSED_IMAGE
                      else raw_image_to_rgb(message, where))
    frames = np.stack(frames)
    camera = camera_fov(infos, info_name, path)
    fov = None
    if camera is not None:
        width, height, fov = camera
        if (height, width) != frames.shape[1:3]:
            raise DataError(f"{path}: {info_name} describes {width}x{height} images, {image_name} has "
                            f"{frames.shape[2]}x{frames.shape[1]}: K belongs to another image")
    return Trajectory(str(path), np.asarray(poses)[odometry_index], ticks / 1e9, frames, fov)


def camera_info_message(typestore, width: int, height: int, fov_degrees: float, stamp_ns: int, frame_id: str):
    """A sensor_msgs/CameraInfo of a pinhole `fov_degrees` across `width`: square pixels, centred, no distortion."""
    m = typestore.types
    focal = focal_from_fov(fov_degrees, width)
    k = np.array([focal, 0, width / 2, 0, focal, height / 2, 0, 0, 1], dtype=np.float64)
    p = np.array([focal, 0, width / 2, 0, 0, focal, height / 2, 0, 0, 0, 1, 0], dtype=np.float64)
    ros1 = "seq" in m["std_msgs/msg/Header"].__dataclass_fields__
    names = ("D", "K", "R", "P") if ros1 else ("d", "k", "r", "p")
    fields = dict(zip(names, (np.zeros(5), k, np.eye(3).ravel(), p)))
    roi = m["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return m[CAMERA_INFO](header=stamped_header(typestore, stamp_ns, frame_id), height=height, width=width,
                          distortion_model="plumb_bob", **fields, binning_x=0, binning_y=0, roi=roi)


def stamped_header(typestore, stamp_ns: int, frame_id: str):
    """A std_msgs/Header of `typestore` (ROS 1 headers also carry `seq`)."""
    m = typestore.types
    stamp = m["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    ros1 = "seq" in m["std_msgs/msg/Header"].__dataclass_fields__
    return m["std_msgs/msg/Header"](**({"seq": 0} if ros1 else {}), stamp=stamp, frame_id=frame_id)


def odometry_message(typestore, pose: np.ndarray, stamp_ns: int):
    """A nav_msgs/Odometry at planar `pose` (x, y, yaw), standing still."""
    m = typestore.types
    half = pose[2] / 2
    quaternion = m["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=float(np.sin(half)), w=float(np.cos(half)))
    point = m["geometry_msgs/msg/Point"](x=float(pose[0]), y=float(pose[1]), z=0.0)
    covariance = np.zeros(36, dtype=np.float64)
    still = m["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return m[ODOMETRY](
        header=stamped_header(typestore, stamp_ns, "odom"),
        child_frame_id="base_link",
        pose=m["geometry_msgs/msg/PoseWithCovariance"](
            pose=m["geometry_msgs/msg/Pose"](position=point, orientation=quaternion), covariance=covariance),
        twist=m["geometry_msgs/msg/TwistWithCovariance"](
            twist=m["geometry_msgs/msg/Twist"](linear=still, angular=still), covariance=covariance),
    )


def write_bag_trajectory(
    trajectory: Trajectory,
    path: Path,
    storage: str = "mcap",
    image_topic: str = IMAGE_TOPICS[0],
    odometry_topic: str = ODOMETRY_TOPICS[0],
    odometry_per_step: int = 5,
) -> Path:
    """Write a trajectory as a bag: JPEG CompressedImage per step, Odometry `odometry_per_step` times per step, and,
    when the trajectory knows its camera, a CameraInfo per step on the `camera_info` beside the image topic.

    Odometry runs faster than the camera, as on real robots, with the intermediate poses
    interpolated, so the reader's resampling is exercised. `storage` is mcap or sqlite3
    (rosbag2, Jazzy types) or ros1 (a `.bag` file, Noetic types).
    """
    if storage not in STORAGES:
        raise DataError(f"unknown bag storage '{storage}' (use one of {', '.join(STORAGES)})")
    if trajectory.frames is None:
        raise DataError(f"{trajectory.source}: bags need frames")
    path = Path(path)
    if path.exists():
        raise DataError(f"{path}: exists already; bags are never overwritten")
    path.parent.mkdir(parents=True, exist_ok=True)
    ros1 = storage == "ros1"
    typestore = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)
    serialize = typestore.serialize_ros1 if ros1 else typestore.serialize_cdr
    if ros1:
        writer = Ros1Writer(path)
    else:
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Ros2Writer(path, version=9, storage_plugin=plugin)
    stamps_ns = np.round(trajectory.timestamps * 1e9).astype(np.int64)
    with writer:
        image_connection = writer.add_connection(image_topic, COMPRESSED_IMAGE, typestore=typestore)
        odometry_connection = writer.add_connection(odometry_topic, ODOMETRY, typestore=typestore)
        info_connection = (None if trajectory.fov_degrees is None else
                           writer.add_connection(camera_info_topic_of(image_topic), CAMERA_INFO, typestore=typestore))
        height, width = trajectory.frames.shape[1:3]
        for step, stamp_ns in enumerate(stamps_ns):
            current, last = trajectory.poses[step], step + 1 == len(trajectory)
            following = current if last else trajectory.poses[step + 1]
            delta = np.append(following[:2] - current[:2], wrap_angle(following[2] - current[2]))
            gap_ns = 0 if last else int(stamps_ns[step + 1] - stamp_ns)
            for fraction in np.arange(1 if last else odometry_per_step) / odometry_per_step:
                odometry_ns = int(stamp_ns) + round(fraction * gap_ns)
                message = odometry_message(typestore, current + fraction * delta, odometry_ns)
                writer.write(odometry_connection, odometry_ns, serialize(message, ODOMETRY))
            jpeg = np.frombuffer(encode_jpeg(trajectory.frames[step]), dtype=np.uint8)
            image = typestore.types[COMPRESSED_IMAGE](header=stamped_header(typestore, int(stamp_ns), "camera"),
                                                      format="jpeg", data=jpeg)
            writer.write(image_connection, int(stamp_ns), serialize(image, COMPRESSED_IMAGE))
            if info_connection is not None:
                info = camera_info_message(typestore, width, height, trajectory.fov_degrees, int(stamp_ns), "camera")
                writer.write(info_connection, int(stamp_ns), serialize(info, CAMERA_INFO))
    return path

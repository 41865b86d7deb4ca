"""Teaching a route: camera frames and odometry, in the order they arrive, become a `Route` (`folder`).

One `RouteRecording` serves both teachers, `nwm route from-bag` (a bag's messages in recording order) and the
live `nwm_route_recorder` node (its subscriptions), so both pair and thin the same way:

- a frame's pose is the odometry pose stamped nearest to the frame's stamp among those already received, if one
  lies within `max_gap_s` (0.5 s; `serving.OdometryBuffer`, as nwm_node pairs its history); a frame without one
  is skipped and counted. Nearest, not interpolated: a node's pose is one the odometry reported;
- the frames are thinned as they come (`folder.NodeSpacing`, what `select_nodes` does to a whole drive): the
  first, each one `spacing_m` driven or `spacing_deg` turned after the previous node, and the newest (the goal);
- a frame is decoded only when it becomes a node, or when the route is taken while it is the newest;
- where range scans are recorded too (`add_scan`: the live recorder's `scan_topic`, a bag's `--scan-topic`), each
  node keeps the scan stamped nearest its frame within `max_gap_s`, or none ((0, 2): that node cannot be matched
  by scan).
"""

from __future__ import annotations

import json
from collections import deque
from collections.abc import Callable
from pathlib import Path

import numpy as np

from nwm_core.checkpoint import checkpoint_paths
from nwm_core.data.camera import camera_info_topic_of, check_fov_degrees
from nwm_core.data.image_codecs import decode_jpeg, raw_image_to_rgb
from nwm_core.data.rosbag import (
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    IMAGE_TOPICS,
    LASER_SCAN,
    ODOMETRY,
    ODOMETRY_TOPICS,
    RAW_IMAGE,
    camera_fov,
    pick_topic,
    header_stamp_ns,
    yaw_from_quaternion,
    open_bag,
)
from nwm_core.errors import CheckpointError, DataError
from nwm_core.planning.safety import ScanRejected, scan_returns
from nwm_core.route.folder import MAX_NODES, SPACING_DEG, SPACING_M, NodeSpacing, Route, RouteCamera, RouteError
from nwm_core.serving.intake import OdometryBuffer
from nwm_core.trained_model import DEFAULT_CHECKPOINT, KIND

MAX_GAP_S = 0.5  # a frame further than this from every odometry pose has no pose
SCANS_KEPT = 64  # recent scans a frame may pair with: several seconds of a 10-40 Hz lidar
NO_SCAN = np.zeros((0, 2), dtype=np.float32)


class RouteRecording:
    """Frames and odometry poses in arrival order; `route` the nodes kept so far, with the newest frame as goal."""

    def __init__(self, spacing_m: float = SPACING_M, spacing_deg: float = SPACING_DEG, max_gap_s: float = MAX_GAP_S):
        self.spacing = NodeSpacing(spacing_m, spacing_deg)
        self.odometry = OdometryBuffer(max_gap_s=max_gap_s)
        self.frames: list[np.ndarray] = []
        self.poses: list[np.ndarray] = []
        self.stamps_ns: list[int] = []
        self.frames_seen = self.frames_without_pose = 0
        self.along_m = 0.0  # metres from the first node to the last, node to node (`Route.along_m`)
        self.scans: list[np.ndarray] | None = None  # each node's scan, once any scan was added
        self._recent_scans: deque[tuple[int, np.ndarray]] = deque(maxlen=SCANS_KEPT)
        self._newest: tuple[int, np.ndarray, Callable[[], np.ndarray], np.ndarray] | None = None  # the goal-to-be

    def __len__(self) -> int:
        """Nodes kept so far (the newest frame, the goal-to-be, not counted)."""
        return len(self.frames)

    def add_odometry(self, stamp_ns: int, pose: np.ndarray) -> None:
        """A DataError for a non-finite pose or a stamp before the previous one."""
        self.odometry.add(int(stamp_ns), np.asarray(pose, dtype=np.float64))

    def add_scan(self, stamp_ns: int, points: np.ndarray) -> None:
        """A range scan's returns (P, 2) in the robot's frame, stamped `stamp_ns`; the nodes recorded before the
        first scan get none."""
        if self.scans is None:
            self.scans = [NO_SCAN] * len(self.frames)
        self._recent_scans.append((int(stamp_ns), np.asarray(points, dtype=np.float32).reshape(-1, 2)))

    def _scan_at(self, stamp_ns: int) -> np.ndarray:
        if not self._recent_scans:
            return NO_SCAN
        stamp, points = min(self._recent_scans, key=lambda scan: abs(scan[0] - stamp_ns))
        return points if abs(stamp - stamp_ns) <= self.odometry.max_gap_ns else NO_SCAN

    def add_frame(self, stamp_ns: int, decode: Callable[[], np.ndarray]) -> bool | None:
        """Offer the frame stamped `stamp_ns` (`decode()` gives its RGB uint8 (H, W, 3), only if needed): True when
        it became a node, False when it did not, None when no odometry pose lies near its stamp."""
        self.frames_seen += 1
        pose = self.odometry.pose_at(int(stamp_ns))
        if pose is None:
            self.frames_without_pose += 1
            return None
        if not self.spacing.offer(pose):
            self._newest = (int(stamp_ns), pose, decode, self._scan_at(int(stamp_ns)))
            return False
        if len(self.frames) >= MAX_NODES:
            raise RouteError(f"{MAX_NODES} nodes recorded: a route may have no more (a larger spacing_m?)")
        frame = self._checked(decode(), len(self.frames))
        self._newest = None
        if self.poses:
            self.along_m += float(np.linalg.norm(pose[:2] - self.poses[-1][:2]))
        self.frames.append(frame)
        self.poses.append(pose)
        self.stamps_ns.append(int(stamp_ns))
        if self.scans is not None:
            self.scans.append(self._scan_at(int(stamp_ns)))
        return True

    def _checked(self, frame: np.ndarray, index: int) -> np.ndarray:
        frame = np.asarray(frame)
        first = self.frames[0].shape if self.frames else frame.shape
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3 or frame.shape != first:
            raise RouteError(f"node {index}: a {frame.dtype} {frame.shape} frame in a route of uint8 {first} frames")
        return frame

    @property
    def image_size(self) -> tuple[int, int] | None:
        """(width, height) of the nodes' frames, None before the first."""
        return None if not self.frames else (self.frames[0].shape[1], self.frames[0].shape[0])

    def route(self, fov_degrees: float, representation: str, frame_id: str = "odom", source: str = "") -> Route:
        """The route recorded so far: the nodes and, when it is not one, the newest frame as the last node. The
        recording goes on unchanged (a live recorder may save more than once)."""
        where = source or "the recording"
        if not self.frames:
            raise RouteError(f"{where}: no frame had an odometry pose within {self.odometry.max_gap_ns / 1e9:g} s "
                             f"of its stamp ({self.frames_seen} frames, {self.frames_without_pose} without a pose)")
        frames, poses, stamps = list(self.frames), list(self.poses), list(self.stamps_ns)
        scans = None if self.scans is None else list(self.scans)
        if self._newest is not None:
            stamp_ns, pose, decode, scan = self._newest
            frames.append(self._checked(decode(), len(frames)))
            poses.append(pose)
            stamps.append(stamp_ns)
            if scans is not None:
                scans.append(scan)
        height, width = frames[0].shape[:2]
        camera = RouteCamera(int(width), int(height), check_fov_degrees(fov_degrees, f"{where}: field of view"))
        return Route(np.stack(frames), np.stack(poses), np.array(stamps, dtype=np.int64), camera, representation,
                     self.spacing.spacing_m, self.spacing.spacing_deg, frame_id=frame_id, scans=scans, source=where)


def checkpoint_representation(checkpoint: str | Path | None = None) -> str:
    """The representation a world-model checkpoint reads (`TrainedModel.representation_name`), from its JSON
    sidecar alone: a route records the name and never needs the weights. None or "" = the embedded model."""
    path = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
    _, config_path = checkpoint_paths(path)
    try:
        config = json.loads(config_path.read_text()).get("config", {})
    except FileNotFoundError:
        raise CheckpointError(f"{config_path}: checkpoint file not found "
                              "(a checkpoint is <name>.safetensors + <name>.json)") from None
    except (OSError, ValueError, AttributeError) as error:
        raise CheckpointError(f"{config_path}: not a checkpoint sidecar ({error})") from None
    if not isinstance(config, dict) or config.get("kind") != KIND or not isinstance(config.get("representation"), str):
        raise CheckpointError(f"{config_path}: not a world-model checkpoint with a representation")
    return config["representation"]


def route_from_bag(path: Path, representation: str, image_topic: str | None = None,
                   odometry_topic: str | None = None, camera_info_topic: str | None = None,
                   fov_degrees: float | None = None, spacing_m: float = SPACING_M,
                   spacing_deg: float = SPACING_DEG, scan_topic: str | None = None) -> Route:
    """The route a bag's drive teaches: its camera frames (CompressedImage or Image) and odometry through a
    `RouteRecording`, the field of view from its CameraInfo (the `camera_info` beside the image topic, or
    `camera_info_topic`) or else `fov_degrees`; with `scan_topic`, each node keeps the `sensor_msgs/LaserScan`
    stamped nearest its frame (taken as mounted at the robot's base, as nwm_node takes it). Topics default as
    `nwm bag convert` reads them."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: bag not found")
    recording = RouteRecording(spacing_m, spacing_deg)
    infos, frame_id = [], "odom"
    with open_bag(path) as (reader, _):
        topics = {c.topic: c.msgtype for c in reader.connections}
        image_name = pick_topic(topics, image_topic, IMAGE_TOPICS, "image", path)
        odometry_name = pick_topic(topics, odometry_topic, ODOMETRY_TOPICS, "odometry", path)
        info_name = camera_info_topic or camera_info_topic_of(image_name)
        if camera_info_topic and info_name not in topics:
            raise DataError(f"{path}: no camera info topic {info_name}; the bag has {', '.join(sorted(topics))}")
        if scan_topic and scan_topic not in topics:
            raise DataError(f"{path}: no scan topic {scan_topic}; the bag has {', '.join(sorted(topics))}")
        wanted = {image_name: (COMPRESSED_IMAGE, RAW_IMAGE), odometry_name: (ODOMETRY,), info_name: (CAMERA_INFO,)}
        if scan_topic:
            wanted[scan_topic] = (LASER_SCAN,)
        for topic, types in wanted.items():
            if topics.get(topic, types[0]) not in types:
                raise DataError(f"{path}: topic {topic} has type {topics[topic]}, expected {' or '.join(types)}")
        counts = dict.fromkeys(wanted, 0)
        for connection, recorded_ns, raw in reader.messages(
                connections=[c for c in reader.connections if c.topic in wanted]):
            topic, msgtype = connection.topic, connection.msgtype
            index, counts[topic] = counts[topic], counts[topic] + 1
            message = reader.deserialize(raw, msgtype)
            if topic == info_name:
                infos.append(message)
                continue
            stamp_ns = header_stamp_ns(message, recorded_ns)
            where = f"{path}: {topic} message {index}"
            if topic == scan_topic:
                try:
                    recording.add_scan(stamp_ns, scan_returns(message))
                except ScanRejected as error:
                    raise DataError(f"{where}: {error}") from None
            elif topic == odometry_name:
                pose = message.pose.pose
                try:
                    recording.add_odometry(stamp_ns, (pose.position.x, pose.position.y,
                                                      yaw_from_quaternion(pose.orientation)))
                except DataError as error:
                    raise DataError(f"{where}: {error}") from None
                frame_id = message.header.frame_id or frame_id
            else:
                recording.add_frame(stamp_ns, lambda m=message, t=msgtype, w=where: (
                    decode_jpeg(m.data, w) if t == COMPRESSED_IMAGE else raw_image_to_rgb(m, w)))
    for topic in (image_name, odometry_name, *([scan_topic] if scan_topic else [])):
        if not counts[topic]:
            raise DataError(f"{path}: topic {topic} has no messages")
    camera = camera_fov(infos, info_name, path)
    if camera is not None and fov_degrees is not None:
        raise DataError(f"{path}: has a CameraInfo on {info_name} ({camera[2]:.2f} deg across its width); "
                        "--fov-degrees is for bags without one")
    if camera is None and fov_degrees is None:
        raise DataError(f"{path}: no CameraInfo on {info_name}: give the camera's field of view with --fov-degrees "
                        "(or name the camera info topic)")
    size = recording.image_size
    if camera is not None and size is not None and camera[:2] != size:
        raise DataError(f"{path}: {info_name} describes {camera[0]}x{camera[1]} images, {image_name} has "
                        f"{size[0]}x{size[1]}: K belongs to another image")
    fov = camera[2] if camera is not None else check_fov_degrees(fov_degrees, "--fov-degrees")
    return recording.route(fov, representation, frame_id, str(path))

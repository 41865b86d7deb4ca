"""ROS messages <-> numpy, validated before anything large is allocated.

Every function raises `RequestError` / `DataError` with a message a client can act on; the
node turns those into `success=false` replies or logged warnings, never a crash.
"""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from nwm_core.data.image_codecs import decode_jpeg, raw_image_to_rgb
from nwm_core.data.trajectory import STEP_SECONDS
from nwm_core.errors import DataError, RequestError
from nwm_msgs.msg import ActionSequence, PlanarAction


def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def image_to_rgb(message: Image, max_bytes: int, what: str = "image") -> np.ndarray:
    """RGB uint8 (H, W, 3) from a raw Image; sizes are checked from the header before decoding."""
    if message.height == 0 or message.width == 0:
        raise DataError(f"{what}: empty image ({message.width}x{message.height})")
    declared = int(message.step) * int(message.height)
    if declared > max_bytes or len(message.data) > max_bytes:
        raise DataError(f"{what}: {max(declared, len(message.data))} bytes exceeds max_image_bytes={max_bytes}")
    if len(message.data) != declared:
        raise DataError(f"{what}: data has {len(message.data)} bytes but step*height = {declared}")
    return raw_image_to_rgb(message, what)


def compressed_to_rgb(message: CompressedImage, max_bytes: int, what: str = "compressed image") -> np.ndarray:
    """RGB uint8 (H, W, 3) from a jpeg/png CompressedImage."""
    if len(message.data) > max_bytes:
        raise DataError(f"{what}: {len(message.data)} bytes exceeds max_image_bytes={max_bytes}")
    if not message.data:
        raise DataError(f"{what}: empty data")
    fmt = message.format.lower()
    if fmt and "jpeg" not in fmt and "jpg" not in fmt and "png" not in fmt:
        raise DataError(f"{what}: unsupported format '{message.format}' (jpeg or png)")
    rgb = decode_jpeg(bytes(message.data), what)
    if rgb.size > max_bytes:
        raise DataError(f"{what}: decodes to {rgb.size} bytes, over max_image_bytes={max_bytes}")
    return rgb


def rgb_to_image(rgb: np.ndarray, stamp: Time, frame_id: str) -> Image:
    height, width, _ = rgb.shape
    image = Image(height=height, width=width, encoding="rgb8", is_bigendian=0, step=width * 3)
    image.header.stamp = stamp
    image.header.frame_id = frame_id
    image.data = np.ascontiguousarray(rgb, dtype=np.uint8).tobytes()
    return image


def predicted_camera_info(image: Image, fov_degrees: float) -> CameraInfo:
    """A pinhole CameraInfo for a predicted frame: its own size, square pixels, `fov_degrees` across its width,
    no distortion; header (stamp and frame id) as the image's."""
    focal = (image.width / 2) / math.tan(math.radians(fov_degrees) / 2)
    cx, cy = image.width / 2, image.height / 2
    return CameraInfo(header=image.header, width=image.width, height=image.height, distortion_model="plumb_bob",
                      d=[0.0] * 5, k=[focal, 0.0, cx, 0.0, focal, cy, 0.0, 0.0, 1.0],
                      r=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                      p=[focal, 0.0, cx, 0.0, 0.0, focal, cy, 0.0, 0.0, 0.0, 1.0, 0.0])


def planar_pose(pose, what: str = "odometry pose") -> np.ndarray:
    """(x, y, yaw) of a geometry_msgs/Pose; a non-finite pose is rejected."""
    p, q = pose.position, pose.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    planar = np.array([p.x, p.y, yaw], dtype=np.float64)
    if not np.isfinite(planar).all() or not all(map(math.isfinite, (q.x, q.y, q.z, q.w))):
        raise DataError(f"{what} is not finite: position ({p.x}, {p.y}), orientation ({q.x}, {q.y}, {q.z}, {q.w})")
    return planar


def odometry_pose(message) -> np.ndarray:
    """(x, y, yaw) of a nav_msgs/Odometry; a non-finite pose is rejected."""
    return planar_pose(message.pose.pose)


def path_poses(path: Path, what: str = "path") -> np.ndarray:
    """(K, 3) planar poses of a nav_msgs/Path; a non-finite pose is rejected."""
    return np.array([planar_pose(p.pose, f"{what} pose {i}") for i, p in enumerate(path.poses)]).reshape(-1, 3)


def path_stamps_s(path: Path) -> np.ndarray:
    """(K,) stamps of a nav_msgs/Path's poses in seconds after the first one's (exact to the ns, unlike epoch s)."""
    stamps_ns = np.array([stamp_to_ns(p.header.stamp) for p in path.poses], dtype=np.int64)
    return (stamps_ns - stamps_ns[:1]) / 1e9


def planar_odometry(pose: np.ndarray, twist: np.ndarray, stamp: Time, frame_id: str = "odom",
                    child_frame_id: str = "base_link") -> Odometry:
    """nav_msgs/Odometry of a planar pose (x, y, yaw) and twist (speed, yaw rate) in the child frame."""
    message = Odometry()
    message.header.stamp, message.header.frame_id, message.child_frame_id = stamp, frame_id, child_frame_id
    message.pose.pose.position.x, message.pose.pose.position.y = float(pose[0]), float(pose[1])
    message.pose.pose.orientation.z, message.pose.pose.orientation.w = math.sin(pose[2] / 2), math.cos(pose[2] / 2)
    message.twist.twist.linear.x, message.twist.twist.angular.z = float(twist[0]), float(twist[1])
    return message


def candidates_to_array(candidates: list[ActionSequence], max_candidates: int, max_steps: int) -> np.ndarray:
    """(N, S, 3) float32 actions; counts are checked before the array is allocated."""
    if not candidates:
        raise RequestError("no candidates: send at least one ActionSequence")
    if len(candidates) > max_candidates:
        raise RequestError(f"{len(candidates)} candidates exceeds max_candidates={max_candidates}")
    steps = {len(c.steps) for c in candidates}
    if len(steps) != 1:
        raise RequestError(f"candidates must all have the same number of steps, got {sorted(steps)}")
    (num_steps,) = steps
    if not 1 <= num_steps <= max_steps:
        raise RequestError(f"each candidate needs 1..{max_steps} steps, got {num_steps}")
    for index, candidate in enumerate(candidates):
        if candidate.step_dt not in (0.0, STEP_SECONDS):
            raise RequestError(f"candidate {index}: step_dt {candidate.step_dt} s; "
                               f"the model steps at {STEP_SECONDS} s (0 = default)")
    actions = np.array([[(s.dx, s.dy, s.dtheta) for s in c.steps] for c in candidates], dtype=np.float32)
    bad = np.argwhere(~np.isfinite(actions))
    if bad.size:
        raise RequestError(f"candidate {bad[0][0]} step {bad[0][1]}: action is not finite")
    return actions


def array_to_action_sequence(actions: np.ndarray) -> ActionSequence:
    return ActionSequence(
        steps=[PlanarAction(dx=float(a[0]), dy=float(a[1]), dtheta=float(a[2])) for a in actions], step_dt=STEP_SECONDS
    )


def poses_to_path(poses: np.ndarray, stamp: Time, frame_id: str, step_ns: int = int(STEP_SECONDS * 1e9)) -> Path:
    """nav_msgs/Path of (K, 3) planar poses, stamped one step apart from `stamp`."""
    path = Path()
    path.header.stamp, path.header.frame_id = stamp, frame_id
    start = stamp_to_ns(stamp)
    for index, (x, y, yaw) in enumerate(poses):
        pose = PoseStamped()
        pose.header.stamp, pose.header.frame_id = ns_to_stamp(start + (index + 1) * step_ns), frame_id
        pose.pose.position.x, pose.pose.position.y = float(x), float(y)
        pose.pose.orientation.z, pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        path.poses.append(pose)
    return path

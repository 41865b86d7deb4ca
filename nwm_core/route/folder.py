"""A taught route on disk: numbered frames every `spacing_m` (or on a turn of `spacing_deg`), their poses, the camera.

    route/
      manifest.json   {"format": "nwm-route", "version": 2, "representation": "ae", "camera": {...},
                       "spacing_m": 1.0, "spacing_deg": 30.0, "frame_id": "odom", "scans": "scans.npz" | null,
                       "nodes": [{"image": "000.png", "pose": [x, y, yaw], "stamp_ns": ...}, ...]}
      000.png 001.png ...
      scans.npz       (optional) each node's range scan as points (P, 2) in the robot's frame, "000", "001", ...

Version 1 folders (no scans) still load. A node's scan is what lets the follower stop at the final node by scan
matching (`route.scan_match`) rather than by the view, which barely sees a sideways metre.

A route is what `nwm route record` (a live camera and odometry) and `nwm route from-bag` save, and what
nwm_node's `~/follow_route` and `nwm nav-eval --task route` repeat. The frames are lossless PNG: they are
the goal images of every re-plan, and a JPEG's blocks would be one more difference between the taught and
the repeated view. Loading checks everything a follower relies on and refuses the folder with the reason
(`RouteError`): an incomplete folder, another representation or camera size, frames that do not decode.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from nwm_core.data.image_codecs import decode_jpeg
from nwm_core.data.trajectory import wrap_angle
from nwm_core.errors import DataError

FORMAT, VERSION = "nwm-route", 2
READS = (1, 2)  # versions this nwm loads; 1 has no scans
SCANS = "scans.npz"
SPACING_M, SPACING_DEG = 1.0, 30.0  # a node every metre driven or every 30 degrees turned (`select_nodes`)
MAX_NODES = 2000  # a 2 km route at the default spacing; more is a mistake, not a route


class RouteError(DataError):
    """A route folder or inline route that cannot be followed as it is, with the reason."""


@dataclass(frozen=True)
class RouteCamera:
    """The taught camera: image size and horizontal field of view (degrees) of the full frame."""

    width: int
    height: int
    fov_degrees: float

    def to_dict(self) -> dict:
        return {"width": self.width, "height": self.height, "fov_degrees": self.fov_degrees}


@dataclass
class Route:
    """Nodes in driving order: `frames` (N, H, W, 3) uint8, `poses` (N, 3) odometry (x, y, yaw), `stamps_ns` (N,)."""

    frames: np.ndarray
    poses: np.ndarray
    stamps_ns: np.ndarray
    camera: RouteCamera
    representation: str
    spacing_m: float = SPACING_M
    spacing_deg: float = SPACING_DEG
    frame_id: str = "odom"
    scans: list[np.ndarray] | None = field(default=None, compare=False)  # per node (P, 2) scan points, or None
    source: str = field(default="", compare=False)  # where it was loaded from, for messages

    def __post_init__(self):
        check_nodes(self.frames, self.poses, self.stamps_ns, self.camera, self.source or "route")
        if self.scans is not None:
            self.scans = check_scans(self.scans, len(self.frames), self.source or "route")

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def along_m(self) -> np.ndarray:
        """(N,) metres along the nodes' positions from the first node to each."""
        return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.poses[:, :2], axis=0), axis=1))])

    @property
    def length_m(self) -> float:
        return float(self.along_m[-1])

    def save(self, folder: Path) -> Path:
        """Write the route to `folder` (created; an existing route there is replaced whole, manifest last)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        manifest = folder / "manifest.json"
        manifest.unlink(missing_ok=True)  # a half-written folder never looks complete
        for old in folder.glob("[0-9]*.png"):
            old.unlink()
        (folder / SCANS).unlink(missing_ok=True)
        if self.scans is not None:
            np.savez(folder / SCANS, **{f"{i:03d}": points for i, points in enumerate(self.scans)})
        nodes = []
        for index, (frame, pose, stamp) in enumerate(zip(self.frames, self.poses, self.stamps_ns)):
            name = f"{index:03d}.png"
            if not cv2.imwrite(str(folder / name), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)):
                raise RouteError(f"{folder / name}: could not write the frame")
            nodes.append({"image": name, "pose": [float(v) for v in pose], "stamp_ns": int(stamp)})
        manifest.write_text(json.dumps({
            "format": FORMAT, "version": VERSION, "representation": self.representation,
            "camera": self.camera.to_dict(), "spacing_m": self.spacing_m, "spacing_deg": self.spacing_deg,
            "frame_id": self.frame_id, "scans": None if self.scans is None else SCANS, "nodes": nodes},
            indent=1) + "\n")
        return folder


def check_nodes(frames: np.ndarray, poses: np.ndarray, stamps_ns: np.ndarray, camera: RouteCamera,
                where: str) -> None:
    """RouteError unless the nodes are a followable route of `camera`'s frames."""
    if len(frames) == 0:
        raise RouteError(f"{where}: the route has no nodes")
    if len(frames) > MAX_NODES:
        raise RouteError(f"{where}: {len(frames)} nodes, more than the {MAX_NODES} a route may have")
    expected = (camera.height, camera.width, 3)
    if frames.dtype != np.uint8 or frames.ndim != 4 or tuple(frames.shape[1:]) != expected:
        raise RouteError(f"{where}: frames must be uint8 {expected} like the route's camera, "
                         f"got {frames.dtype} {tuple(frames.shape[1:])}")
    if poses.shape != (len(frames), 3) or not np.isfinite(poses).all():
        raise RouteError(f"{where}: poses must be {len(frames)} finite (x, y, yaw), got shape {poses.shape}")
    if stamps_ns.shape != (len(frames),):
        raise RouteError(f"{where}: {len(stamps_ns)} stamps for {len(frames)} nodes")


def check_scans(scans, nodes: int, where: str) -> list[np.ndarray]:
    """The nodes' scans as float32 (P, 2) points, or RouteError: one per node, finite (P may be 0: no returns)."""
    if len(scans) != nodes:
        raise RouteError(f"{where}: {len(scans)} scans for {nodes} nodes")
    checked = []
    for index, points in enumerate(scans):
        points = np.asarray(points)
        if points.ndim != 2 or points.shape[1] != 2 or not np.isfinite(points).all():
            raise RouteError(f"{where}: node {index}'s scan must be finite (x, y) points (P, 2), "
                             f"got shape {points.shape}")
        checked.append(points.astype(np.float32))
    return checked


class NodeSpacing:
    """Which frames of a drive become nodes, one frame at a time: the first, then each one `spacing_m` driven or
    `spacing_deg` turned (summed frame to frame) after the previous node. A recorder also keeps the last frame
    (the route's goal), which only the end of the drive can tell."""

    def __init__(self, spacing_m: float = SPACING_M, spacing_deg: float = SPACING_DEG):
        if not (spacing_m > 0 and spacing_deg > 0):
            raise RouteError(f"spacing must be positive, got {spacing_m} m and {spacing_deg} degrees")
        self.spacing_m, self.spacing_deg = float(spacing_m), float(spacing_deg)
        self._previous: np.ndarray | None = None
        self._driven = self._turned = 0.0  # metres and radians since the previous node

    def offer(self, pose: np.ndarray) -> bool:
        """Whether the frame at `pose` (x, y, yaw) is a node."""
        pose = np.asarray(pose, dtype=np.float64)
        previous, self._previous = self._previous, pose
        if previous is None:
            return True
        self._driven += float(np.linalg.norm(pose[:2] - previous[:2]))
        self._turned += abs(float(wrap_angle(pose[2] - previous[2])))
        if self._driven >= self.spacing_m or math.degrees(self._turned) >= self.spacing_deg:
            self._driven = self._turned = 0.0
            return True
        return False


def select_nodes(poses: np.ndarray, spacing_m: float = SPACING_M, spacing_deg: float = SPACING_DEG) -> np.ndarray:
    """Indices of the recorded frames kept as nodes: the first, each one `spacing_m` driven or `spacing_deg`
    turned after the previous node, and the last (the route's goal)."""
    spacing = NodeSpacing(spacing_m, spacing_deg)
    poses = np.asarray(poses, dtype=np.float64)
    if len(poses) == 0:
        raise RouteError("no frames were recorded: a route needs at least one")
    keep = [i for i, pose in enumerate(poses) if spacing.offer(pose)]
    if keep[-1] != len(poses) - 1:
        keep.append(len(poses) - 1)
    return np.array(keep)


def load_route(folder: Path | str, representation: str | None = None,
               image_size: tuple[int, int] | None = None) -> Route:
    """The route saved in `folder`, checked whole; `representation` and `image_size` (width, height), when given,
    are what the follower needs it to match. Every problem raises RouteError naming the folder and the reason."""
    folder = Path(folder)
    manifest_file = folder / "manifest.json"
    if not folder.is_dir():
        raise RouteError(f"{folder}: no such route folder")
    if not manifest_file.is_file():
        raise RouteError(f"{folder}: no manifest.json (an incomplete or unfinished route)")
    try:
        manifest = json.loads(manifest_file.read_text())
        if manifest.get("format") != FORMAT:
            raise RouteError(f"{manifest_file}: not an nwm route (format {manifest.get('format')!r})")
        if manifest.get("version") not in READS:
            raise RouteError(f"{manifest_file}: route version {manifest.get('version')!r}, this nwm reads "
                             f"{' and '.join(map(str, READS))}")
        camera = RouteCamera(int(manifest["camera"]["width"]), int(manifest["camera"]["height"]),
                             float(manifest["camera"]["fov_degrees"]))
        nodes = manifest["nodes"]
        poses = np.array([node["pose"] for node in nodes], dtype=np.float64).reshape(len(nodes), -1 if nodes else 3)
        stamps = np.array([int(node["stamp_ns"]) for node in nodes], dtype=np.int64)
        names = [str(node["image"]) for node in nodes]
        route_representation = str(manifest["representation"])
        spacing = float(manifest["spacing_m"]), float(manifest["spacing_deg"])
        frame_id = str(manifest.get("frame_id", "odom"))
        scans_name = manifest.get("scans")
        if scans_name not in (None, SCANS):
            raise RouteError(f"{manifest_file}: scans must be {SCANS!r} or null, got {scans_name!r}")
    except RouteError:
        raise
    except (ValueError, KeyError, TypeError) as error:
        raise RouteError(f"{manifest_file}: malformed manifest ({type(error).__name__}: {error})") from None
    if representation is not None and route_representation != representation:
        raise RouteError(f"{folder}: taught with representation '{route_representation}', the model reads "
                         f"'{representation}': teach the route again with this model")
    if image_size is not None and (camera.width, camera.height) != tuple(image_size):
        raise RouteError(f"{folder}: taught with {camera.width}x{camera.height} frames, the camera now sends "
                         f"{image_size[0]}x{image_size[1]}")
    if not nodes:
        raise RouteError(f"{folder}: the route has no nodes")
    frames = []
    for name in names:
        path = folder / name
        if Path(name).name != name or not path.is_file():
            raise RouteError(f"{folder}: node frame {name} is missing")
        try:
            frame = decode_jpeg(path.read_bytes(), str(path))
        except DataError as error:
            raise RouteError(f"{folder}: node frame {name} does not decode ({error})") from None
        if frame.shape != (camera.height, camera.width, 3):
            raise RouteError(f"{path}: a {frame.shape[1]}x{frame.shape[0]} frame in a route of "
                             f"{camera.width}x{camera.height} frames")
        frames.append(frame)
    scans = None if scans_name is None else _load_scans(folder / scans_name, len(nodes))
    return Route(np.stack(frames), poses, stamps, camera, route_representation, *spacing, frame_id=frame_id,
                 scans=scans, source=str(folder))


def _load_scans(path: Path, nodes: int) -> list[np.ndarray]:
    """The node scans in `path` (numpy arrays only: no pickles), one per node, in node order."""
    if not path.is_file():
        raise RouteError(f"{path.parent}: the manifest names {path.name}, which is missing")
    try:
        with np.load(path, allow_pickle=False) as archive:
            return [archive[f"{i:03d}"] for i in range(nodes)]
    except KeyError as error:
        raise RouteError(f"{path}: no scan for node {error}") from None
    except (OSError, ValueError) as error:
        raise RouteError(f"{path}: the scans do not load ({error})") from None

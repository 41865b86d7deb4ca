"""The one trajectory type every reader returns and every consumer takes.

A trajectory is a 4 Hz sequence of poses (x, y, yaw in metres/radians, odometry frame),
timestamps (seconds) and, when the source has a camera, RGB frames. Readers of sources at
other rates resample with `latest_at_ticks`, so nothing downstream deals with rates.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Iterable, Protocol, TypeVar

import numpy as np

from nwm_core.errors import DataError

STEP_SECONDS = 0.25  # the project's single time step (4 Hz)


@dataclass(frozen=True)
class Trajectory:
    """Poses (T, 3), timestamps (T,) and optional uint8 frames (T, H, W, 3) of one robot run.

    `source` names the file or folder it came from, so every later error can point at it.
    `fov_degrees`: the camera's horizontal field of view across the frames' full width, when known
    (None: unknown, and a model warps by its configured camera). Construction validates the data,
    naming the first bad step.
    """

    source: str
    poses: np.ndarray
    timestamps: np.ndarray
    frames: np.ndarray | None = None
    fov_degrees: float | None = None

    def __post_init__(self) -> None:
        poses = np.asarray(self.poses, dtype=np.float64)
        stamps = np.asarray(self.timestamps, dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != 3:
            raise DataError(f"{self.source}: poses must have shape (T, 3), got {poses.shape}")
        if stamps.shape != (len(poses),):
            raise DataError(f"{self.source}: {len(stamps)} timestamps for {len(poses)} poses")
        bad = np.flatnonzero(~np.isfinite(poses).all(axis=1))
        if bad.size:
            raise DataError(f"{self.source}: pose at step {bad[0]} is not finite: {poses[bad[0]].tolist()}")
        backwards = np.flatnonzero(np.diff(stamps) <= 0)
        if backwards.size:
            step = backwards[0] + 1
            raise DataError(
                f"{self.source}: timestamps not increasing at step {step} "
                f"({stamps[step - 1]:.3f} s then {stamps[step]:.3f} s)"
            )
        if self.frames is not None:
            frames = self.frames
            if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[3] != 3:
                raise DataError(f"{self.source}: frames must be uint8 (T, H, W, 3), got {frames.dtype} {frames.shape}")
            if len(frames) != len(poses):
                raise DataError(f"{self.source}: {len(frames)} frames for {len(poses)} poses")
        if self.fov_degrees is not None:
            fov = float(self.fov_degrees)
            if not np.isfinite(fov) or not 0 < fov < 180:
                raise DataError(f"{self.source}: field of view {self.fov_degrees!r} must be finite degrees in (0, 180)")
            object.__setattr__(self, "fov_degrees", fov)
        object.__setattr__(self, "poses", poses)
        object.__setattr__(self, "timestamps", stamps)

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def name(self) -> str:
        """The last path component of the source, e.g. the GNM trajectory folder name."""
        return self.source.rstrip("/").rsplit("/", 1)[-1]


def steady_timestamps(count: int) -> np.ndarray:
    """Timestamps of a source that is already sampled at 4 Hz (GNM folders, RECON files)."""
    return np.arange(count, dtype=np.float64) * STEP_SECONDS


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles mapped to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def relative_pose(origin: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Pose `target` expressed in the frame of pose `origin`: the action (dx, dy, dtheta).

    Both are (..., 3) arrays of (x, y, yaw); they broadcast. dx points along the origin's
    heading, dy to its left, dtheta is wrapped to [-pi, pi).
    """
    origin = np.asarray(origin, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    delta = target[..., :2] - origin[..., :2]
    cos, sin = np.cos(origin[..., 2]), np.sin(origin[..., 2])
    dx = cos * delta[..., 0] + sin * delta[..., 1]
    dy = -sin * delta[..., 0] + cos * delta[..., 1]
    return np.stack([dx, dy, wrap_angle(target[..., 2] - origin[..., 2])], axis=-1)


def compose_pose(origin: np.ndarray, action: np.ndarray) -> np.ndarray:
    """Inverse of `relative_pose`: the world pose reached by `action` taken from `origin`."""
    origin = np.asarray(origin, dtype=np.float64)
    action = np.asarray(action, dtype=np.float64)
    cos, sin = np.cos(origin[..., 2]), np.sin(origin[..., 2])
    x = origin[..., 0] + cos * action[..., 0] - sin * action[..., 1]
    y = origin[..., 1] + sin * action[..., 0] + cos * action[..., 1]
    return np.stack([x, y, wrap_angle(origin[..., 2] + action[..., 2])], axis=-1)


def arc_action(speed: np.ndarray, yaw_rate: np.ndarray, seconds: np.ndarray) -> np.ndarray:
    """(..., 3) action of a unicycle driving at constant `speed` (m/s) and `yaw_rate` (rad/s) for `seconds`.

    The exact arc: dtheta = w t, dx = v sin(w t) / w, dy = v (1 - cos(w t)) / w (a straight line as w -> 0).
    """
    speed, yaw_rate, seconds = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64)
                                                     for a in (speed, yaw_rate, seconds)))
    turn = yaw_rate * seconds
    small = np.abs(turn) < 1e-9
    safe = np.where(small, 1.0, turn)
    along = np.where(small, 1.0 - turn**2 / 6, np.sin(safe) / safe)  # sin(wt) / (wt)
    across = np.where(small, turn / 2, (1 - np.cos(safe)) / safe)  # (1 - cos(wt)) / (wt)
    distance = speed * seconds
    return np.stack([distance * along, distance * across, turn], axis=-1)


MIRROR = np.array([1.0, -1.0, -1.0])  # (dx, dy, dtheta) -> its mirror image


def mirror_action(action: np.ndarray) -> np.ndarray:
    """The action in the left-right mirrored world (frames flipped): dy and dtheta negated."""
    return np.asarray(action) * MIRROR


def latest_at_ticks(
    stamps_ns: Iterable[np.ndarray], step_ns: int = int(STEP_SECONDS * 1e9), jitter_ns: int = 1_000_000
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Resample several message streams to a common 4 Hz clock.

    Ticks start when every stream has produced a message and end at the earliest last
    message; at each tick each stream contributes its latest message. A message up to
    `jitter_ns` after a tick still counts for it, so a stream stamped at exactly 4 Hz
    (up to rounding) is not shifted by one step. Returns the tick times (ns) and, per
    stream, the index of the message taken at each tick. Each stream must be sorted.
    """
    streams = [np.asarray(s, dtype=np.int64) for s in stamps_ns]
    start = max(int(s[0]) for s in streams)
    end = min(int(s[-1]) for s in streams)
    ticks = np.arange(start, end + jitter_ns + 1, step_ns, dtype=np.int64)
    return ticks, [np.searchsorted(s, ticks + jitter_ns, side="right") - 1 for s in streams]


class _NamedSequence(Protocol):
    name: str

    def __len__(self) -> int: ...


_Steps = TypeVar("_Steps", bound=_NamedSequence)


def keep_long_enough(trajectories: Iterable[_Steps], min_steps: int, purpose: str) -> list[_Steps]:
    """Trajectories with at least `min_steps` steps; the rest skipped with one counted warning."""
    trajectories = list(trajectories)
    kept = [t for t in trajectories if len(t) >= min_steps]
    skipped = len(trajectories) - len(kept)
    if skipped:
        names = ", ".join(t.name for t in trajectories if len(t) < min_steps)
        warnings.warn(
            f"skipped {skipped} of {len(trajectories)} trajectories shorter than {min_steps} steps "
            f"({purpose}): {names}",
            stacklevel=2,
        )
    return kept

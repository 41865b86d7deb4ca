"""Turning a camera stream and an odometry stream into 4 Hz history frames with poses.

Cameras run at 15-60 Hz and odometry at 20-100 Hz; the model was trained on 4 Hz frames,
each with the robot pose at that instant. `FrameSampler` keeps the first frame at or after
each 0.25 s tick (a little jitter tolerated) and `OdometryBuffer` gives the pose recorded
closest to a frame's stamp. Both are plain state machines, so they are tested without ROS.
"""

from __future__ import annotations

import bisect
from collections import deque
from dataclasses import dataclass

import numpy as np

from nwm_core.data.trajectory import STEP_SECONDS
from nwm_core.errors import DataError


@dataclass
class FrameSampler:
    """Keeps one frame per period of stream time; rejects time going backwards."""

    rate_hz: float = 1 / STEP_SECONDS
    jitter: float = 0.1  # fraction of a period a frame may come early and still count
    _next_due_ns: int | None = None
    _last_ns: int | None = None

    def offer(self, stamp_ns: int) -> bool:
        """True when the frame stamped `stamp_ns` should enter the history.

        Ticks advance by exactly one period from the previous tick, not from the kept frame,
        so early frames inside the jitter window do not drift the average rate above 4 Hz.
        """
        if self._last_ns is not None and stamp_ns < self._last_ns:
            raise DataError(f"image stamp went backwards: {stamp_ns} ns after {self._last_ns} ns")
        self._last_ns = stamp_ns
        period_ns = int(1e9 / self.rate_hz)
        if self._next_due_ns is not None and stamp_ns < self._next_due_ns - int(self.jitter * period_ns):
            return False
        on_schedule = self._next_due_ns is not None and stamp_ns < self._next_due_ns + period_ns
        self._next_due_ns = (self._next_due_ns if on_schedule else stamp_ns) + period_ns
        return True

    @property
    def last_stamp_ns(self) -> int | None:
        """Stamp of the newest frame offered (kept or not), None before the first."""
        return self._last_ns


class StreamCopies:
    """Copies of one camera's frames on several streams (a driver publishing raw and compressed, each copy with the
    frame's stamp, in either order and often late).

    A frame is a copy when its stamp is that of a frame recently taken from another stream, and its own stream
    has not gone back: the copy that arrives after the next frame of the other stream is not time going backwards.
    A frame that goes back on its own stream, or to a stamp no other stream had, is no copy: `FrameSampler`
    rejects it."""

    def __init__(self, recent: int = 64):
        self._recent = recent
        self._taken: dict[str, deque[int]] = {}  # stream -> the stamps of its last frames, oldest first

    def is_copy(self, stream: str, stamp_ns: int) -> bool:
        own = self._taken.get(stream)
        if own and stamp_ns < own[-1]:
            return False
        return any(stamp_ns in stamps for name, stamps in self._taken.items() if name != stream)

    def taken(self, stream: str, stamp_ns: int) -> None:
        """A frame stamped `stamp_ns` came from `stream`: offered to the sampler, or skipped as a copy."""
        self._taken.setdefault(stream, deque(maxlen=self._recent)).append(stamp_ns)


class OdometryBuffer:
    """The last few seconds of poses, queried by time."""

    def __init__(self, horizon_s: float = 5.0, max_gap_s: float = 0.5):
        self.horizon_ns = int(horizon_s * 1e9)
        self.max_gap_ns = int(max_gap_s * 1e9)
        self._stamps: deque[int] = deque()
        self._poses: deque[np.ndarray] = deque()

    def add(self, stamp_ns: int, pose: np.ndarray) -> None:
        if self._stamps and stamp_ns < self._stamps[-1]:
            raise DataError(f"odometry stamp went backwards: {stamp_ns} ns after {self._stamps[-1]} ns")
        if not np.isfinite(pose).all():
            raise DataError(f"odometry pose is not finite: {pose.tolist()}")
        self._stamps.append(stamp_ns)
        self._poses.append(np.asarray(pose, dtype=np.float64))
        while self._stamps[0] < stamp_ns - self.horizon_ns:
            self._stamps.popleft()
            self._poses.popleft()

    def pose_at(self, stamp_ns: int) -> np.ndarray | None:
        """The pose recorded nearest to `stamp_ns`, or None if none lies within `max_gap_s`."""
        if not self._stamps:
            return None
        index = bisect.bisect_left(self._stamps, stamp_ns)
        nearby = [i for i in (index - 1, index) if 0 <= i < len(self._stamps)]
        best = min(nearby, key=lambda i: abs(self._stamps[i] - stamp_ns))
        return self._poses[best].copy() if abs(self._stamps[best] - stamp_ns) <= self.max_gap_ns else None

    @property
    def last_stamp_ns(self) -> int | None:
        """Stamp of the newest pose, None while empty."""
        return self._stamps[-1] if self._stamps else None

    def __len__(self) -> int:
        return len(self._stamps)

"""Candidate paths (any pose spacing, timed by stamps or a speed) as the model's 0.25 s action steps.

A planner's path (Nav2's `nav_msgs/Path`) is a polyline spaced by the costmap, not by time, and its
poses often carry no stamps; the world model takes one relative action per 0.25 s. `resample_path`
times a path and samples it at the model's step times; `path_step_actions` turns resampled paths into
one batch of per-step actions from the robot's pose.
"""

from __future__ import annotations

import math

import numpy as np

from nwm_core.data.trajectory import STEP_SECONDS, wrap_angle
from nwm_core.errors import RequestError
from nwm_core.sim.follower import path_actions


def path_seconds(poses: np.ndarray, stamps_s: np.ndarray, speed: float, what: str = "path") -> np.ndarray:
    """Time (s) of each of the (K, 3) poses from the first: their stamps when these differ, else the arc length at
    `speed` m/s. Equal stamps mean "untimed" (a planner leaves them unset), not "all at once"."""
    if not (math.isfinite(speed) and speed >= 0):
        raise RequestError(f"speed must be a finite number of m/s >= 0 (0 = time paths by their stamps), got {speed}")
    if len(poses) < 2:
        raise RequestError(f"{what} has {len(poses)} pose(s); a path needs at least 2")
    stamps_s = np.asarray(stamps_s, dtype=np.float64)
    if stamps_s.max() > stamps_s.min():
        back = np.flatnonzero(np.diff(stamps_s) <= 0)
        if back.size:
            index = back[0] + 1
            raise RequestError(f"{what}: pose {index} is stamped {stamps_s[index]:.3f} s, not after pose {index - 1} "
                               f"({stamps_s[index - 1]:.3f} s); stamps must increase, or all be equal to time the "
                               "path at `speed`")
        return stamps_s - stamps_s[0]
    if speed == 0:
        raise RequestError(f"{what}: its poses carry no stamps (all equal) and speed is 0; set speed (m/s) or stamp "
                           "the poses")
    distance = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poses[:, :2], axis=0).T))])
    if distance[-1] == 0:
        raise RequestError(f"{what} has length 0 m, so a speed cannot time it; stamp its poses")
    return distance / speed


def resample_path(poses: np.ndarray, stamps_s: np.ndarray, speed: float, max_steps: int | None = None,
                  step_s: float = STEP_SECONDS, what: str = "path") -> np.ndarray:
    """(S, 3) poses of a path at step_s, 2 step_s, ... and, last, at its end (a shorter final step), in its frame.

    The robot is taken to be at the first pose at time 0; S = ceil(duration / step_s), checked against `max_steps`
    before anything is allocated. Positions and the unwrapped yaw are interpolated linearly in time.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    bad = np.flatnonzero(~np.isfinite(poses).all(axis=1))
    if bad.size:
        raise RequestError(f"{what}: pose {bad[0]} is not finite: {poses[bad[0]].tolist()}")
    seconds = path_seconds(poses, stamps_s, speed, what)
    duration = seconds[-1]
    steps = max(1, math.ceil(duration / step_s - 1e-6))  # the tolerance keeps a 2.000000001 s path at 8 steps
    if max_steps is not None and steps > max_steps:
        raise RequestError(f"{what} lasts {duration:.2f} s, {steps} steps of {step_s} s, over max_steps={max_steps} "
                           f"({max_steps * step_s:g} s): send its first {max_steps * step_s:g} s or raise max_steps")
    keep = np.append(np.diff(seconds) > 0, True)  # of poses at one time (a turn in place), the last heading counts
    seconds, poses = seconds[keep], poses[keep]
    times = np.minimum(np.arange(1, steps + 1) * step_s, duration)
    yaw = np.interp(times, seconds, np.unwrap(poses[:, 2]))
    return np.stack([np.interp(times, seconds, poses[:, 0]), np.interp(times, seconds, poses[:, 1]),
                     wrap_angle(yaw)], axis=-1)


def path_step_actions(origins: np.ndarray, paths: list[np.ndarray]) -> np.ndarray:
    """(N, S, 3) per-step actions driving from each origin (N, 3) through its path's resampled poses (S_i, 3).

    A path shorter than the longest waits at its end (zero steps after it), so every candidate shares one horizon
    and paths of different lengths are compared at the same time.
    """
    if not paths:
        raise RequestError("no paths: send at least one")
    actions = np.zeros((len(paths), max(len(p) for p in paths), 3))
    for row, (origin, poses) in enumerate(zip(origins, paths)):
        actions[row, : len(poses)] = path_actions(origin, poses)
    return actions

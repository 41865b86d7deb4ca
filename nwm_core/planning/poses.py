"""Planar paths from per-step actions.

An action step is the next pose in the frame of the current one (see
`nwm_core.data.trajectory.relative_pose`), so a path is their SE(2) composition, not their sum.
"""

from __future__ import annotations

import numpy as np

from nwm_core.data.trajectory import compose_pose, wrap_angle

TURN_M = 0.5  # metres a radian of heading still to turn counts as (`sim.goal_field`'s metres to go use the same)


def compose_steps(actions: np.ndarray) -> np.ndarray:
    """Poses (..., T, 3) reached after each of the steps (..., T, 3), starting at the origin.

    The start pose itself is not included: row k is the pose after step k.
    """
    actions = np.asarray(actions, dtype=np.float64)
    pose = np.zeros(actions.shape[:-2] + (3,))  # (..., 3)
    poses = []
    for k in range(actions.shape[-2]):
        pose = compose_pose(pose, actions[..., k, :])
        poses.append(pose)
    return np.stack(poses, axis=-2)


def metres_to_pose(actions: np.ndarray, goal: np.ndarray, turn_m: float = TURN_M) -> np.ndarray:
    """(N,) how far each candidate's endpoint is from `goal` (x, y, yaw) in the start frame: the straight-line
    metres plus `turn_m` per radian of heading still to turn. Candidates are actions (N, T, 3)."""
    end = compose_steps(actions)[:, -1]
    goal = np.asarray(goal, dtype=np.float64)
    return np.hypot(*(end[:, :2] - goal[:2]).T) + turn_m * np.abs(wrap_angle(end[:, 2] - goal[2]))

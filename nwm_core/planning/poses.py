"""Planar paths from per-step actions.

An action step is the next pose in the frame of the current one (see
`nwm_core.data.trajectory.relative_pose`), so a path is their SE(2) composition, not their sum.
"""

from __future__ import annotations

import numpy as np

from nwm_core.data.trajectory import compose_pose, wrap_angle

TURN_M = 0.5  # metres a radian of heading still to turn counts as, at the goal (`sim.goal_field` uses the same)
ALIGN_M = 0.5  # the heading counts in full at the goal and not at all this far from it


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


def metres_to_pose(actions: np.ndarray, goal: np.ndarray, turn_m: float = TURN_M, align_m: float = ALIGN_M
                   ) -> np.ndarray:
    """(N,) how far each candidate's endpoint is from `goal` (x, y, yaw) in the start frame: the straight-line
    metres d plus `turn_m` per radian of heading still to turn, weighed by 1 - d / `align_m` (0 beyond it).
    Candidates are actions (N, T, 3).

    Go to the position, then to the heading: a goal 0.8 m to the side of a robot that cannot move sideways costs
    0.8 m standing still and 0.8 m + turn_m x 90 degrees turned to face it, if the heading counted everywhere, so
    no 2 s candidate would lower the cost and the robot would never go."""
    end = compose_steps(actions)[:, -1]
    goal = np.asarray(goal, dtype=np.float64)
    metres = np.hypot(*(end[:, :2] - goal[:2]).T)
    return metres + turn_m * np.abs(wrap_angle(end[:, 2] - goal[2])) * np.clip(1.0 - metres / align_m, 0.0, 1.0)

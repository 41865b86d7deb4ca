"""Planar paths from per-step actions.

An action step is the next pose in the frame of the current one (see
`nwm_core.data.trajectory.relative_pose`), so a path is their SE(2) composition, not their sum.
"""

from __future__ import annotations

import numpy as np

from nwm_core.data.trajectory import compose_pose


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

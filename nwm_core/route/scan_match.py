"""Where the robot stands relative to a taught node, from two planar scans: point-to-point ICP.

A route node recorded with a range scan can say what its camera frame cannot: how far, metrically, the robot is
from the node's pose. The pooled view score that localises along a route barely sees a sideways offset (a view
0.75 m beside the final node scores like one 0.25 m from it, `docs/results.md#teach-and-repeat-issue-38`), so
stopping "at the final node" by the view alone misses it; lidar teach-and-repeat systems register the live
scan against the taught one instead, which is what `match_scans` does.

Points are (P, 2) in each scan's own frame (x forward, y left: `planning.safety.scan_points`). The result is
the robot's pose (x, y, yaw) in the node's frame: the rigid transform that carries the live scan onto the taught
one. Each iteration pairs every live point with its nearest taught point (brute force: a few hundred points
each), drops pairs farther apart than the pairing radius, which shrinks from `max_pair_m` to `min_pair_m`, and
solves the best rigid fit in closed form (Kabsch / Umeyama). `fitness` is the share of live points that end
within `inlier_m` of a taught one: a match that converged onto the wrong walls leaves most points unpaired.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nwm_core.data.trajectory import compose_pose, relative_pose
from nwm_core.errors import RequestError


@dataclass(frozen=True)
class ScanMatch:
    pose: np.ndarray  # (3,) the live scan's frame (the robot) in the taught scan's frame (the node): x, y, yaw
    fitness: float  # share of live points within inlier_m of a taught point after the fit
    rms_m: float  # root mean square distance of those inlier pairs

    @property
    def node_pose(self) -> np.ndarray:
        """(3,) the node's pose in the robot's frame: where a planner docking at the node heads."""
        return relative_pose(self.pose, np.zeros(3))

    @property
    def metres(self) -> float:
        return float(np.hypot(*self.pose[:2]))

    @property
    def degrees(self) -> float:
        return float(np.degrees(abs(self.pose[2])))


def rigid_fit(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation R (2, 2) and translation t (2,) minimising sum |R source_i + t - target_i|^2 over paired rows."""
    cs, ct = source.mean(0), target.mean(0)
    u, _, vt = np.linalg.svd((source - cs).T @ (target - ct))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rotation = vt.T @ np.diag([1.0, d]) @ u.T
    return rotation, ct - rotation @ cs


def match_scans(live: np.ndarray, taught: np.ndarray, initial: np.ndarray | None = None, iterations: int = 40,
                max_pair_m: float = 1.0, min_pair_m: float = 0.2, inlier_m: float = 0.1) -> ScanMatch:
    """ICP of `live` (P, 2) onto `taught` (Q, 2) from `initial` (x, y, yaw; default: the node's own pose)."""
    live, taught = np.asarray(live, dtype=np.float64), np.asarray(taught, dtype=np.float64)
    for name, points in (("live", live), ("taught", taught)):
        if points.ndim != 2 or points.shape[1] != 2 or not np.isfinite(points).all():
            raise RequestError(f"{name} scan points must be finite (P, 2), got {points.shape}")
    if len(live) < 3 or len(taught) < 3:
        return ScanMatch(np.zeros(3) if initial is None else np.asarray(initial, float), 0.0, float("inf"))
    pose = np.zeros(3) if initial is None else np.asarray(initial, dtype=np.float64).copy()
    radii = np.geomspace(max_pair_m, min_pair_m, iterations)
    for radius in radii:
        moved = transform(live, pose)
        nearest, distance = _nearest(moved, taught)
        keep = distance < radius
        if keep.sum() < 3:
            break
        rotation, translation = rigid_fit(moved[keep], taught[nearest[keep]])
        step = np.array([*translation, np.arctan2(rotation[1, 0], rotation[0, 0])])
        pose = compose_pose(step, pose)  # the step, found in the taught frame, after the pose so far
    _, distance = _nearest(transform(live, pose), taught)
    inliers = distance < inlier_m
    rms = float(np.sqrt(np.mean(distance[inliers] ** 2))) if inliers.any() else float("inf")
    return ScanMatch(pose, float(inliers.mean()), rms)


def transform(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(P, 2) points of a frame at `pose` (x, y, yaw) expressed in the frame `pose` is given in."""
    return compose_pose(pose, np.pad(points, ((0, 0), (0, 1))))[:, :2]


def _nearest(points: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each point's nearest reference point and its distance: |p|^2 - 2 p.q + |q|^2 as one matrix product (a
    tracker matches a scan per camera frame, 4 Hz)."""
    squared = (points ** 2).sum(1)[:, None] - 2.0 * points @ reference.T + (reference ** 2).sum(1)[None, :]
    index = squared.argmin(1)
    return index, np.sqrt(np.maximum(squared[np.arange(len(points)), index], 0.0))

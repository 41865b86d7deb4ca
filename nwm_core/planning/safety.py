"""Never drive into what a range sensor sees: the candidates whose swept footprint stays clear of a scan.

A planar scan (`sensor_msgs/LaserScan`: ranges at `angle_min + i * angle_increment`, valid within
[range_min, range_max]) becomes points in the robot's frame at the plan's start (`scan_points`).
A candidate is the per-step actions CEM scores; the follower drives each step as one exact arc
(`sim.follower.plan_twists`), so the footprint is swept along those arcs, `substeps` poses per step
(`swept_positions`). A candidate is unsafe when some swept position comes within `clearance`
(robot radius + safety margin) of a scan point *and* nearer than the robot is now: a robot that
already stands too close may still back or turn away, and standing still is always safe.
"""

from __future__ import annotations

import numpy as np
import torch

from nwm_core.errors import RequestError

SUBSTEPS = 4  # swept poses per 0.25 s step: 6 cm apart at 1 m/s, well under any margin


def scan_points(ranges: np.ndarray, angle_min: float, angle_increment: float, range_min: float,
                range_max: float) -> np.ndarray:
    """(P, 2) returns in the scan's frame (x forward, y left, REP-103); invalid readings dropped.

    Non-finite ranges and those outside [range_min, range_max] are "no return" (REP-117), not obstacles.
    """
    ranges = np.asarray(ranges, dtype=np.float64).reshape(-1)
    for name, value in (("angle_min", angle_min), ("angle_increment", angle_increment),
                        ("range_min", range_min), ("range_max", range_max)):
        if not np.isfinite(value):
            raise RequestError(f"scan {name} must be finite, got {value}")
    if not 0 <= range_min < range_max:
        raise RequestError(f"scan range limits must satisfy 0 <= range_min < range_max, got {range_min}, {range_max}")
    if len(ranges) > 1 and angle_increment == 0:
        raise RequestError("scan angle_increment is 0 with more than one range")
    angles = angle_min + angle_increment * np.arange(len(ranges))
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(ranges) & (ranges >= range_min) & (ranges <= range_max)
    r, a = ranges[valid], angles[valid]
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)


def swept_positions(actions: torch.Tensor, substeps: int = SUBSTEPS) -> torch.Tensor:
    """(N, T * substeps, 2) positions along each candidate's arcs, start frame; actions (N, T, 3).

    Each step (dx, dy, dtheta) is driven as the arc of `plan_twists`: length chord * h / sin h with
    h = |dtheta| / 2, so the step's end is reached exactly when dy lies on the arc.
    """
    actions = actions.double()
    n, steps, _ = actions.shape
    chord, turn = torch.hypot(actions[..., 0], actions[..., 1]), actions[..., 2]  # (N, T)
    half = turn.abs() / 2
    length = torch.sign(actions[..., 0]) * chord * torch.where(half < 1e-9, torch.ones_like(half),
                                                               half / torch.sin(half.clamp_min(1e-9)))
    fraction = torch.arange(1, substeps + 1, dtype=actions.dtype, device=actions.device) / substeps  # (S,)
    s, phi = length[..., None] * fraction, turn[..., None] * fraction  # (N, T, S)
    small = phi.abs() < 1e-9
    safe_phi = torch.where(small, torch.ones_like(phi), phi)
    local_x = torch.where(small, s, s * torch.sin(phi) / safe_phi)
    local_y = torch.where(small, torch.zeros_like(s), s * (1 - torch.cos(phi)) / safe_phi)
    # the start pose of every step: the composition of the steps before it
    x = torch.zeros(n, dtype=actions.dtype, device=actions.device)
    y, yaw = torch.zeros_like(x), torch.zeros_like(x)
    out = []
    for k in range(steps):
        cos, sin = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
        out.append(torch.stack([x[:, None] + cos * local_x[:, k] - sin * local_y[:, k],
                                y[:, None] + sin * local_x[:, k] + cos * local_y[:, k]], dim=-1))
        x, y, yaw = out[-1][:, -1, 0], out[-1][:, -1, 1], yaw + turn[:, k]
    return torch.cat(out, dim=1)


def safe_candidates(actions: torch.Tensor, points: np.ndarray | torch.Tensor, clearance: float,
                    substeps: int = SUBSTEPS) -> torch.Tensor:
    """(N,) bool: True where candidate (T, 3) never sweeps within `clearance` m of a point nearer than now.

    points (P, 2) in the start frame (`scan_points`); no points: every candidate is safe.
    """
    if not (np.isfinite(clearance) and clearance >= 0):
        raise RequestError(f"clearance must be finite and non-negative, got {clearance}")
    points = torch.as_tensor(np.asarray(points), dtype=torch.float64, device=actions.device).reshape(-1, 2)
    if len(points) == 0:
        return torch.ones(len(actions), dtype=torch.bool, device=actions.device)
    now = points.norm(dim=-1).min()  # the robot's own clearance at the start
    nearest = torch.cdist(swept_positions(actions, substeps), points[None]).amin(dim=(1, 2))  # (N,)
    return (nearest >= clearance) | (nearest >= now)

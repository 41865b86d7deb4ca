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

from nwm_core.data.trajectory import arc_action, compose_pose
from nwm_core.errors import NwmError, RequestError
from nwm_core.planning.poses import compose_steps
from nwm_core.sim.follower import plan_twists

SUBSTEPS = 4  # swept poses per 0.25 s step: 6 cm apart at 1 m/s, well under any margin
MAX_BEAMS = 4096  # the obstacle check measures every swept pose against every return: bound its cost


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


class ScanRejected(NwmError):
    """A malformed scan; `reason` is the short key it is counted under."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


def scan_returns(message) -> np.ndarray:
    """(P, 2) returns of a checked `sensor_msgs/LaserScan` (an rclpy message or a bag's, deserialised by rosbags) in
    its own frame; a malformed scan raises ScanRejected."""
    count = len(message.ranges)
    if count == 0:
        raise ScanRejected("empty", "scan has no ranges")
    if count > MAX_BEAMS:
        raise ScanRejected("ranges_length", f"scan has {count} ranges, more than {MAX_BEAMS}")
    fields = {name: float(getattr(message, name))
              for name in ("angle_min", "angle_max", "angle_increment", "range_min", "range_max")}
    bad = [f"{name}={value}" for name, value in fields.items() if not np.isfinite(value)]
    if bad:
        raise ScanRejected("non_finite_limits", f"scan limits are not finite: {', '.join(bad)}")
    if not 0 <= fields["range_min"] < fields["range_max"]:
        raise ScanRejected("range_limits", f"scan range limits must satisfy 0 <= range_min < range_max, got "
                                           f"{fields['range_min']}, {fields['range_max']}")
    span, increment = fields["angle_max"] - fields["angle_min"], fields["angle_increment"]
    if count > 1 and (increment == 0 or span * increment < 0 or abs(span) > 2 * np.pi + abs(increment)):
        raise ScanRejected("angle_increment", f"angle_increment {increment} does not step from angle_min "
                                              f"{fields['angle_min']} to angle_max {fields['angle_max']} "
                                              "(at most one full turn)")
    if count > 1 and abs(count - 1 - span / increment) > 1.01:  # angle_max: the last beam's, or one step past it
        raise ScanRejected("ranges_length", f"scan has {count} ranges but angle_min..angle_max at angle_increment "
                                            f"makes {span / increment + 1:.0f}")
    if len(message.intensities) not in (0, count):
        raise ScanRejected("intensities_length", f"scan has {len(message.intensities)} intensities for {count} "
                                                 "ranges (empty or one per range)")
    return scan_points(np.asarray(message.ranges, dtype=np.float64), fields["angle_min"], increment,
                       fields["range_min"], fields["range_max"])


def swept_positions(actions: torch.Tensor, substeps: int = SUBSTEPS) -> torch.Tensor:
    """(N, T * substeps, 2) positions along each candidate's arcs, start frame; actions (N, T, 3).

    Each step is driven as its `plan_twists` arc for one time unit (speed = arc length, yaw rate = turn), so
    the sub-poses are `arc_action` fractions of it composed onto the end of the arcs before.
    """
    n = len(actions)
    speed, turn = np.moveaxis(plan_twists(actions.double().cpu().numpy(), step_s=1.0), -1, 0)  # (N, T) each
    ends = compose_steps(arc_action(speed, turn, 1.0))  # (N, T, 3): where each driven arc ends
    starts = np.concatenate([np.zeros((n, 1, 3)), ends[:, :-1]], axis=1)
    fraction = np.arange(1, substeps + 1) / substeps  # (S,)
    sub = arc_action(speed[..., None], turn[..., None], fraction)  # (N, T, S, 3)
    swept = compose_pose(starts[:, :, None], sub)[..., :2].reshape(n, -1, 2)
    return torch.from_numpy(swept).to(actions.device)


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

"""A planar range scan from the camera's own ray caster: what nwm_sim publishes as `scan` and nav-eval reads.

The beams sweep counter-clockwise from `angle_min` (REP-103: x forward, y left, so 0 is straight ahead)
in `beams` equal increments over [angle_min, angle_max); a beam that hits no wall within `range_max`
reads +inf, as REP-117 asks of "no return", and hits nearer than `range_min` read -inf.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nwm_core.data.synth.render import cast_rays
from nwm_core.data.synth.world import World


@dataclass(frozen=True)
class ScanConfig:
    beams: int = 360
    angle_min: float = -np.pi
    angle_max: float = np.pi
    range_min: float = 0.05
    range_max: float = 8.0

    @property
    def angle_increment(self) -> float:
        return (self.angle_max - self.angle_min) / self.beams

    @property
    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(self.beams)


def simulated_scan(world: World, pose: np.ndarray, config: ScanConfig = ScanConfig()) -> np.ndarray:
    """(beams,) ranges in metres from the robot at `pose` (x, y, yaw); +inf beyond range_max, -inf below range_min."""
    pose = np.asarray(pose, dtype=np.float64)
    distance, _, _ = cast_rays(world, pose[None, :2], (pose[2] + config.angles)[None])
    ranges = distance[0]
    ranges = np.where(ranges > config.range_max, np.inf, ranges)
    return np.where(ranges < config.range_min, -np.inf, ranges)

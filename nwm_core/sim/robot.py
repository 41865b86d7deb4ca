"""A unicycle robot in a synthetic world: exact arc integration, collisions, and its camera.

The simulator node and `nwm nav-eval` both drive this one class, so a run through ROS and
an in-process evaluation move the robot by the same rules. A command (speed, yaw rate) held
for `seconds` moves the robot along the exact arc (`arc_action`), so odometry integrates
cmd_vel without discretisation error; a move whose arc comes within the robot's radius of a
wall is refused as a whole and the robot stops there (a collision).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nwm_core.data.synth.paths import arc_is_free, is_free
from nwm_core.data.synth.render import Camera, Renderer
from nwm_core.data.synth.world import World
from nwm_core.data.trajectory import arc_action, compose_pose
from nwm_core.errors import RequestError

ROBOT_RADIUS = 0.3  # metres; the same clearance counterfactual arcs keep (`arc_is_free`)


@dataclass(frozen=True)
class Limits:
    """Speed limits a command is clipped to; the defaults cover the datasets' robots (about 1 m/s)."""

    max_speed: float = 1.0  # m/s, forwards and backwards
    max_yaw_rate: float = 1.5  # rad/s


class SimRobot:
    """Pose (x, y, yaw), twist (speed, yaw rate), time, distance driven and collisions of one robot."""

    def __init__(self, world: World, pose: np.ndarray, limits: Limits = Limits(), radius: float = ROBOT_RADIUS,
                 camera: Camera = Camera()):
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (3,) or not np.isfinite(pose).all():
            raise RequestError(f"start pose must be finite (x, y, yaw), got {pose.tolist()}")
        if not is_free(world, pose[:2], radius):
            raise RequestError(f"start position ({pose[0]:.2f}, {pose[1]:.2f}) is not free: outside the arena, "
                               f"inside a box or within {radius} m of a wall")
        self.world, self.limits, self.radius = world, limits, radius
        self.renderer = Renderer(world, camera)
        self.pose = pose.copy()
        self.twist = np.zeros(2)
        self.time_s = 0.0
        self.distance_m = 0.0
        self.collisions = 0  # blocked episodes: pressing against a wall for many steps counts once
        self.blocked = False

    def step(self, speed: float, yaw_rate: float, seconds: float) -> bool:
        """Hold the clipped command for `seconds`; False (and the robot stopped) when the arc is blocked."""
        speed = float(np.clip(speed, -self.limits.max_speed, self.limits.max_speed))
        yaw_rate = float(np.clip(yaw_rate, -self.limits.max_yaw_rate, self.limits.max_yaw_rate))
        self.time_s += seconds
        if speed != 0.0 and not arc_is_free(self.world, self.pose, speed, yaw_rate, seconds, checks=2,
                                            clearance=self.radius):
            self.collisions += not self.blocked
            self.blocked = True
            self.twist[:] = 0.0
            return False
        self.blocked = False
        self.pose = compose_pose(self.pose, arc_action(speed, yaw_rate, seconds))
        self.twist[:] = speed, yaw_rate
        self.distance_m += abs(speed) * seconds
        return True

    def render(self) -> np.ndarray:
        """The camera frame (H, W, 3) uint8 at the current pose."""
        return self.renderer.render(self.pose)[0]

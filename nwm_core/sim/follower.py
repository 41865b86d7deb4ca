"""Turning plans into velocity commands: the plan follower and the oracle's steering.

`PlanFollower` is the logic behind the ROS follower node and `nwm nav-eval` alike: it
executes the first steps of the latest plan as unicycle twists, each for one 0.25 s step,
timed from when the plan arrived, and stops when they run out (a late plan never makes the
robot drive on blind); `planning.arrival.ViewArrival` says when to stop. `OracleSteering` knows
the goal pose and the shortest path: it is the upper bound the planner is compared against, run
through the same loop.
"""

from __future__ import annotations

import numpy as np

from nwm_core.data.trajectory import STEP_SECONDS, relative_pose, wrap_angle
from nwm_core.sim.robot import Limits


def plan_twists(actions: np.ndarray, step_s: float = STEP_SECONDS) -> np.ndarray:
    """(..., S, 2) (speed, yaw rate) whose exact arcs best realise the per-step actions (..., S, 3).

    The yaw rate gives the step's dtheta exactly; the speed gives the arc through the step's
    chord (a unicycle cannot slide sideways, so a dy off the arc is not realisable).
    """
    actions = np.asarray(actions, dtype=np.float64)
    chord, turn = np.hypot(actions[..., 0], actions[..., 1]), actions[..., 2]
    half = np.abs(turn) / 2
    arc = chord * np.where(half < 1e-9, 1.0, half / np.sin(np.maximum(half, 1e-9)))
    return np.stack([np.sign(actions[..., 0]) * arc / step_s, turn / step_s], axis=-1)


def path_actions(pose: np.ndarray, path_poses: np.ndarray) -> np.ndarray:
    """Per-step actions (K, 3) that drive from `pose` through the (K, 3) path poses in turn."""
    poses = np.concatenate([np.asarray(pose, dtype=np.float64)[None], np.asarray(path_poses, dtype=np.float64)])
    return relative_pose(poses[:-1], poses[1:])


class PlanFollower:
    """Executes the first `execute_steps` steps of the latest plan; stopped before the first plan."""

    def __init__(self, execute_steps: int = 4, step_s: float = STEP_SECONDS):
        if execute_steps < 1:
            raise ValueError(f"execute_steps must be at least 1, got {execute_steps}")
        self.execute_steps, self.step_s = execute_steps, step_s
        self._twists = np.zeros((0, 2))
        self._started_s = 0.0

    def accept(self, actions: np.ndarray, now_s: float) -> None:
        """Follow a new plan (S, 3) of per-step actions from `now_s` on, replacing the previous one."""
        self._twists, self._started_s = plan_twists(actions, self.step_s)[: self.execute_steps], now_s

    def stop(self) -> None:
        self._twists = np.zeros((0, 2))

    def command(self, now_s: float) -> tuple[float, float]:
        """(speed, yaw rate) at `now_s`: the current plan step, or standing still once the steps are used up."""
        step = int(np.floor((now_s - self._started_s) / self.step_s + 1e-9))
        if 0 <= step < len(self._twists):
            return float(self._twists[step, 0]), float(self._twists[step, 1])
        return 0.0, 0.0


class OracleSteering:
    """Drives along the shortest path to the goal position, then turns in place to the goal yaw.

    Pure pursuit on the waypoints: aim at the next waypoint farther than `lookahead`, slow
    down for large heading errors and near the goal; `arrived` once within the tolerances.
    """

    def __init__(self, waypoints: np.ndarray, goal: np.ndarray, limits: Limits = Limits(), lookahead: float = 0.4,
                 position_m: float = 0.2, yaw_deg: float = 10.0):
        self.waypoints, self.goal, self.limits = np.asarray(waypoints, dtype=np.float64), np.asarray(goal), limits
        self.lookahead, self.position_m, self.yaw = lookahead, position_m, np.radians(yaw_deg)
        self._next = 1

    def command(self, pose: np.ndarray) -> tuple[float, float, bool]:
        """(speed, yaw rate, arrived) for the robot at `pose`."""
        to_goal = float(np.linalg.norm(self.goal[:2] - pose[:2]))
        limit = self.limits.max_yaw_rate
        def turn(gain, error):
            return float(np.clip(gain * error, -limit, limit))
        if to_goal < self.position_m:
            error = float(wrap_angle(self.goal[2] - pose[2]))
            return 0.0, turn(2.0, error), abs(error) < self.yaw
        last = len(self.waypoints) - 1
        while self._next < last and np.linalg.norm(self.waypoints[self._next] - pose[:2]) < self.lookahead:
            self._next += 1
        target = self.waypoints[self._next] - pose[:2]
        error = float(wrap_angle(np.arctan2(target[1], target[0]) - pose[2]))
        speed = self.limits.max_speed * max(np.cos(error), 0.0) ** 2 * min(1.0, to_goal)
        return speed, turn(2.5, error), False

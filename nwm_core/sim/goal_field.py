"""How far a pose still is from a goal pose, by the world's free space: the learned goal distance's target.

`GoalField` runs Dijkstra once from the goal over the free grid of `sim.tasks` (the planner that
gives nav-eval its shortest paths), so any pose of the world reads its path length to the goal in
constant time; `metres_to_go` adds what the turns still cost, so that two views at one position
facing the way on and facing away are not equally far:

    metres_to_go = path_m + YAW_METRES * (a |heading error to the first leg| + (1 - a) |yaw error to the goal|),
    a = min(1, path_m / 1 m)

Far from the goal the heading along the path matters; at the goal only its yaw does (nav-eval's
success needs both: within 0.5 m and 30 degrees).
"""

from __future__ import annotations

import numpy as np

from nwm_core.data.synth.world import World
from nwm_core.data.trajectory import wrap_angle
from nwm_core.sim.tasks import PATH_CLEARANCE, FreeGrid, segment_is_free

YAW_METRES = 0.5  # a radian of turning costs as much as half a metre of driving (1 m/s against 2 rad/s)
LEG_CELLS = 40  # how far along the descent the first leg is looked for (8 m)


class GoalField:
    """Path lengths to `goal` (x, y, yaw) from every free cell of `world`."""

    def __init__(self, world: World, goal: np.ndarray, clearance: float = PATH_CLEARANCE):
        self.world, self.goal, self.clearance = world, np.asarray(goal, dtype=np.float64), clearance
        self.grid = FreeGrid.of(world, clearance)
        self.target = self.grid.cell(self.goal[:2])
        self.grid.free[self.target] = True  # the goal itself was checked free by its caller
        self.distance, self.toward = self.grid.dijkstra(self.target)  # toward[c]: the next cell on c's way

    def _nearest_cell(self, position: np.ndarray) -> tuple[int, int] | None:
        """The reachable cell of the 3 x 3 block around `position` that makes the shortest way, if any."""
        i, j = self.grid.cell(position)
        best, best_m = None, np.inf
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                c = (i + di, j + dj)
                if c in self.distance:
                    m = self.distance[c] + float(np.linalg.norm(self.grid.centre(c) - position))
                    if m < best_m:
                        best, best_m = c, m
        return best

    def path_m(self, position: np.ndarray) -> float:
        """Shortest path length (m) from `position` to the goal; inf where no free way is known."""
        position = np.asarray(position, dtype=np.float64)[:2]
        if segment_is_free(self.world, position, self.goal[:2], self.clearance):
            return float(np.linalg.norm(self.goal[:2] - position))
        cell = self._nearest_cell(position)
        if cell is None:
            return float("inf")
        return self.distance[cell] + float(np.linalg.norm(self.grid.centre(cell) - position))

    def first_leg_bearing(self, position: np.ndarray) -> float:
        """World bearing of the path's first leg: the farthest point down the descent still in free sight."""
        position = np.asarray(position, dtype=np.float64)[:2]
        aim = self.goal[:2]
        if not segment_is_free(self.world, position, aim, self.clearance):
            cell = self._nearest_cell(position)
            chain = [cell]
            while chain[-1] is not None and chain[-1] != self.target and len(chain) < LEG_CELLS:
                chain.append(self.toward.get(chain[-1]))
            points = [self.grid.centre(c) for c in chain if c is not None]
            aim = next((p for p in reversed(points) if segment_is_free(self.world, position, p, self.clearance)),
                       points[0] if points else aim)
        offset = aim - position
        if np.hypot(*offset) < 1e-9:
            return float(self.goal[2])
        return float(np.arctan2(offset[1], offset[0]))

    def metres_to_go(self, pose: np.ndarray) -> float:
        """path_m plus the turns still to make, in metres (module docstring); inf where unreachable."""
        pose = np.asarray(pose, dtype=np.float64)
        path = self.path_m(pose[:2])
        if not np.isfinite(path):
            return path
        heading = abs(float(wrap_angle(self.first_leg_bearing(pose[:2]) - pose[2]))) if path > 0 else 0.0
        return float(with_turns(path, heading, abs(float(wrap_angle(self.goal[2] - pose[2])))))


def with_turns(path_m, heading, yaw):
    """The module docstring's metres to go from the path length, the |heading error| to its first leg and the |yaw
    error| to the goal (radians); numpy arrays broadcast, so odometry targets (`train.real_pairs`) share it."""
    along = np.minimum(1.0, path_m / 1.0)
    return path_m + YAW_METRES * (along * heading + (1 - along) * yaw)


__all__ = ["GoalField", "YAW_METRES", "with_turns"]

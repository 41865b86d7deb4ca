"""Navigation tasks in synthetic worlds: a start, a reachable goal pose 2-6 m away, and the shortest path.

The shortest path is needed twice: SPL divides by its length, and the oracle baseline
follows it. It comes from Dijkstra on a 0.2 m occupancy grid (cells free at the robot's
radius plus a margin), shortened by string pulling (a waypoint is dropped when the segment
that skips it is free), so its length is close to the true any-angle shortest path.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np

from nwm_core.data.synth.paths import free_points, random_free_point
from nwm_core.data.synth.world import World, random_world
from nwm_core.data.trajectory import wrap_angle
from nwm_core.sim.robot import ROBOT_RADIUS

GRID_METRES = 0.2
PATH_CLEARANCE = ROBOT_RADIUS + 0.1  # the planned path keeps this far from walls, so following it is collision-free
FIELD_OF_VIEW = np.radians(90.0)  # Camera() default: a goal "in view" is inside it with a clear line of sight


@dataclass(frozen=True)
class NavigationTask:
    """Start and goal poses (x, y, yaw) in the world of `seed`, and the shortest path between them."""

    seed: int
    start: np.ndarray
    goal: np.ndarray
    waypoints: np.ndarray  # (K, 2) from the start position to the goal position
    in_view: bool  # the goal position is inside the start camera's field of view with nothing in between

    @property
    def shortest_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1).sum())

    def to_dict(self) -> dict:
        return {"seed": self.seed, "start": self.start.tolist(), "goal": self.goal.tolist(),
                "shortest_m": self.shortest_m, "in_view": self.in_view}


def segment_is_free(world: World, a: np.ndarray, b: np.ndarray, clearance: float = PATH_CLEARANCE) -> bool:
    """True when points every 0.1 m along the segment a-b are all free."""
    count = max(2, int(np.ceil(np.linalg.norm(b - a) / 0.1)) + 1)
    return bool(free_points(world, np.linspace(a, b, count), clearance).all())


@dataclass(frozen=True)
class FreeGrid:
    """The world's free cells at `clearance`: centres `xs` (I,), `ys` (J,) and `free` (I, J)."""

    xs: np.ndarray
    ys: np.ndarray
    free: np.ndarray

    @classmethod
    def of(cls, world: World, clearance: float = PATH_CLEARANCE) -> FreeGrid:
        low = np.minimum(world.starts, world.ends).min(axis=0)
        high = np.maximum(world.starts, world.ends).max(axis=0)
        xs = np.arange(low[0] + GRID_METRES / 2, high[0], GRID_METRES)  # cell centres, never on a wall
        ys = np.arange(low[1] + GRID_METRES / 2, high[1], GRID_METRES)
        centres = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)
        return cls(xs, ys, free_points(world, centres.reshape(-1, 2), clearance).reshape(len(xs), len(ys)))

    def cell(self, p: np.ndarray) -> tuple[int, int]:
        return (int(np.clip(round((p[0] - self.xs[0]) / GRID_METRES), 0, len(self.xs) - 1)),
                int(np.clip(round((p[1] - self.ys[0]) / GRID_METRES), 0, len(self.ys) - 1)))

    def centre(self, cell: tuple[int, int]) -> np.ndarray:
        return np.array([self.xs[cell[0]], self.ys[cell[1]]])

    def dijkstra(self, source: tuple[int, int], target: tuple[int, int] | None = None) -> tuple[dict, dict]:
        """(distance, previous) over 8-connected free cells from `source`, until `target` (None: all)."""
        free = self.free
        distance, previous, queue = {source: 0.0}, {}, [(0.0, source)]
        while queue:
            d, (i, j) = heapq.heappop(queue)
            if (i, j) == target:
                break
            if d > distance[(i, j)]:
                continue
            for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)):
                n = (i + di, j + dj)
                if 0 <= n[0] < free.shape[0] and 0 <= n[1] < free.shape[1] and free[n]:
                    nd = d + GRID_METRES * np.hypot(di, dj)
                    if nd < distance.get(n, np.inf):
                        distance[n], previous[n] = nd, (i, j)
                        heapq.heappush(queue, (nd, n))
        return distance, previous


def shortest_path(world: World, start: np.ndarray, goal: np.ndarray,
                  clearance: float = PATH_CLEARANCE) -> np.ndarray | None:
    """(K, 2) waypoints from `start` to `goal` (positions) through free space, or None when unreachable."""
    if segment_is_free(world, start, goal, clearance):
        return np.stack([start, goal])
    grid = FreeGrid.of(world, clearance)
    source, target = grid.cell(start), grid.cell(goal)
    grid.free[source] = grid.free[target] = True  # the exact points were checked by the caller; cells may straddle
    distance, previous = grid.dijkstra(source, target)
    if target not in distance:
        return None
    cells = [target]
    while cells[-1] != source:
        cells.append(previous[cells[-1]])
    points = [start] + [grid.centre(c) for c in cells[::-1][1:-1]] + [goal]
    return string_pull(world, points, clearance)


def string_pull(world: World, points: list[np.ndarray], clearance: float = PATH_CLEARANCE) -> np.ndarray:
    """(K, 2) the polyline through `points` with every point dropped that a free segment can skip."""
    pulled = [points[0]]
    index = 0
    while index < len(points) - 1:  # string pulling: jump to the farthest point still in free line of sight
        index = next(k for k in range(len(points) - 1, index, -1)
                     if k == index + 1 or segment_is_free(world, points[index], points[k], clearance))
        pulled.append(points[index])
    return np.stack(pulled)


def navigation_task(seed: int, min_m: float = 2.0, max_m: float = 6.0,
                    attempts: int = 200) -> tuple[World, NavigationTask]:
    """The world of `seed` and a task in it, a pure function of its arguments.

    The start faces roughly (within 45 degrees) along the first leg of the shortest path, so
    the goal is in view when nothing blocks it and around a corner otherwise; the goal yaw is
    the direction of the last leg within 30 degrees, the view on arrival.
    """
    world = random_world(seed)
    rng = np.random.default_rng((seed, 14))
    for _ in range(attempts):
        start = random_free_point(world, rng)
        distance, bearing = rng.uniform(min_m, max_m), rng.uniform(-np.pi, np.pi)
        goal = start + distance * np.array([np.cos(bearing), np.sin(bearing)])
        if not free_points(world, goal, PATH_CLEARANCE + 0.2)[0]:
            continue
        waypoints = shortest_path(world, start, goal)
        if waypoints is None:
            continue
        first, last = waypoints[1] - waypoints[0], waypoints[-1] - waypoints[-2]
        start_yaw = wrap_angle(np.arctan2(first[1], first[0]) + rng.uniform(-np.pi / 4, np.pi / 4))
        goal_yaw = wrap_angle(np.arctan2(last[1], last[0]) + rng.uniform(-np.pi / 6, np.pi / 6))
        offset = goal - start
        bearing_error = abs(wrap_angle(np.arctan2(offset[1], offset[0]) - start_yaw))
        in_view = bool(len(waypoints) == 2 and bearing_error < FIELD_OF_VIEW / 2)
        return world, NavigationTask(seed, np.append(start, start_yaw), np.append(goal, goal_yaw), waypoints, in_view)
    raise RuntimeError(f"world {seed}: no reachable goal {min_m}-{max_m} m from a free start in {attempts} draws")


def pose_error(pose: np.ndarray, goal: np.ndarray) -> tuple[float, float]:
    """(metres, degrees) between a pose and the goal pose."""
    return float(np.linalg.norm(pose[:2] - goal[:2])), float(np.degrees(abs(wrap_angle(pose[2] - goal[2]))))


@dataclass(frozen=True)
class RouteTask:
    """A route to teach and repeat in the world of `seed`: the oracle drives `waypoints` from `teach_start` to
    `goal` while the route is recorded; the repeat starts from `start`, the teach start perturbed."""

    seed: int
    teach_start: np.ndarray
    start: np.ndarray
    goal: np.ndarray
    teach_waypoints: np.ndarray  # (K, 2) the taught shortest path, at least one corner
    waypoints: np.ndarray  # (K, 2) from the repeat's start onto the taught path and along it: SPL's and the oracle's

    @property
    def shortest_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1).sum())

    def to_dict(self) -> dict:
        return {"seed": self.seed, "teach_start": self.teach_start.tolist(), "start": self.start.tolist(),
                "goal": self.goal.tolist(), "shortest_m": self.shortest_m, "corners": len(self.waypoints) - 2}


def route_task(seed: int, min_m: float = 6.0, max_m: float = 20.0, perturb_m: float = 0.5, perturb_deg: float = 20.0,
               attempts: int = 400) -> tuple[World, RouteTask]:
    """The world of `seed` and a route in it whose shortest path is `min_m`-`max_m` long with a corner or more; the
    repeat's start is the teach start moved by up to `perturb_m` and turned by up to `perturb_deg`."""
    world = random_world(seed)
    rng = np.random.default_rng((seed, 38))
    for _ in range(attempts):
        start, goal = random_free_point(world, rng), random_free_point(world, rng)
        if not free_points(world, np.stack([start, goal]), PATH_CLEARANCE + 0.2).all():
            continue
        waypoints = shortest_path(world, start, goal)
        if waypoints is None or len(waypoints) < 3:
            continue
        length = float(np.linalg.norm(np.diff(waypoints, axis=0), axis=1).sum())
        if not min_m <= length <= max_m:
            continue
        first, last = waypoints[1] - waypoints[0], waypoints[-1] - waypoints[-2]
        teach_start = np.append(start, np.arctan2(first[1], first[0]))
        goal_pose = np.append(goal, np.arctan2(last[1], last[0]))
        for _ in range(50):
            radius, bearing = perturb_m * np.sqrt(rng.uniform()), rng.uniform(-np.pi, np.pi)
            moved = start + radius * np.array([np.cos(bearing), np.sin(bearing)])
            if segment_is_free(world, moved, waypoints[1]):  # straight onto the taught path's first corner
                turn = np.radians(rng.uniform(-perturb_deg, perturb_deg))
                repeat = np.append(moved, wrap_angle(teach_start[2] + turn))
                repeat_path = np.concatenate([moved[None], waypoints[1:]])
                return world, RouteTask(seed, teach_start, repeat, goal_pose, waypoints, repeat_path)
    raise RuntimeError(f"world {seed}: no route of {min_m}-{max_m} m with a corner in {attempts} draws")

"""Robot paths through a synthetic world: a goal-seeking controller, or real odometry replayed."""

from __future__ import annotations

import numpy as np

from nwm_core.data.synth.render import cast_rays
from nwm_core.data.synth.world import World
from nwm_core.data.trajectory import arc_action, compose_pose, wrap_angle

CLEARANCE_METRES = 0.6


def free_points(world: World, points: np.ndarray, clearance: float = CLEARANCE_METRES, chunk: int = 256) -> np.ndarray:
    """(N,) bool: each of the (N, 2) points is inside the arena, outside every box, and `clearance` from every wall.

    Inside/outside comes from the parity of wall crossings of a ray towards +x: inside the
    arena alone gives one crossing, inside a box as well gives two. Vectorised (in chunks that
    bound the points x rays x segments arrays) so a whole occupancy grid costs one call.
    """
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    angles = np.linspace(-np.pi, np.pi, 16, endpoint=False)
    edge = world.ends - world.starts
    free = np.empty(len(points), dtype=bool)
    for first in range(0, len(points), chunk):
        part = points[first : first + chunk]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # texture coords of rays hitting nothing
            distance, _, _ = cast_rays(world, part, np.broadcast_to(angles, (len(part), len(angles))))
            t = (part[:, 1:2] - world.starts[:, 1]) / edge[:, 1]
            crossing_x = world.starts[:, 0] + t * edge[:, 0]
        crossings = np.sum((t >= 0) & (t < 1) & (crossing_x > part[:, 0:1]), axis=1)
        free[first : first + chunk] = (distance.min(axis=1) >= clearance) & (crossings % 2 == 1)
    return free


def is_free(world: World, point: np.ndarray, clearance: float = CLEARANCE_METRES) -> bool:
    """True when the (2,) `point` is free (see `free_points`)."""
    return bool(free_points(world, point, clearance)[0])


def random_free_point(world: World, rng: np.random.Generator) -> np.ndarray:
    """A uniformly drawn free point within the bounding box of the walls."""
    low = np.minimum(world.starts, world.ends).min(axis=0)
    high = np.maximum(world.starts, world.ends).max(axis=0)
    for _ in range(1000):
        point = rng.uniform(low, high)
        if is_free(world, point):
            return point
    raise RuntimeError("the world has no free space for a robot")


def controller_path(
    world: World, steps: int, rng: np.random.Generator, speed: float = 0.25, max_turn: float = 0.3
) -> np.ndarray:
    """(steps, 3) poses of a unicycle that drives to random goals and never leaves free space.

    `speed` is metres per 0.25 s step (1 m/s by default, like the datasets' robots);
    `max_turn` radians per step bounds the yaw rate. When the next position would not be
    free it turns in place towards the more open side and picks a new goal.
    """
    pose = np.append(random_free_point(world, rng), rng.uniform(-np.pi, np.pi))
    goal = random_free_point(world, rng)
    poses = np.empty((steps, 3))
    for step in range(steps):
        poses[step] = pose
        if np.linalg.norm(goal - pose[:2]) < 0.5:
            goal = random_free_point(world, rng)
        error = wrap_angle(np.arctan2(*(goal - pose[:2])[::-1]) - pose[2])
        heading = pose[2] + float(np.clip(error, -max_turn, max_turn))
        forward = speed * max(np.cos(error), 0.2)
        moved = pose[:2] + forward * np.array([np.cos(heading), np.sin(heading)])
        if is_free(world, moved):
            pose = np.append(moved, wrap_angle(heading))
        else:
            distance, _, _ = cast_rays(world, pose[None, :2], pose[2] + np.array([[0.5, -0.5]]))
            left, right = distance[0]
            pose = np.append(pose[:2], wrap_angle(pose[2] + (max_turn if left > right else -max_turn)))
            goal = random_free_point(world, rng)
    return poses


def arc_is_free(world: World, origin: np.ndarray, speed: float, yaw_rate: float, seconds: float,
                checks: int = 6, clearance: float = 0.3) -> bool:
    """True when every one of `checks` evenly spaced points of the arc from `origin` is free.

    A counterfactual target must be a view the robot could have reached, not one from inside a box.
    """
    points = compose_pose(origin, arc_action(speed, yaw_rate, np.linspace(seconds / checks, seconds, checks)))
    return bool(free_points(world, points[:, :2], clearance).all())

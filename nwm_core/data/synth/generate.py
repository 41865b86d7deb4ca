"""Synthetic trajectories: a seeded world, a path through it, and the frames seen along it."""

from __future__ import annotations

import numpy as np

from nwm_core.data.synth.paths import controller_path
from nwm_core.data.synth.render import Camera, Renderer
from nwm_core.data.synth.world import World, random_world
from nwm_core.data.trajectory import Trajectory, relative_pose, steady_timestamps

RAY_SEGMENT_PAIRS = 2_000_000  # per render call: bounds the (frames x columns x segments) arrays to ~10 MB each


def render_along(renderer: Renderer, poses: np.ndarray) -> np.ndarray:
    """Frames (T, H, W, 3) for every pose, rendered in batches sized to the world's complexity."""
    batch = int(np.clip(RAY_SEGMENT_PAIRS // (renderer.camera.width * len(renderer.world.starts)), 1, 64))
    return np.concatenate([renderer.render(poses[i : i + batch]) for i in range(0, len(poses), batch)])


def synthetic_run(seed: int, steps: int) -> tuple[World, np.ndarray]:
    """The world of `seed` and the controller's (steps, 3) path through it, as `synthetic_trajectory` draws them.

    Counterfactual targets need the world itself: the view after any action is `Renderer(world).render`.
    """
    rng = np.random.default_rng(seed)
    world = random_world(seed)
    return world, controller_path(world, steps, rng)


def world_of_trajectory(name: str) -> World:
    """The world a controller trajectory named by `synthetic_trajectory` (`synth_<seed>`) was rendered in."""
    prefix, _, seed = name.partition("_")
    if prefix != "synth" or not seed.isdigit():
        raise ValueError(f"{name!r} is not a synthetic trajectory's name (synth_<seed>)")
    return random_world(int(seed))


def synthetic_trajectory(seed: int, steps: int, camera: Camera = Camera(),
                         odometry: np.ndarray | None = None) -> Trajectory:
    """One trajectory, a pure function of its arguments.

    Without `odometry` the path comes from the controller in a random arena. With it, the
    (T, 3) real poses (first `steps` of them) drive the camera, re-based to start at the
    origin facing +x, and the world is generated around them keeping the path clear.
    """
    if odometry is None:
        world, poses = synthetic_run(seed, steps)
    else:
        poses = relative_pose(odometry[0], odometry[:steps])
        world = random_world(seed, keep_clear=poses[:, :2])
    frames = render_along(Renderer(world, camera), poses)
    return Trajectory(f"synth_{seed:05d}", poses, steady_timestamps(len(poses)), frames)

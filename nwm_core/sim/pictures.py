"""Pictures of navigation episodes: a top-down map with every method's path, camera strips, a GIF.

Matplotlib's object API (no pyplot), so it runs headless and off the main thread. Camera
frames are re-rendered from the recorded 4 Hz poses, so pictures can be drawn from the
episode records alone (after a resumed run, too).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image

from nwm_core.data.synth.render import Camera, Renderer
from nwm_core.data.synth.world import World
from nwm_core.sim.tasks import NavigationTask

COLOURS = {"cem": "tab:blue", "cem_truth": "tab:cyan", "random": "tab:orange", "constant_velocity": "tab:purple",
           "oracle": "tab:green"}
STRIP_FRAMES = 6


def _draw_map(ax, world: World, task: NavigationTask, paths: list[np.ndarray] = (), nodes: np.ndarray | None = None
              ) -> None:
    """Walls (landmarks in their colour), the shortest path, start and goal arrows, a taught route's `nodes` (N, 3),
    zoomed on the task and paths."""
    for a, b, texture in zip(world.starts, world.ends, world.texture_ids):
        colour = world.textures[texture].reshape(-1, 3).mean(0) / 255
        ax.plot([a[0], b[0]], [a[1], b[1]], color=colour, lw=2.5, solid_capstyle="butt")
    ax.plot(*task.waypoints.T, ls="--", color="grey", lw=1, label=f"shortest {task.shortest_m:.1f} m")
    for pose, colour, name in ((task.start, "black", "start"), (task.goal, "red", "goal")):
        ax.annotate("", pose[:2] + 0.6 * np.array([np.cos(pose[2]), np.sin(pose[2])]), pose[:2],
                    arrowprops={"arrowstyle": "-|>", "color": colour, "lw": 2})
        ax.plot(*pose[:2], "o", color=colour, ms=5, label=name)
    ax.add_patch(_circle(task.goal[:2], 0.5))
    if nodes is not None:
        ax.plot(*np.asarray(nodes)[:, :2].T, "s", color="dimgrey", ms=4, mfc="none", label=f"{len(nodes)} route nodes")
    points = np.concatenate([task.waypoints, *(np.asarray(p)[:, :2] for p in paths)])
    low, high = points.min(axis=0) - 1.5, points.max(axis=0) + 1.5
    ax.set(xlim=(low[0], high[0]), ylim=(low[1], high[1]), aspect="equal", xlabel="x (m)", ylabel="y (m)")


def _circle(centre, radius):
    from matplotlib.patches import Circle

    return Circle(centre, radius, fill=False, ls=":", color="red", lw=1)


def plot_episode(path: Path, world: World, task: NavigationTask, records: dict[str, dict], camera: Camera,
                 nodes: np.ndarray | None = None) -> Path:
    """PNG: the map with each method's path, then the first method's camera strip and the goal view (a route's
    final node)."""
    fig = Figure(figsize=(11, 7), layout="constrained")
    top, bottom = fig.subfigures(2, 1, height_ratios=[3, 1])
    ax = top.subplots()
    _draw_map(ax, world, task, [r["poses"] for r in records.values()], nodes)
    for method, record in records.items():
        poses = np.asarray(record["poses"])
        verdict = "success" if record["success"] else f"{record['final_m']:.1f} m off"
        ax.plot(*poses[:, :2].T, color=COLOURS.get(method), lw=1.8, label=f"{method}: {verdict}")
    ax.legend(loc="best", fontsize="small")
    where = {True: "in view", False: "around a corner", None: "at the end of a taught route"}
    ax.set_title(f"world {task.seed}: goal {where[getattr(task, 'in_view', None)]}")
    renderer = Renderer(world, camera)
    shown = "cem" if "cem" in records else next(iter(records), None)
    axes = bottom.subplots(1, STRIP_FRAMES + 1)
    if shown is not None:
        poses = np.asarray(records[shown]["poses"])
        picks = np.linspace(0, len(poses) - 1, STRIP_FRAMES).round().astype(int)
        for axis, index, frame in zip(axes, picks, renderer.render(poses[picks])):
            axis.imshow(frame)
            axis.set_title(f"{shown} {index * 0.25:.1f} s", fontsize="small")
    axes[-1].imshow(renderer.render(task.goal)[0])
    axes[-1].set_title("goal image", fontsize="small")
    for axis in axes:
        axis.set(xticks=[], yticks=[])
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    return path


def episode_gif(path: Path, world: World, task: NavigationTask, record: dict, camera: Camera, fps: int = 8,
                nodes: np.ndarray | None = None) -> Path:
    """GIF at 2x real time (4 Hz poses shown at 8 fps): the robot on the map beside its camera and the goal view."""
    poses = np.asarray(record["poses"])
    renderer = Renderer(world, camera)
    fig = Figure(figsize=(9, 3.2), dpi=64, layout="constrained")
    canvas = FigureCanvasAgg(fig)
    ax_map, ax_camera, ax_goal = fig.subplots(1, 3, width_ratios=[1.2, 1, 1])
    _draw_map(ax_map, world, task, [poses], nodes)
    trail, = ax_map.plot([], [], color=COLOURS.get(record["method"], "tab:blue"), lw=1.8)
    robot, = ax_map.plot([], [], "o", color=COLOURS.get(record["method"], "tab:blue"), ms=6)
    view = ax_camera.imshow(renderer.render(poses[0])[0])
    ax_goal.imshow(renderer.render(task.goal)[0])
    ax_goal.set_title("goal image")
    for axis in (ax_camera, ax_goal):
        axis.set(xticks=[], yticks=[])
    frames = []
    for index, image in enumerate(renderer.render(poses)):
        trail.set_data(*poses[: index + 1, :2].T)
        robot.set_data([poses[index, 0]], [poses[index, 1]])
        view.set_data(image)
        ax_camera.set_title(f"{record['method']} camera, {index * 0.25:.1f} s")
        canvas.draw()
        frames.append(Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3]).quantize(colors=128))
    path.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0, optimize=True)
    return path

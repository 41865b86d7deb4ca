"""The demo's three pictures: the history it saw, what it predicts per candidate, the plan."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from nwm_core.data.trajectory import STEP_SECONDS
from nwm_core.representation.base import centre_square


def _save(figure, path: Path) -> Path:
    figure.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(figure)
    return path


def save_history(path: Path, frames: np.ndarray) -> Path:
    """The last frames of the history, oldest left."""
    figure, axes = plt.subplots(1, len(frames), figsize=(1.9 * len(frames), 1.9))
    for index, (axis, frame) in enumerate(zip(axes, frames)):
        axis.imshow(frame)
        axis.set_title(f"t - {(len(frames) - 1 - index) * STEP_SECONDS:g} s" if index < len(frames) - 1 else "now",
                       fontsize=9)
        axis.axis("off")
    figure.suptitle("history (camera, 4 Hz)", fontsize=10, y=1.08)
    return _save(figure, path)


def save_candidates(path: Path, frames: list[np.ndarray], scores: np.ndarray, labels: list[str],
                    goal: np.ndarray) -> Path:
    """One predicted 2 s-ahead frame per candidate, with its goal distance (lower = closer)."""
    figure, axes = plt.subplots(1, len(frames) + 1, figsize=(1.9 * (len(frames) + 1), 2.2))
    axes[0].imshow(goal)
    axes[0].set_title("goal (true +2 s)", fontsize=9)
    best = int(np.argmin(scores))
    for index, (axis, frame) in enumerate(zip(axes[1:], frames)):
        axis.imshow(frame)
        name = labels[index] if index < len(labels) else f"random {index - len(labels) + 1}"
        axis.set_title(f"{name}\n{scores[index]:.3f}", fontsize=9, color="tab:green" if index == best else "black")
    for axis in axes:
        axis.axis("off")
    figure.suptitle("predicted frame 2 s ahead per candidate action (score: 1 - cos to goal, lower is closer)",
                    fontsize=10, y=1.1)
    return _save(figure, path)


def save_plan(path: Path, driven_xy: np.ndarray, true_next_xy: np.ndarray, planned_xy: np.ndarray,
              predicted_goal: np.ndarray, goal: np.ndarray) -> Path:
    """Top-down: where the robot came from, where it truly went next, and the CEM plan; goal vs predicted goal."""
    figure = plt.figure(figsize=(8.4, 3.6))
    top = figure.add_subplot(1, 3, (1, 2))
    start_xy = driven_xy[-1]
    top.plot(*driven_xy.T, "-o", ms=3, color="tab:gray", label="driven (history)")
    top.plot(*np.vstack([start_xy, true_next_xy]).T, "--o", ms=3, color="black", label="true next 2 s")
    top.plot(*np.vstack([start_xy, planned_xy]).T, "-o", ms=3, color="tab:blue", label="CEM plan (2 s)")
    top.plot(*start_xy, "k*", ms=12, label="now")
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x (m, odom)")
    top.set_ylabel("y (m, odom)")
    top.legend(fontsize=8)
    top.grid(alpha=0.3)
    pair = figure.add_subplot(1, 3, 3)
    size = predicted_goal.shape[0]
    pair.imshow(np.concatenate([centre_square(goal[None], size)[0], predicted_goal], 0))
    pair.set_title("goal (top) vs plan's\npredicted endpoint", fontsize=9)
    pair.axis("off")
    return _save(figure, path)

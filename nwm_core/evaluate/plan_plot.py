"""Top-down picture of one planning call: truth, plan and elites, with goal frames beside them.

Drawn in the start frame with forward up and left to the left, the way a driver sees the
path. Uses matplotlib's object API (no pyplot), so it is safe off the main thread and headless.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure


def _path(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3) poses after each step -> screen (horizontal, vertical) with the start at 0."""
    points = np.concatenate([np.zeros((1, 2)), np.asarray(poses)[:, :2]])
    return -points[:, 1], points[:, 0]


def plot_plan(path: Path | str, plan: np.ndarray, elites: np.ndarray = (), truth: np.ndarray | None = None,
              goal_image: np.ndarray | None = None, predicted_goal_image: np.ndarray | None = None,
              title: str = "") -> Path:
    """Write a PNG: paths are (T, 3) poses (e.g. `compose_steps` output), images uint8 (H, W, 3)."""
    images = [(name, im) for name, im in (("goal", goal_image), ("predicted goal", predicted_goal_image))
              if im is not None]
    fig = Figure(figsize=(4 + 3 * len(images), 4), layout="constrained")
    axes = fig.subplots(1, 1 + len(images), squeeze=False)[0]
    ax = axes[0]
    for i, elite in enumerate(elites):
        ax.plot(*_path(elite), color="tab:orange", alpha=0.4, lw=1, label="elites" if i == 0 else None)
    if truth is not None:
        ax.plot(*_path(truth), color="black", lw=2, marker=".", label="truth")
    ax.plot(*_path(plan), color="tab:blue", lw=2, marker=".", label="plan")
    ax.plot(0, 0, marker="^", color="tab:green", ms=9, ls="none", label="start")
    ax.set(aspect="equal", xlabel="to the right, -y (m)", ylabel="forward x (m)", title=title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    for axis, (name, image) in zip(axes[1:], images):
        axis.imshow(image)
        axis.set(title=name, xticks=[], yticks=[])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path

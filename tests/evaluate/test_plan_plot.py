"""The planning picture is written, headless, with or without the goal frames."""

from __future__ import annotations

import numpy as np
from matplotlib.image import imread

from nwm_core.planning import compose_steps
from nwm_core.evaluate.plan_plot import plot_plan


def test_plot_plan_writes_png(tmp_path):
    rng = np.random.default_rng(0)
    plan = compose_steps(np.tile([0.3, 0.0, 0.1], (8, 1)))
    elites = compose_steps(rng.normal([0.3, 0.0, 0.1], 0.05, size=(3, 8, 3)))
    frame = rng.integers(0, 255, size=(64, 64, 3), dtype=np.uint8)
    bare = imread(plot_plan(tmp_path / "bare.png", plan))
    full = imread(plot_plan(tmp_path / "sub" / "full.png", plan, elites, truth=plan[::-1],
                            goal_image=frame, predicted_goal_image=frame, title="go_stanford"))
    assert bare.shape == (400, 400, 4)
    assert full.shape == (400, 1000, 4)  # two image panels beside the paths

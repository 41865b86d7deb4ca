"""The planner's ceiling: a perfect world model, the synthetic renderer's true view at each candidate's endpoint.

`TrueForecast` stands in for the world model in `planning.plan` (`forecast=`): each candidate's steps are
composed in SE(2) from the robot's pose, the renderer draws what the camera would really see there, and
the representation encodes it, so CEM scores true latents by exactly the rule it scores predictions by
(`nwm nav-eval --predictions truth`, `nwm plan-eval --predictions truth`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from nwm_core.data.synth.render import Renderer
from nwm_core.data.trajectory import compose_pose
from nwm_core.planning.poses import compose_steps


class TrueForecast:
    """actions (N, T, 3) -> true endpoint latents (N, C, 16, 16) from `pose` (x, y, yaw) in the renderer's world."""

    def __init__(self, renderer: Renderer, encode: Callable[[np.ndarray], torch.Tensor], pose: np.ndarray,
                 batch: int = 64):
        self.renderer, self.encode, self.batch = renderer, encode, batch
        self.pose = np.asarray(pose, dtype=np.float64)

    @torch.inference_mode()
    def __call__(self, actions: torch.Tensor) -> torch.Tensor:
        endpoints = compose_pose(self.pose, compose_steps(actions.double().cpu().numpy())[:, -1])  # (N, 3) world
        latents = [self.encode(self.renderer.render(endpoints[i:i + self.batch]))
                   for i in range(0, len(endpoints), self.batch)]
        return torch.cat(latents).to(actions.device)

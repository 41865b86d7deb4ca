"""When a goal-image navigation has arrived: the camera's current view scores within a threshold of the goal.

The score is CEM's own (`pooled_goal_distance` over `PlanConfig().goal_pools`), so planning and
stopping agree on what "like the goal" means. `nwm nav-eval`'s CEM policy and nwm_follower stop by it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from nwm_core.planning.cem import PlanConfig, pooled_goal_distance

STOP_THRESHOLD = 0.04  # ViewArrival's default (nav-eval's --stop-threshold, nwm_follower's): tuned on the tuning split


class ViewArrival:
    """Arrived when the current view's goal score is at most `threshold`: CEM's own score
    (`planning.pooled_goal_distance` over `PlanConfig().goal_pools`) of the encoded camera frame against the
    encoded goal image. The stop rule of `nwm nav-eval`'s CEM policy and of nwm_follower alike.

    `encode`: the representation's batch encoder, uint8 (N, H, W, 3) -> latents (N, C, 16, 16).
    """

    def __init__(self, encode: Callable[[np.ndarray], torch.Tensor], goal_rgb: np.ndarray, threshold: float,
                 pools: tuple[int, ...] | None = None):
        self.encode, self.threshold = encode, threshold
        self.pools = pools or PlanConfig().goal_pools
        with torch.inference_mode():
            self.goal_latent = encode(np.asarray(goal_rgb)[None])[0]
        self.score = float("inf")  # of the newest view; no view yet: not arrived

    @torch.inference_mode()
    def observe(self, rgb: np.ndarray) -> float:
        """Score the newest camera frame (H, W, 3) uint8 and remember it."""
        latent = self.encode(np.asarray(rgb)[None])
        self.score = pooled_goal_distance(latent, self.goal_latent.to(latent), self.pools).item()
        return self.score

    @property
    def arrived(self) -> bool:
        return self.score <= self.threshold

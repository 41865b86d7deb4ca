"""When a goal-image navigation has arrived: the camera's current view scores within a threshold of the goal.

The score is CEM's own (`planning.cem.goal_scorer`: the pooled cosine, or the learned goal distance in
metres), so planning and stopping agree on what "at the goal" means. `nwm nav-eval`'s CEM policy and
nwm_follower stop by it, each threshold chosen on the navigation tuning split.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

STOP_THRESHOLD = 0.04  # the pooled cosine's threshold (nav-eval's --stop-threshold, nwm_follower's): tuning split


class ViewArrival:
    """Arrived when the current view's goal score is at most `threshold`.

    `encode`: the representation's batch encoder, uint8 (N, H, W, 3) -> latents (N, C, 16, 16).
    `score`: latents (N, C, 16, 16), goal (C, 16, 16) -> (N,), lower is nearer (`planning.cem.goal_scorer`).
    """

    def __init__(self, encode: Callable[[np.ndarray], torch.Tensor], goal_rgb: np.ndarray, threshold: float,
                 score: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]):
        self.encode, self.threshold, self._score = encode, threshold, score
        with torch.inference_mode():
            self.goal_latent = encode(np.asarray(goal_rgb)[None])[0]
        self.score = float("inf")  # of the newest view; no view yet: not arrived

    @torch.inference_mode()
    def observe(self, rgb: np.ndarray) -> float:
        """Score the newest camera frame (H, W, 3) uint8 and remember it."""
        self.score = float(self._score(self.encode(np.asarray(rgb)[None]), self.goal_latent)[0])
        return self.score

    @property
    def arrived(self) -> bool:
        return self.score <= self.threshold


def default_threshold(goal_score: str, distance=None) -> float:
    """The calibrated arrival threshold of a goal score: STOP_THRESHOLD for the pooled cosine, the goal distance's
    own `arrival_m` (stored with its weights) for "learned"."""
    if goal_score == "learned":
        if distance is None:
            raise ValueError("goal_score 'learned' needs its goal distance model for the arrival threshold")
        return float(distance.cfg.arrival_m)
    return STOP_THRESHOLD

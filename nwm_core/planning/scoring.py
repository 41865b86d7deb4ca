"""How far a predicted latent is from the goal latent: the planner's cost."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def goal_distance(predicted: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """Mean over the 16 x 16 tokens of 1 - cos(predicted token, goal token); (N,), 0 is a match.

    predicted (N, C, 16, 16), goal (C, 16, 16); a token is the C-vector at one grid cell.
    """
    return 1.0 - F.cosine_similarity(predicted, goal.unsqueeze(0), dim=1).mean(dim=(1, 2))

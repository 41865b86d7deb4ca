"""The model's dense layers: `nn.Linear` and the MLP, over `ops.fused.linear`.

Same parameters and state-dict names as `nn.Linear` / `nn.Sequential`, so every checkpoint
loads unchanged; only the bfloat16 CPU path computes differently (fused bias and GELU).
"""

from __future__ import annotations

import torch
from torch import nn

from nwm_core.ops.fused import linear


class Linear(nn.Linear):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return linear(x, self.weight, self.bias)


class MLP(nn.Sequential):
    """Linear -> tanh-GELU -> Linear; a Sequential so checkpoints keep their `mlp.0` / `mlp.2` names."""

    def __init__(self, dim: int, ratio: float):
        hidden = int(dim * ratio)
        super().__init__(Linear(dim, hidden), nn.GELU(approximate="tanh"), Linear(hidden, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        up, _, down = self
        return down(linear(x, up.weight, up.bias, "gelu"))

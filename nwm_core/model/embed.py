"""Embeddings: Gaussian-Fourier conditions, fixed 2-D positions, spatial RoPE."""

from __future__ import annotations

import math

import torch
from torch import nn

from nwm_core.model.layers import Linear


class FourierEmbed(nn.Module):
    """Scalar -> [cos 2 pi w s, sin 2 pi w s] with fixed w ~ N(0, scale^2) -> MLP.

    The frequencies are a persistent buffer drawn from a fixed seed, so a checkpoint
    reloads the same features.
    """

    def __init__(self, features: int, dim: int, scale: float, seed: int):
        super().__init__()
        generator = torch.Generator().manual_seed(seed)
        self.register_buffer("freqs", torch.randn(features, generator=generator, device="cpu") * scale)
        self.mlp = nn.Sequential(Linear(2 * features, dim), nn.SiLU(), Linear(dim, dim))

    def forward(self, s: torch.Tensor) -> torch.Tensor:  # (N,) -> (N, dim)
        angles = 2 * math.pi * s[:, None].float() * self.freqs.to(s.device)  # float32 even in bf16 serving
        return self.mlp(torch.cat([angles.cos(), angles.sin()], -1).to(self.mlp[0].weight.dtype))


class ConditionEmbed(nn.Module):
    """(dx, dy, dtheta), horizon tau (s) and flow time t -> one vector c for adaLN.

    Each scalar has its own Fourier MLP; the three action embeddings are concatenated and
    fused with the horizon and time embeddings by one linear layer.
    """

    def __init__(self, dim: int, features: int, scale: float):
        super().__init__()
        self.scalars = nn.ModuleList(FourierEmbed(features, dim, scale, seed) for seed in range(5))
        self.fuse = nn.Sequential(nn.SiLU(), Linear(5 * dim, dim))

    def forward(self, action: torch.Tensor, horizon: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        scalars = (action[:, 0], action[:, 1], action[:, 2], horizon, t)
        return self.fuse(torch.cat([embed(s) for embed, s in zip(self.scalars, scalars)], -1))


def _grid_angles(grid: int, dim: int) -> torch.Tensor:
    """(grid^2, dim/2) angles: first half of the pairs follow the row, second half the column."""
    freqs = 10000 ** (-torch.arange(dim // 4) / (dim // 4))
    rows, cols = torch.meshgrid(torch.arange(grid), torch.arange(grid), indexing="ij")
    return torch.cat([rows.reshape(-1, 1) * freqs, cols.reshape(-1, 1) * freqs], -1).float()


def sincos_2d(grid: int, dim: int) -> torch.Tensor:
    """Fixed 2-D sin-cos position embedding (grid^2, dim), as in DiT."""
    angles = _grid_angles(grid, dim)
    return torch.cat([angles.sin(), angles.cos()], -1)


class Rope2d(nn.Module):
    """Spatial rotary embedding: rotates feature pairs by the token's row and column."""

    def __init__(self, grid: int, head_dim: int):
        super().__init__()
        angles = _grid_angles(grid, head_dim)
        self.register_buffer("cos", angles.cos(), persistent=False)
        self.register_buffer("sin", angles.sin(), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (..., P, d), P = grid^2
        x0, x1 = x.unflatten(-1, (-1, 2)).unbind(-1)
        return torch.stack([x0 * self.cos - x1 * self.sin, x0 * self.sin + x1 * self.cos], -1).flatten(-2)

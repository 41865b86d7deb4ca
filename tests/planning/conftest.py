"""An analytic world for testing the planner's logic without a trained model.

Every latent is a function of one planar pose: on each of the 16 x 16 tokens, random Fourier
features of the pose (so 1 - cos between tokens grows smoothly with pose distance), plus the
pose itself scaled into three tiny channels so a cache can read it back. The "model" knows the
true clean latent z0 of (cache pose composed with action) and returns the exact flow velocity
(x_t - z0) / t, so Euler sampling from t = 1 to 0 lands on z0 with any number of steps.
Direct and rollout predictions therefore agree exactly when the SE(2) bookkeeping is right.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from nwm_core.data.trajectory import compose_pose

GRID, FEATURES, POSE_SCALE = 16, 13, 1e-3
LENGTH = torch.tensor([0.5, 0.5, 0.5], dtype=torch.float64)  # metres, metres, radians


class FakeCache:
    def __init__(self, world: "FakeWorld", pose: torch.Tensor):
        self.world, self.pose = world, pose  # (B, 3) float64
        self.last = None  # what `FakeWorld.origin` would turn: nothing, it predicts latents outright
        self.fov_degrees = None  # a history with no camera of its own: the model's (the fake warps nothing)

    @property
    def batch(self) -> int:
        return len(self.pose)

    def fork(self, n: int) -> "FakeCache":
        assert self.batch == 1
        self.world.forks += 1
        return FakeCache(self.world, self.pose.expand(n, 3))

    def append(self, latent: torch.Tensor) -> "FakeCache":
        self.pose = self.world.decode(latent)  # a new tensor: the forked-from pose stays as it was
        return self


class FakeWorld:
    def __init__(self, seed: int = 0):
        g = torch.Generator().manual_seed(seed)
        self.freq = torch.randn(GRID * GRID, FEATURES, 3, generator=g, dtype=torch.float64)  # (P, F, 3)
        self.phase = 2 * np.pi * torch.rand(GRID * GRID, FEATURES, generator=g, dtype=torch.float64)
        self.cfg = SimpleNamespace(latent_channels=3 + FEATURES, grid=GRID)  # what flow.sample reads
        self.cache_builds = self.forks = 0

    def encode(self, pose: torch.Tensor) -> torch.Tensor:
        """Poses (N, 3) -> latents (N, 3 + FEATURES, 16, 16) float32."""
        s = pose / LENGTH  # (N, 3)
        rff = torch.cos(torch.einsum("pfk,nk->npf", self.freq, s) + self.phase)  # (N, P, F)
        tokens = torch.cat([POSE_SCALE * pose[:, None].expand(-1, GRID * GRID, 3), rff], -1)
        return tokens.transpose(1, 2).reshape(len(pose), 3 + FEATURES, GRID, GRID).float()

    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        return latent[:, :3].double().mean(dim=(2, 3)) / POSE_SCALE

    def build_cache(self, history: torch.Tensor, fov_degrees=None) -> FakeCache:
        self.cache_builds += 1
        return FakeCache(self, self.decode(history[:, -1]))

    def origin(self, last, action, fov_degrees=None) -> torch.Tensor:
        """0: the velocity below leads to the latent itself (`WorldModel.origin` with prediction="latent")."""
        return torch.zeros(())

    def velocity(self, x_t, t, action, horizon, cache: FakeCache) -> torch.Tensor:
        pose = torch.as_tensor(compose_pose(cache.pose.numpy(), action.double().numpy()))
        z0 = self.encode(pose.expand(len(x_t), 3))
        return (x_t - z0) / t[:, None, None, None]


@pytest.fixture
def world() -> FakeWorld:
    return FakeWorld()


@pytest.fixture
def history(world) -> torch.Tensor:
    """Four frames of a robot standing at the origin: (H, C, 16, 16)."""
    return world.encode(torch.zeros(4, 3, dtype=torch.float64))

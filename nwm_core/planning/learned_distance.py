"""A learned goal distance: how many metres a view still is from the goal view, read off their latents.

The token-pooled cosine is a similarity: flat past a few metres and blind around a corner. Image-goal
navigation methods (GNM, ViNT, NoMaD) learn a distance instead; so does nwm (`nwm train-distance`),
on synthetic pairs whose target is the free-space path still to drive plus the turns still to make
(`sim.goal_field.metres_to_go`). CEM scores a candidate's predicted endpoint by it (`PlanConfig.goal_score
= "learned"`), which makes it the terminal cost a 2 s horizon needs, and arrival is the same distance
under a threshold (`arrival_m`, calibrated on the navigation tuning split and stored with the weights).

The network fuses early, as GNM's distance head does: the view's latent z, the goal's g and z - g are
stacked on the channels of the 16 x 16 grid, three stride-2 convolutions bring it to 2 x 2, and an MLP
reads log(1 + metres). Early fusion lets each cell compare what the two views hold there; the receptive
field of the last convolution spans the grid, so a goal seen smaller and nearer the centre is found too.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from nwm_core.checkpoint import load_into, read_checkpoint, save_checkpoint
from nwm_core.errors import CheckpointError, RequestError

KIND = "nwm-goal-distance"
DEFAULT_GOAL_DISTANCE = Path(__file__).resolve().parents[1] / "weights" / "goal_distance.safetensors"


@dataclass(frozen=True)
class DistanceConfig:
    channels: int = 12  # the representation's latent channels C
    width: int = 64
    representation: str = "ae"  # the latents it was trained on; another representation is refused
    arrival_m: float = 0.35  # arrived when the current view's distance is at most this (tuning split)

    def __post_init__(self) -> None:
        if self.channels < 1 or self.width < 1:
            raise CheckpointError(f"goal distance channels and width must be positive, got {self.channels}, "
                                  f"{self.width}")
        if not self.arrival_m >= 0:
            raise CheckpointError(f"goal distance arrival_m must be non-negative, got {self.arrival_m}")


class GoalDistance(nn.Module):
    """d(z, g) >= 0 in metres: z (N, C, 16, 16) views, g (C, 16, 16) or (N, C, 16, 16) goals."""

    def __init__(self, cfg: DistanceConfig = DistanceConfig()):
        super().__init__()
        self.cfg = cfg
        c, w = cfg.channels, cfg.width
        self.body = nn.Sequential(
            nn.Conv2d(3 * c, w, 3, padding=1), nn.GELU(),
            nn.Conv2d(w, w, 3, stride=2, padding=1), nn.GELU(),  # 8 x 8
            nn.Conv2d(w, 2 * w, 3, stride=2, padding=1), nn.GELU(),  # 4 x 4
            nn.Conv2d(2 * w, 2 * w, 3, stride=2, padding=1), nn.GELU(),  # 2 x 2
            nn.Flatten(), nn.Linear(8 * w, 2 * w), nn.GELU(), nn.Linear(2 * w, 1),
        )

    def log_metres(self, z: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        """(N,) log(1 + metres), the quantity trained (relative errors: 0.2 m matters at 0.5 m, not at 6 m)."""
        if g.ndim == 3 and z.ndim == 4 and g.shape == z.shape[1:]:
            g = g.unsqueeze(0).expand_as(z)
        if z.shape != g.shape or z.ndim != 4 or z.shape[1] != self.cfg.channels:
            raise RequestError(f"goal distance needs (N, {self.cfg.channels}, 16, 16) views and goals, got "
                               f"{tuple(z.shape)} and {tuple(g.shape)}")
        weight = self.body[0].weight
        x = torch.cat([z, g, z - g], dim=1).to(weight)
        return self.body(x).squeeze(1).float()

    def forward(self, z: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        return torch.expm1(F.softplus(self.log_metres(z, g)))

    def save(self, path: str | Path, training: dict | None = None) -> Path:
        return save_checkpoint(path, self, {"kind": KIND, "distance": asdict(self.cfg), "training": training or {}})


def load_goal_distance(path: str | Path | None = None, representation: str | None = None) -> GoalDistance:
    """The goal distance at `path` (default: the embedded one), checked against its config and, when given,
    against the world model's representation name."""
    path = Path(path) if path else DEFAULT_GOAL_DISTANCE
    _, config = read_checkpoint(path)
    if config.get("kind") != KIND:
        raise CheckpointError(f"{path}: not a goal-distance checkpoint (kind={config.get('kind')!r}, "
                              f"expected {KIND!r})")
    try:
        cfg = DistanceConfig(**config["distance"])
    except (KeyError, TypeError) as error:
        raise CheckpointError(f"{path}: bad goal-distance config: {error}") from None
    if representation is not None and cfg.representation != representation:
        raise CheckpointError(f"{path}: trained on representation {cfg.representation!r}, "
                              f"the world model uses {representation!r}")
    model = GoalDistance(cfg)
    load_into(model, path)
    return model.eval().requires_grad_(False)

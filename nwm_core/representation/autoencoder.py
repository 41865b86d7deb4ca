"""`ae`: the project's own small convolutional autoencoder, 64 x 64 x 3 <-> C x 16 x 16.

Small C keeps the world model's input and output projections cheap and its flow-matching
target low-dimensional; its weights ship in `nwm_core/weights/` so nothing downloads.
"""

from __future__ import annotations

import copy
from pathlib import Path

import torch
from torch import nn

from nwm_core.checkpoint import load_into, read_checkpoint
from nwm_core.errors import CheckpointError
from nwm_core.representation.base import Representation

BUILTIN_WEIGHTS = Path(__file__).resolve().parents[1] / "weights" / "ae"


class ResidualBlock(nn.Module):
    def __init__(self, width: int):
        super().__init__()
        self.body = nn.Sequential(
            nn.GroupNorm(8, width), nn.GELU(), nn.Conv2d(width, width, 3, padding=1),
            nn.GroupNorm(8, width), nn.GELU(), nn.Conv2d(width, width, 3, padding=1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


class ConvAutoencoder(nn.Module):
    """Two stride-2 stages down (64 -> 16) and two nearest-upsample stages up, residual blocks between."""

    def __init__(self, channels: int = 12, width: int = 64):
        super().__init__()
        wide = width * 3 // 2
        self.encoder = nn.Sequential(
            nn.Conv2d(3, width // 2, 3, padding=1), nn.GELU(),
            nn.Conv2d(width // 2, width, 4, stride=2, padding=1), ResidualBlock(width),
            nn.Conv2d(width, wide, 4, stride=2, padding=1), ResidualBlock(wide),
            nn.GroupNorm(8, wide), nn.GELU(), nn.Conv2d(wide, channels, 1),
        )
        self.decoder = nn.Sequential(
            nn.Conv2d(channels, wide, 3, padding=1), ResidualBlock(wide),
            nn.Upsample(scale_factor=2), nn.Conv2d(wide, width, 3, padding=1), ResidualBlock(width),
            nn.Upsample(scale_factor=2), nn.Conv2d(width, width // 2, 3, padding=1), nn.GELU(),
            nn.Conv2d(width // 2, 3, 3, padding=1), nn.Sigmoid(),
        )

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.encoder(images))


class AutoencoderRepresentation(Representation):
    """A trained `ConvAutoencoder`, frozen, with the latent statistics recorded at training time."""

    name = "ae"
    image_size = 64

    def __init__(self, model: ConvAutoencoder, latent_mean: torch.Tensor, latent_std: torch.Tensor):
        self.channels = model.encoder[-1].out_channels
        super().__init__(latent_mean, latent_std)
        self.model = model.eval().requires_grad_(False)
        self.decoder = self.model.decoder  # serving_copy swaps in its own

    def serving_copy(self, dtype: torch.dtype) -> AutoencoderRepresentation:
        """A copy that decodes with a `dtype`, channels-last copy of the decoder: oneDNN's convolutions run
        channels-last without reordering each layer's input, and bfloat16 on AMX (120 frames on one core:
        405 ms float32, 165 ms channels-last, 87 ms bfloat16 channels-last). The encoder is shared."""
        serving = copy.copy(self)
        serving.decoder = copy.deepcopy(self.model.decoder).to(dtype=dtype, memory_format=torch.channels_last)
        return serving

    def _encode_raw(self, images: torch.Tensor) -> torch.Tensor:
        return self.model.encoder(images)

    def _decode_raw(self, latents: torch.Tensor) -> torch.Tensor:
        if self.decoder is self.model.decoder:  # training and evaluation: the float32 decoder as trained
            return self.decoder(latents)
        dtype = self.decoder[0].weight.dtype
        return self.decoder(latents.to(dtype).contiguous(memory_format=torch.channels_last)).float()


def load_autoencoder(path: str | Path = BUILTIN_WEIGHTS) -> AutoencoderRepresentation:
    """The `ae` checkpoint at `path` (default: the committed weights) as a representation."""
    _, config = read_checkpoint(path)
    try:
        model = ConvAutoencoder(channels=int(config["channels"]), width=int(config["width"]))
        mean, std = torch.tensor(config["latent_mean"]), torch.tensor(config["latent_std"])
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(f"{path}: not an `ae` checkpoint (config lacks {error})") from None
    load_into(model, path)
    return AutoencoderRepresentation(model, mean, std)

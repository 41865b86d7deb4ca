"""`pixel`: weights-free space-to-depth of a 64 x 64 frame into 48 x 16 x 16, exactly invertible."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from nwm_core.representation.base import LATENT_GRID, Representation


class PixelRepresentation(Representation):
    """Each 4 x 4 x 3 pixel block becomes one 48-channel token.

    Normalisation is fixed (mean 0.5, std 0.5 per channel: [0, 1] -> [-1, 1]) rather than
    fitted, so the map stays data-independent and a uint8 64 x 64 frame round-trips exactly.
    """

    name = "pixel"
    image_size = 64
    factor = image_size // LATENT_GRID
    channels = 3 * factor * factor

    def __init__(self):
        super().__init__(torch.full((self.channels,), 0.5), torch.full((self.channels,), 0.5))

    def _encode_raw(self, images: torch.Tensor) -> torch.Tensor:
        return F.pixel_unshuffle(images, self.factor)

    def _decode_raw(self, latents: torch.Tensor) -> torch.Tensor:
        return F.pixel_shuffle(latents, self.factor)

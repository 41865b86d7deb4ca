"""The frozen visual representation interface: uint8 camera frames <-> normalised C x 16 x 16 latents.

Every representation owns its input preparation (any camera frame is centre-cropped to a
square of its shorter side, then area-resized to `image_size`) and its per-channel latent
statistics, so the world model always sees zero-mean, unit-variance channels whatever the
encoder. `decode` inverts both and returns frames at `image_size`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import cv2
import numpy as np
import torch

from nwm_core.errors import RequestError

LATENT_GRID = 16  # every representation yields a 16 x 16 token grid


def centre_square(images: np.ndarray, size: int) -> np.ndarray:
    """(N, size, size, 3) uint8: the central square of each frame, area-resized.

    Cropping (not stretching) keeps the geometry undistorted; e.g. a 160 x 120 go_stanford
    frame keeps its central 120 x 120.
    """
    images = np.asarray(images)
    if images.dtype != np.uint8 or images.ndim != 4 or images.shape[-1] != 3:
        raise RequestError(f"images must be uint8 (N, H, W, 3), got {images.dtype} {images.shape}")
    height, width = images.shape[1:3]
    side = min(height, width)
    top, left = (height - side) // 2, (width - side) // 2
    square = images[:, top : top + side, left : left + side]
    if side == size:
        return np.ascontiguousarray(square)
    interpolation = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    return np.stack([cv2.resize(image, (size, size), interpolation=interpolation) for image in square])


def to_unit_tensor(images: np.ndarray) -> torch.Tensor:
    """(N, 3, H, W) float32 in [0, 1] from uint8 (N, H, W, 3)."""
    return torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255.0


def to_uint8_images(tensor: torch.Tensor) -> np.ndarray:
    """uint8 (N, H, W, 3) from (N, 3, H, W) floats in [0, 1], rounded and clipped."""
    return (tensor.clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 2, 3, 1).cpu().numpy()


class Representation(ABC):
    """A frozen image <-> latent map with its latent normalisation.

    Subclasses implement `_encode_raw` / `_decode_raw` on prepared (N, 3, S, S) [0, 1]
    tensors; this class adds preparation and normalisation by `latent_mean`/`latent_std` (C,).
    """

    name: str
    channels: int
    image_size: int

    def __init__(self, latent_mean: torch.Tensor, latent_std: torch.Tensor):
        if latent_mean.shape != (self.channels,) or latent_std.shape != (self.channels,):
            raise ValueError(f"{self.name}: latent statistics must have shape ({self.channels},)")
        self.latent_mean = latent_mean.float().view(1, -1, 1, 1)
        self.latent_std = latent_std.float().view(1, -1, 1, 1)

    @abstractmethod
    def _encode_raw(self, images: torch.Tensor) -> torch.Tensor: ...

    @abstractmethod
    def _decode_raw(self, latents: torch.Tensor) -> torch.Tensor: ...

    @torch.no_grad()
    def encode(self, images: np.ndarray) -> torch.Tensor:
        """Normalised latents (N, C, 16, 16) float32 of uint8 frames (N, H, W, 3) of any size."""
        raw = self._encode_raw(to_unit_tensor(centre_square(images, self.image_size)))
        return (raw - self.latent_mean) / self.latent_std

    def serving_copy(self, dtype: torch.dtype) -> Representation:
        """This representation with its decoding in `dtype`, for a server that decodes frames at the rate its
        `dtype` model predicts them. Encoding and every latent stay float32. Here: itself (nothing to cast);
        representations with a decoder network override it."""
        return self

    @torch.no_grad()
    def decode(self, latents: torch.Tensor) -> np.ndarray:
        """uint8 frames (N, image_size, image_size, 3) of normalised latents (N, C, 16, 16)."""
        expected = (self.channels, LATENT_GRID, LATENT_GRID)
        if latents.ndim != 4 or tuple(latents.shape[1:]) != expected:
            raise RequestError(f"{self.name}: latents must have shape (N, {', '.join(map(str, expected))}), "
                               f"got {tuple(latents.shape)}")
        return to_uint8_images(self._decode_raw(latents.float() * self.latent_std + self.latent_mean))

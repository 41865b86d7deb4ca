"""Adapters for the paper's frozen encoders, loaded from a local `transformers` folder (never downloaded).

- DINOv2 with registers, RAE-B style: 224 px input (16 x 16 patches of 14 px), the CLS and
  register tokens dropped, the model's affine final LayerNorm replaced by a non-affine one
  applied to the last block's output: 768 x 16 x 16 for the base model.
- V-JEPA 2: the frame repeated to fill one tubelet, `crop_size` input (16 x 16 patches),
  the encoder's last hidden state (the predictor is skipped).

Both are encoders only: `decode` needs a trained pixel decoder, which these checkpoints do
not contain, and says so. Latent statistics come from `nwm_latent_stats.json` in the folder
({"mean": [...], "std": [...]}, one value per channel); without it they are the identity,
which suits DINOv2's per-token LayerNorm output.
"""

from __future__ import annotations

import json
from abc import abstractmethod
from pathlib import Path

import torch
import torch.nn.functional as F

from nwm_core.errors import CheckpointError, RequestError
from nwm_core.representation.base import LATENT_GRID, Representation

STATS_FILE = "nwm_latent_stats.json"
TRANSFORMERS_PIN = "transformers==5.23.0"
IMAGENET_MEAN = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
IMAGENET_STD = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)


def _transformers():
    try:
        import transformers
    except ImportError:
        raise CheckpointError(f"pretrained encoders need the optional package {TRANSFORMERS_PIN}: "
                              f"pip install {TRANSFORMERS_PIN}") from None
    return transformers


def _latent_statistics(folder: Path, channels: int) -> tuple[torch.Tensor, torch.Tensor]:
    path = folder / STATS_FILE
    if not path.is_file():
        return torch.zeros(channels), torch.ones(channels)
    try:
        stats = json.loads(path.read_text())
        mean, std = torch.tensor(stats["mean"], dtype=torch.float32), torch.tensor(stats["std"], dtype=torch.float32)
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
        raise CheckpointError(f"{path}: expected {{'mean': [...], 'std': [...]}}: {error}") from None
    if mean.shape != (channels,) or std.shape != (channels,) or (std <= 0).any():
        raise CheckpointError(f"{path}: need {channels} means and {channels} positive stds")
    return mean, std


class PretrainedEncoder(Representation):
    """A frozen `transformers` vision encoder whose patch tokens form the 16 x 16 latent grid."""

    def __init__(self, name: str, model: torch.nn.Module, image_size: int, channels: int, folder: Path):
        self.name, self.image_size, self.channels = name, image_size, channels
        self.model = model.eval().requires_grad_(False)
        super().__init__(*_latent_statistics(folder, channels))

    @abstractmethod
    def _tokens(self, images: torch.Tensor) -> torch.Tensor:
        """(N, 256, C) patch tokens of ImageNet-normalised images."""

    def _encode_raw(self, images: torch.Tensor) -> torch.Tensor:
        tokens = self._tokens((images - IMAGENET_MEAN) / IMAGENET_STD)
        return tokens.transpose(1, 2).reshape(len(images), self.channels, LATENT_GRID, LATENT_GRID)

    def _decode_raw(self, latents: torch.Tensor) -> torch.Tensor:
        raise RequestError(f"{self.name}: this encoder has no pixel decoder; use its latents for scoring, "
                           "or the `ae`/`pixel` representation to see frames")


class Dinov2Registers(PretrainedEncoder):
    def _tokens(self, images: torch.Tensor) -> torch.Tensor:
        hidden = self.model(pixel_values=images, output_hidden_states=True).hidden_states[-1]
        patches = hidden[:, 1 + self.model.config.num_register_tokens :]  # drop CLS and registers
        return F.layer_norm(patches, (self.channels,), eps=self.model.config.layer_norm_eps)  # non-affine final norm


class VJepa2(PretrainedEncoder):
    def _tokens(self, images: torch.Tensor) -> torch.Tensor:
        clip = images.unsqueeze(1).expand(-1, self.model.config.tubelet_size, -1, -1, -1)  # one tubelet
        return self.model(pixel_values_videos=clip, skip_predictor=True).last_hidden_state


def load_pretrained(folder: str | Path) -> PretrainedEncoder:
    """A DINOv2-with-registers or V-JEPA 2 encoder from a local `save_pretrained` folder."""
    folder = Path(folder)
    transformers = _transformers()
    try:
        config = transformers.AutoConfig.from_pretrained(folder, local_files_only=True)
    except (OSError, ValueError) as error:
        raise CheckpointError(f"{folder}: not a transformers model folder: {error}") from None
    if config.model_type == "dinov2_with_registers":
        cls, model_class, image_size = (Dinov2Registers, transformers.Dinov2WithRegistersModel,
                                        LATENT_GRID * config.patch_size)
    elif config.model_type == "vjepa2":
        cls, model_class, image_size = VJepa2, transformers.VJEPA2Model, config.crop_size
    else:
        raise CheckpointError(f"{folder}: model type '{config.model_type}' is not supported "
                              "(use dinov2_with_registers or vjepa2)")
    if image_size != LATENT_GRID * config.patch_size:
        raise CheckpointError(f"{folder}: crop_size {image_size} / patch_size {config.patch_size} "
                              f"is not a {LATENT_GRID} x {LATENT_GRID} grid")
    try:
        model = model_class.from_pretrained(folder, local_files_only=True)
    except (OSError, ValueError) as error:
        raise CheckpointError(f"{folder}: could not load the {config.model_type} weights: {error}") from None
    return cls(config.model_type, model, image_size, config.hidden_size, folder)

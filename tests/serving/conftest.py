"""The serving tests' model: tiny, on the pixel representation, every weight perturbed."""

import numpy as np
import pytest
import torch

from nwm_core.model import ModelConfig, WorldModel
from nwm_core.representation import load_representation
from nwm_core.trained_model import TrainedModel

HISTORY = 3


@pytest.fixture(scope="module")
def trained() -> TrainedModel:
    """A tiny model on the pixel representation with every weight perturbed (no zero-initialised gate hides a path)."""
    torch.manual_seed(0)
    representation = load_representation("pixel")
    model = WorldModel(ModelConfig.preset("tiny", latent_channels=representation.channels)).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    serving = {"history_frames": HISTORY, "euler_steps": 2, "action_prior": "go_stanford"}
    return TrainedModel(model, representation, "pixel", serving)


def frames(count: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (count, 64, 64, 3), dtype=np.uint8)


def actions(n: int = 5, steps: int = 4) -> np.ndarray:
    return (np.random.default_rng(1).normal(size=(n, steps, 3)) * 0.1).astype(np.float32)

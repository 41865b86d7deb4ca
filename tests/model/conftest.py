"""Tiny models with every weight perturbed, so no path hides behind a zero-initialised gate."""

import pytest
import torch

from nwm_core.model import MIXERS, ModelConfig, WorldModel

C = 8  # latent channels: small keeps the tests fast; the grid stays 16 x 16


def make_model(mixer: str, seed: int = 0, **overrides) -> WorldModel:
    torch.manual_seed(seed)
    model = WorldModel(ModelConfig.preset("tiny", mixer=mixer, latent_channels=C, **overrides)).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    return model


def latents(*shape, seed: int = 0) -> torch.Tensor:
    return torch.randn(*shape, C, 16, 16, generator=torch.Generator().manual_seed(seed))


def queries(n: int, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    return (latents(n, seed=seed), torch.rand(n, generator=g), torch.randn(n, 3, generator=g),
            0.25 + 2 * torch.rand(n, generator=g))


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny ops are faster on one thread, and stay fast when other jobs share the cores."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module", params=[*MIXERS, "cached_linear+yaw_warp"])
def model(request) -> WorldModel:
    """Every mixer, and the action-warped anchor on the default mixer."""
    mixer, _, anchor = request.param.partition("+")
    return make_model(mixer, anchor=anchor or "last")

"""Outputs of a seeded model through every path the camera's field of view enters, with no field of view given.

`tests/model/data/camera_default.safetensors` holds them as computed by the code before the camera model existed
(commit 1a388e4): that commit's `nwm_core` was unpacked with `git archive 1a388e4 nwm_core` into a folder put
first on sys.path (ahead of the editable install's finder), and this file run as

    .venv/bin/python tests/model/camera_golden.py tests/model/data/camera_default

and `test_world.py` requires today's code to give the same bits when no field of view is passed: every checkpoint
and caller that never names a camera behaves exactly as before.
"""

from __future__ import annotations

import sys

import torch

from nwm_core.flow import flow_matching_loss, rollout, sample
from nwm_core.model import ModelConfig, WorldModel

CONFIG = dict(latent_channels=4, width=32, depth=2, heads=2, context_depth=1, head_width=32, head_depth=1,
              head_heads=2, fourier_features=8, anchor="yaw_warp", prediction="warp_residual",
              anchor_ranges=(1.5, 3.0))


def seeded_model() -> WorldModel:
    """A small model whose every weight is drawn from one seed (the zero-initialised gates included)."""
    model = WorldModel(ModelConfig(**CONFIG))
    generator = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.copy_(torch.randn(parameter.shape, generator=generator) * 0.2)
    return model.eval()


def outputs() -> dict[str, torch.Tensor]:
    model = seeded_model()
    g = torch.Generator().manual_seed(3)
    history = torch.randn(2, 3, 4, 16, 16, generator=g)
    n = 5
    x_t, t = torch.randn(n, 4, 16, 16, generator=g), torch.rand(n, generator=g)
    action = torch.tensor([[0.5, 0.1, 0.6], [0.3, -0.2, -0.9], [0.0, 0.0, 0.0], [1.0, 0.0, 0.2], [0.2, 0.3, 1.2]])
    horizon = torch.tensor([1.0, 2.0, 0.5, 1.5, 2.0])
    with torch.no_grad():
        cache = model.build_cache(history[:1])
        out = {"velocity": model.velocity(x_t, t, action, horizon, cache),
               "velocity_uncached": model.velocity_uncached(x_t, t, action, horizon, history[:1]),
               "origin": model.origin(history[0, -1:], action),
               "hide_unseen": model.hide_unseen(x_t, action[:, 2]),
               "sample": sample(model, cache, action, horizon, 2, torch.Generator().manual_seed(1), hide_unseen=True),
               "rollout": rollout(model, cache, action[:, None].expand(-1, 2, -1) / 2, 0.25, 1,
                                  torch.Generator().manual_seed(2), hide_unseen=True)}
        for balance in (False, True):
            out[f"loss_balance_{balance}"] = flow_matching_loss(
                model, x_t[:2], history, action[:2], horizon[:2], torch.Generator().manual_seed(4),
                unseen_weight=0.2, balance_turns=balance)[None]
    return out


if __name__ == "__main__":
    from safetensors.torch import save_file

    save_file({k: v.contiguous() for k, v in outputs().items()}, sys.argv[1] + ".safetensors")

"""Conditional flow matching in latent space and its Euler sampler.

    z_t = (1 - t) z0 + t e        v* = e - z0        L = E || v(z_t, c) - v* ||^2

Sampling integrates from t = 1 (noise) to t = 0 (data): z <- z - dt v(z, t). z0 is the target
latent less `model.origin` (0, or the last latent turned by the action), which the sampler adds
back to what it integrated. The history
cache is an argument: nothing history-related is built inside the loop, and it carries the history's
camera (`HistoryCache.fov_degrees`), which every warp of the sample reads. A rollout chains
samples of one step each, feeding every predicted latent back into the cache.
`hide_unseen` (a serving choice, `trained_model.SERVING_DEFAULTS`) sets the columns the
action's turn brings into view to the latents' mean (`WorldModel.hide_unseen`).
"""

from __future__ import annotations

import copy
import threading

import torch
import torch.nn.functional as F

from nwm_core.cache import HistoryCache
from nwm_core.errors import Interrupted
from nwm_core.ops.warp import seen_fraction


def flow_matching_loss(
    model,
    z0: torch.Tensor,
    history: torch.Tensor,
    action: torch.Tensor,
    horizon: torch.Tensor,
    generator: torch.Generator | None = None,
    repa_target: torch.Tensor | None = None,
    repa_weight: float = 0.5,
    unseen_weight: float = 1.0,
    balance_turns: bool = False,
    t1_share: float = 0.0,
    fov_degrees: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean velocity error on z0 (B, C, G, G) given history (B, H, C, G, G), action (B, 3), horizon (B,).

    With `repa_target` (B, repa_dim, G, G), the normalised clean visual feature, the iREPA
    alignment 1 - cos(projection, target) per token is added with `repa_weight`.
    `unseen_weight` < 1 weighs the columns the action's turn brings into view that much less (boundary
    columns in proportion): what the history never showed is a guess, hidden at serving, and at a large
    turn it would otherwise be most of the loss of the few columns that the action decides.
    `balance_turns` normalises each sample by its own column weight, not the batch's, so a large turn's few
    seen columns count as much as a straight sample's whole view.
    `t1_share` of the samples (each drawn with that chance) are taken at t = 1, pure noise: the only time a
    one-step Euler sampler ever asks about, where the velocity error is the error of the served latent itself.
    `fov_degrees` (B,): each sample's camera after the representation's crop (None: the model's configured one).
    """
    z0 = z0 - model.origin(history[:, -1], action, fov_degrees)
    noise = torch.randn(z0.shape, generator=generator, device=z0.device, dtype=z0.dtype)
    t = torch.rand(z0.shape[0], generator=generator, device=z0.device, dtype=z0.dtype)
    if t1_share > 0:  # drawn only then, so a run without it keeps its noise stream
        at_noise = torch.rand(z0.shape[0], generator=generator, device=z0.device) < t1_share
        t = torch.where(at_noise, torch.ones_like(t), t)
    z_t = (1 - t[:, None, None, None]) * z0 + t[:, None, None, None] * noise
    cache = model.build_cache(history, fov_degrees)
    if repa_target is None:
        v = model.velocity(z_t, t, action, horizon, cache)
        return _velocity_error(model, v, noise - z0, action, unseen_weight, balance_turns, cache.fov_degrees)
    v, projection = model.velocity(z_t, t, action, horizon, cache, return_repa=True)
    alignment = 1 - F.cosine_similarity(projection, repa_target, dim=1).mean()
    return (_velocity_error(model, v, noise - z0, action, unseen_weight, balance_turns, cache.fov_degrees)
            + repa_weight * alignment)


def _velocity_error(model, v: torch.Tensor, target: torch.Tensor, action: torch.Tensor, unseen_weight: float,
                    balance_turns: bool, fov_degrees: torch.Tensor | None = None):
    """Mean squared error over (B, C, G, G); a column weighs 1 where seen before the turn, `unseen_weight` where new."""
    if unseen_weight == 1.0:
        return F.mse_loss(v, target)
    seen = seen_fraction(action[:, 2], model.cfg.grid, model.camera_fov(fov_degrees)).to(v.dtype)  # (B, G)
    weight = (seen + unseen_weight * (1 - seen))[:, None, None, :]  # (B, 1, 1, G)
    error = (v - target).square() * weight
    if balance_turns:  # each sample's weighted mean, then the batch's
        return (error.mean(dim=(1, 2, 3)) / weight.mean(dim=(1, 2, 3))).mean()
    return error.mean() / weight.mean()


@torch.no_grad()
def sample(
    model,
    cache: HistoryCache,
    action: torch.Tensor,
    horizon: torch.Tensor,
    steps: int,
    generator: torch.Generator | None = None,
    shared_noise: bool = False,
    hide_unseen: bool = False,
    stop: threading.Event | None = None,
) -> torch.Tensor:
    """Euler from noise at t = 1 to a latent at t = 0 for N = len(action) candidates -> (N, C, G, G).

    `shared_noise` starts every candidate from the same noise, so their predictions differ by the action
    alone and a candidate's result does not depend on its row or on the others in the batch.
    `stop`, once set, ends the call before its next Euler step (`Interrupted`): a server shutting down
    does not wait out a request of many candidates and steps.
    """
    cfg = model.cfg
    n = action.shape[0]
    x = torch.randn((1 if shared_noise else n, cfg.latent_channels, cfg.grid, cfg.grid), generator=generator,
                    device=action.device).expand(n, -1, -1, -1).contiguous()
    dt = 1.0 / steps
    for i in range(steps):
        if stop is not None and stop.is_set():
            raise Interrupted(f"stopped after {i} of {steps} Euler steps: shutting down")
        t = torch.full((n,), 1.0 - i * dt, device=action.device)
        x = x - dt * model.velocity(x, t, action, horizon, cache)
    x = x + model.origin(cache.last, action, cache.fov_degrees)
    return model.hide_unseen(x, action[:, 2], cache.fov_degrees) if hide_unseen else x


@torch.no_grad()
def rollout(
    model,
    cache: HistoryCache,
    step_actions: torch.Tensor,
    step_seconds: float,
    euler_steps: int,
    generator: torch.Generator | None = None,
    shared_noise: bool = False,
    hide_unseen: bool = False,
    stop: threading.Event | None = None,
) -> torch.Tensor:
    """Latents (N, C, G, G) after every step of `step_actions` (N, S, 3), one sample per step (see `sample`).

    `cache` holds one history shared by all N rows (batch 1: each row reads a stride-0 fork of
    it) or one history per row (batch N); either way it is left as it was. `hide_unseen` applies to
    the endpoint, over the whole turn from the last real frame (the history the model reads stays whole).
    """
    n, steps, _ = step_actions.shape
    rows = cache.fork(n) if cache.batch == 1 else copy.copy(cache)  # append rebinds, never writes in place
    horizon = torch.full((n,), step_seconds, device=step_actions.device)
    for k in range(steps):
        latent = sample(model, rows, step_actions[:, k], horizon, euler_steps, generator, shared_noise, stop=stop)
        if k + 1 < steps:  # the last prediction is the endpoint; nothing reads past it
            rows.append(latent)
    return model.hide_unseen(latent, step_actions[..., 2].sum(1), rows.fov_degrees) if hide_unseen else latent

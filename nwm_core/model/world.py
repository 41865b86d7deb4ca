"""WorldModel: the CDiT backbone with a context stream, a target stream and a DDT head.

    history (B, H, C, 16, 16) --embed--> context blocks, per frame --> ctx (B, H, P, D)
        each history-reading mixer turns ctx into per-frame products -> HistoryCache
    x_t (N, C, 16, 16) + anchor(last history frame) --> target blocks (adaLN on c) --> z
    c = fuse(a, tau, t)                                 DDT head(x_t | z + c) --> v

The anchor is where the action meets the picture. Through adaLN alone the action is one
global vector, and moving content sideways must then be assembled from local 8 x 8 window
moves: a tiny model learns to ignore it (left and right predict alike). With
`anchor="yaw_warp"` the anchor is the last frame's embedding turned by the action's dtheta
(`ops.warp`: columns resampled through the pinhole geometry), and the columns the turn
brings into view get a learned `unseen` embedding; every candidate starts from its own view.
With `prediction="warp_residual"` the same warp moves to the output too: the flow generates
z - origin, where the origin is the last latent itself turned by dtheta (new columns 0, the
latents' mean), so what the picture already shows survives the turn sharply and the network
spends itself on what moving forward and the newly seen columns change.
`anchor_ranges` adds the move to the anchor: for each assumed range the last frame's embedding is
warped by the whole action (`ops.warp.pose_warp_matrix`) and enters through its own projection, so
each token sees where its content would come from if it were that far away, and the network picks
per token. The projections start at zero: a model grown from one without them starts as it was.

The camera's horizontal field of view places every warp and unseen column: `ModelConfig.fov_degrees` unless
the cache was built with a (B,) field of view per history (`build_cache(history, fov_degrees)`), each
history's own camera after the representation's centre crop; a model trained on one camera then warps
another camera's frames by that camera's columns.

The context stream sees no action, horizon or flow time, so everything computed from the
history is reused by all candidates, Euler steps and horizons. It never mixes frames
either: each frame's per-layer products depend on that frame alone, so sliding the window
computes one frame. Temporal order enters through the anchor (the action is relative to the
last frame, whose embedding is added to every target token) and, in balanced_gdn, through
the ordered scan; Global-Softmax and Cached-Linear read the older frames as a set.
"""

from __future__ import annotations

import torch
from torch import nn

from nwm_core.cache import HistoryCache, check_fov
from nwm_core.errors import RequestError
from nwm_core.model.blocks import AdaBlock, ContextBlock, DDTHead, target_block
from nwm_core.model.config import ModelConfig
from nwm_core.model.embed import ConditionEmbed, sincos_2d
from nwm_core.model.layers import Linear
from nwm_core.model.mixers import GatedDeltaNet, HistoryMixer
from nwm_core.ops.warp import pose_warp_matrix, seen_fraction, yaw_warp, yaw_warp_latent, yaw_warp_matrix


def _init_linear(module: nn.Module) -> None:
    if isinstance(module, nn.Linear):
        nn.init.xavier_uniform_(module.weight)
        nn.init.zeros_(module.bias)


class WorldModel(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        dim = cfg.width
        self.embed = Linear(cfg.latent_channels, dim)  # shared by both streams: one latent space
        self.anchor = Linear(cfg.latent_channels, dim)
        self.unseen = nn.Parameter(torch.zeros(dim)) if cfg.anchor == "yaw_warp" else None
        self.range_anchors = nn.ModuleList(Linear(dim, dim) for _ in cfg.anchor_ranges)
        self.register_buffer("pos", sincos_2d(cfg.grid, dim), persistent=False)
        self.register_buffer("head_pos", sincos_2d(cfg.grid, cfg.head_width), persistent=False)
        self.cond = ConditionEmbed(dim, cfg.fourier_features, cfg.fourier_scale)
        self.context_blocks = nn.ModuleList(ContextBlock(dim, cfg.heads, cfg.mlp_ratio)
                                            for _ in range(cfg.context_depth))
        self.blocks = nn.ModuleList(target_block(cfg, s, c) for s, c in cfg.schedule())
        self.norm = nn.LayerNorm(dim)
        self.head = DDTHead(cfg)
        self.repa = nn.Conv2d(dim, cfg.repa_dim, 3, padding=1) if cfg.repa_dim else None
        self.repa_block = cfg.depth // 2 if cfg.repa_block is None else cfg.repa_block
        self.cache_builds = 0  # incremented by build_cache; lets callers prove one build per planning call
        self.compiled_queries = None  # a serving copy's `serving.compiled.CompiledQueries`, which cached queries use
        self._reset_parameters()

    def _reset_parameters(self) -> None:
        zero_init = [m for m in self.modules() if isinstance(m, (AdaBlock, DDTHead))]
        self.apply(_init_linear)
        for module in zero_init:  # re-zero what xavier overwrote: adaLN-Zero and the output layer
            nn.init.zeros_(module.ada[1].weight)
            nn.init.zeros_(module.ada[1].bias)
        nn.init.zeros_(self.head.out.weight)
        nn.init.zeros_(self.head.out.bias)
        for project in self.range_anchors:
            nn.init.zeros_(project.weight)
            nn.init.zeros_(project.bias)
        for _, _, mixer in self.history_mixers():
            if isinstance(mixer, GatedDeltaNet):
                nn.init.constant_(mixer.alpha.bias, 3.0)  # GDN retention starts near 1

    # -- history ---------------------------------------------------------------------------

    @property
    def dtype(self) -> torch.dtype:
        """The weights' dtype: float32, or bfloat16 for a serving copy (`model.precision`)."""
        return self.embed.weight.dtype

    def as_tokens(self, latents: torch.Tensor) -> torch.Tensor:
        """(..., C, G, G) -> (..., P, C) row-major tokens, in the weights' dtype."""
        return latents.flatten(-2).transpose(-1, -2).to(self.dtype)

    def context(self, history: torch.Tensor) -> torch.Tensor:
        """history (B, H, C, G, G) -> ctx (B, H, P, D); frames are processed independently."""
        batch, frames = history.shape[:2]
        x = self.embed(self.as_tokens(history.flatten(0, 1))) + self.pos
        for block in self.context_blocks:
            x = block(x)
        return x.unflatten(0, (batch, frames))

    def history_mixers(self):
        """(block index, mixer index, mixer) for every mixer that reads history."""
        for i, block in enumerate(self.blocks):
            for j, mixer in enumerate(block.mixers):
                if isinstance(mixer, HistoryMixer):
                    yield i, j, mixer

    def anchor_tokens(self, last: torch.Tensor) -> torch.Tensor:
        """The last frame's embedding (B, P, D), as the cache keeps it: no action yet."""
        return self.anchor(self.as_tokens(last))

    def camera_fov(self, fov_degrees: torch.Tensor | None) -> float | torch.Tensor:
        """The field of view the warps use: the (B,) one given, else the configured camera's."""
        return self.cfg.fov_degrees if fov_degrees is None else fov_degrees

    def query_anchor(self, anchor: torch.Tensor, action: torch.Tensor,
                     fov_degrees: torch.Tensor | None = None) -> torch.Tensor:
        """The anchor each of the N candidates reads: (B, P, D) -> (B or N, P, D); fov (B,) or None."""
        if self.unseen is None:
            return anchor
        grid, fov = self.cfg.grid, self.camera_fov(fov_degrees)
        matrix = yaw_warp_matrix(action[:, 2], grid, fov)  # (N, G, G)
        seen = matrix.sum(-1)[:, None, :].expand(-1, grid, -1).flatten(1)  # (N, P): 1 where the old view reaches
        turned = yaw_warp(anchor, matrix, grid) + (1 - seen)[..., None].to(anchor.dtype) * self.unseen
        for range_m, project in zip(self.cfg.anchor_ranges, self.range_anchors):
            moved = pose_warp_matrix(action, grid, fov, range_m)  # (N, G, G)
            turned = turned + project(yaw_warp(anchor, moved, grid))
        return turned

    def origin(self, last: torch.Tensor, action: torch.Tensor, fov_degrees: torch.Tensor | None = None) -> torch.Tensor:
        """What the flow's samples are offsets from, for last latents (B, C, G, G) and N actions (fov (B,) or None).

        0 for `prediction="latent"`; the last latent turned by each action's dtheta, (N, C, G, G),
        for "warp_residual". `flow` subtracts it from training targets and adds it to samples.
        """
        if self.cfg.prediction == "latent":
            return torch.zeros((), dtype=last.dtype, device=last.device)
        matrix = yaw_warp_matrix(action[:, 2], self.cfg.grid, self.camera_fov(fov_degrees))
        return yaw_warp_latent(last, matrix)

    def hide_unseen(self, latent: torch.Tensor, dtheta: torch.Tensor,
                    fov_degrees: torch.Tensor | None = None) -> torch.Tensor:
        """Predicted latents (N, C, G, G) with the columns a turn by dtheta (N,) brings into view set to 0, the
        latents' mean (boundary columns scaled by how much of them was seen).

        What the history never showed the model can only guess from what it did show, and that guess looks
        like the familiar view: next to the mirrored turn's truth, whose new columns are familiar content, it
        reads as the wrong turn (docs/results/ablations/ceiling.md). The mean is equally far from every truth.
        """
        seen = seen_fraction(dtheta, self.cfg.grid, self.camera_fov(fov_degrees))  # (N, G)
        return latent * seen[:, None, None, :].to(latent.dtype)

    def build_cache(self, history: torch.Tensor, fov_degrees: torch.Tensor | None = None) -> HistoryCache:
        """Everything the target stream needs from `history` (B, H, C, G, G). Takes no a, tau or t.

        `fov_degrees` (B,) or (1,): the horizontal field of view each history's frames see across (None: the
        configured camera's); it travels with the cache, as the history's camera does."""
        self.check_latents(history, 5, "history")
        self.cache_builds += 1
        return HistoryCache.build(self, history, fov_degrees)

    # -- queries ---------------------------------------------------------------------------

    def velocity(self, x_t, t, action, horizon, cache: HistoryCache, return_repa: bool = False):
        """v(x_t | history, a, tau, t) for N queries; a cache of batch 1 broadcasts over N."""
        self._check_query(x_t, t, action, horizon, cache.batch)
        forward = self.compiled_queries or self._forward
        return forward(x_t, t, action, horizon, cache.anchor, states=cache.states, return_repa=return_repa,
                       fov_degrees=cache.fov_degrees)

    def velocity_uncached(self, x_t, t, action, horizon, history, return_repa: bool = False,
                          fov_degrees: torch.Tensor | None = None):
        """The same function with the history recomputed inside every layer (the cache's reference)."""
        self.check_latents(history, 5, "history")
        self._check_query(x_t, t, action, horizon, history.shape[0])
        anchor = self.anchor_tokens(history[:, -1])
        fov_degrees = check_fov(fov_degrees, history.shape[0])
        return self._forward(x_t, t, action, horizon, anchor, ctx=self.context(history), return_repa=return_repa,
                             fov_degrees=fov_degrees)

    def _forward(self, x_t, t, action, horizon, anchor, ctx=None, states=None, return_repa=False, fov_degrees=None):
        if return_repa and self.repa is None:
            raise ValueError("return_repa needs a model built with ModelConfig.repa_dim > 0")
        x_tokens = self.as_tokens(x_t)
        c = self.cond(action, horizon, t)
        x = self.embed(x_tokens) + self.pos + self.query_anchor(anchor, action, fov_degrees)
        repa = None
        for i, block in enumerate(self.blocks):
            x = block(x, c[:, None], ctx=ctx, states=None if states is None else states[i])
            if return_repa and i == self.repa_block:
                repa = self.repa(x.transpose(1, 2).unflatten(-1, x_t.shape[-2:]))
        v = self.head(x_tokens, self.norm(x), c, self.head_pos)
        v = v.transpose(1, 2).reshape(x_t.shape).to(x_t.dtype)  # the sampler integrates in x_t's dtype
        return (v, repa) if return_repa else v

    # -- checks ----------------------------------------------------------------------------

    def check_latents(self, x: torch.Tensor, ndim: int, name: str) -> None:
        c, g = self.cfg.latent_channels, self.cfg.grid
        if x.ndim != ndim or tuple(x.shape[-3:]) != (c, g, g):
            leading = "B, H, " if ndim == 5 else "N, "
            raise RequestError(f"{name} must have shape ({leading}{c}, {g}, {g}), got {tuple(x.shape)}")

    def _check_query(self, x_t, t, action, horizon, batch: int) -> None:
        self.check_latents(x_t, 4, "x_t")
        n = x_t.shape[0]
        for name, value, shape in (("t", t, (n,)), ("action", action, (n, 3)), ("horizon", horizon, (n,))):
            if tuple(value.shape) != shape:
                raise RequestError(f"{name} must have shape {shape} for {n} queries, got {tuple(value.shape)}")
        if batch not in (1, n):
            raise RequestError(f"history batch {batch} must be 1 (broadcast) or match the {n} queries")

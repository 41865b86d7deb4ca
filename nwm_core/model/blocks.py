"""Transformer blocks: condition-free context blocks, adaLN target blocks, the DDT head."""

from __future__ import annotations

import torch
from torch import nn

from nwm_core.model.layers import MLP, Linear
from nwm_core.model.mixers import Attention, make_mixer
from nwm_core.ops.fused import linear


class ContextBlock(nn.Module):
    """Pre-norm block over the tokens of one history frame. Sees no action, horizon or time."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float):
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.attn, self.mlp = Attention(dim, heads, "full"), MLP(dim, mlp_ratio)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (frames, P, D)
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class Modulated(nn.Module):
    """A module whose adaLN layer `ada` emits chunks of width `dim` in periods of (shift, scale[, gate]), applied
    as norm(x) * (1 + scale) + shift.

    `fold_unit_scale` moves the 1 into the scale chunks' bias, so a serving copy (`model.precision`) skips
    one pass over the tokens per modulation: the DDT head's modulations are per token, (N, P, D) each.
    """

    unit_in_bias = False
    period: int  # chunks per modulated sublayer; scale is the second

    def gain(self, scale: torch.Tensor) -> torch.Tensor:
        return scale if self.unit_in_bias else 1 + scale

    def modulations(self, c: torch.Tensor) -> list[torch.Tensor]:
        """ada(c) cut into chunks of width `dim`. A per-token condition c (N, P, D) gets one product per chunk:
        each is then contiguous, and the element-wise passes that read them run about 3x faster than over strided
        views of one (N, P, chunks * D) product, for a slightly slower matmul."""
        chunks = self.ada[1].out_features // self.dim
        if c.shape[-2] == 1:
            return self.ada(c).chunk(chunks, -1)
        activated, layer = self.ada[0](c), self.ada[1]
        return [linear(activated, w, b) for w, b in zip(layer.weight.chunk(chunks), layer.bias.chunk(chunks))]

    @torch.no_grad()
    def fold_unit_scale(self) -> None:
        if not self.unit_in_bias:
            self.ada[1].bias.view(-1, self.period, self.dim)[:, 1] += 1
            self.unit_in_bias = True


class AdaBlock(Modulated):
    """adaLN-Zero block: each sublayer is x + gate * sublayer(norm(x) * (1 + scale) + shift).

    Shift, scale and gate come from the condition c (N, 1 or P, D); the modulation layer is
    zero-initialised, so every block starts as the identity (DiT).
    """

    period = 3

    def __init__(self, dim: int, mixers: list[nn.Module], mlp_ratio: float):
        super().__init__()
        self.dim = dim
        self.mixers = nn.ModuleList(mixers)
        self.mlp = MLP(dim, mlp_ratio)
        self.norms = nn.ModuleList(nn.LayerNorm(dim, elementwise_affine=False) for _ in range(len(mixers) + 1))
        self.ada = nn.Sequential(nn.SiLU(), Linear(dim, 3 * (len(mixers) + 1) * dim))
        nn.init.zeros_(self.ada[1].weight)
        nn.init.zeros_(self.ada[1].bias)

    def forward(self, x, c, ctx=None, states=None):
        """states: one entry per mixer (None for mixers that do not read history)."""
        mods = self.modulations(c)
        states = states or [None] * len(self.mixers)
        sublayers = [lambda h, m=m, s=s: m(h, ctx=ctx, state=s) for m, s in zip(self.mixers, states)] + [self.mlp]
        for i, (norm, sublayer) in enumerate(zip(self.norms, sublayers)):
            shift, scale, gate = mods[3 * i : 3 * i + 3]
            # fused multiply-adds: one pass over the tokens each instead of two (the query path is memory-bound here)
            x = torch.addcmul(x, gate, sublayer(torch.addcmul(shift, norm(x), self.gain(scale))))
        return x


def target_block(cfg, self_kind: str, cross_kind: str | None) -> AdaBlock:
    mixers = [make_mixer(self_kind, False, cfg.width, cfg.heads, cfg.grid, cfg.window)]
    if cross_kind:
        mixers.append(make_mixer(cross_kind, True, cfg.width, cfg.heads, cfg.grid, cfg.window))
    return AdaBlock(cfg.width, mixers, cfg.mlp_ratio)


class DDTHead(Modulated):
    """Shallow wide decoder (DDT / RAE DiT^DH): re-reads x_t at width Dh, conditioned per token
    on the backbone output z plus the global condition c, and predicts the velocity."""

    period = 2  # the final modulation: shift, scale

    def __init__(self, cfg):
        super().__init__()
        self.dim = dim = cfg.head_width
        self.inp = Linear(cfg.latent_channels, dim)
        self.cond = Linear(cfg.width, dim)
        self.blocks = nn.ModuleList(
            AdaBlock(dim, [Attention(dim, cfg.head_heads, "full")], cfg.mlp_ratio) for _ in range(cfg.head_depth)
        )
        self.norm = nn.LayerNorm(dim, elementwise_affine=False)
        self.ada = nn.Sequential(nn.SiLU(), Linear(dim, 2 * dim))
        self.out = Linear(dim, cfg.latent_channels)
        for layer in (self.ada[1], self.out):
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    def forward(self, x_tokens, z, c, pos):  # x_tokens (N, P, C), z (N, P, D), c (N, D) -> (N, P, C)
        h = self.inp(x_tokens) + pos
        cond = self.cond(z + c[:, None])
        for block in self.blocks:
            h = block(h, cond)
        shift, scale = self.modulations(cond)
        return self.out(torch.addcmul(shift, self.norm(h), self.gain(scale)))

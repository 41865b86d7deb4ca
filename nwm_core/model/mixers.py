"""Token mixers of a target block.

A mixer maps target tokens x (N, P, D) to (N, P, D). Mixers that read the history are
`HistoryMixer`s and define the two halves of the cache:

    products(ctx) -> per-frame tensors, frame axis 2   ctx: context tokens (B, H, P, D)
    state(products) -> what a query reads              (K/V, (M, u) or (S, r))

and `forward(x, ctx=...)` (uncached: the history is recomputed, the reference) or
`forward(x, state=...)` (cached). A state of batch 1 broadcasts over N candidates as a view.
Per-frame products exist because the context stream never mixes frames: sliding the window
drops the oldest frame's products and computes only the new frame's.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from nwm_core.model.embed import Rope2d
from nwm_core.model.layers import Linear
from nwm_core.ops import (
    attention_lse,
    cell_attention,
    gdn_scan,
    gdn_state,
    linear_read,
    linear_summary,
    merge_attention,
    phi,
    window_attention,
    window_cells,
)
from nwm_core.ops.attention import sdpa


def split_heads(x: torch.Tensor, parts: int, heads: int) -> list[torch.Tensor]:
    """(..., L, parts*D) -> parts tensors (..., heads, L, D/heads); leading frame axes stay in front of L."""
    return list(x.unflatten(-1, (parts, heads, -1)).movedim(-4, -2).unbind(-4))


def merge_heads(x: torch.Tensor) -> torch.Tensor:
    """(N, heads, L, d) -> (N, L, heads*d)."""
    return x.transpose(1, 2).flatten(2)


def frames_first(x: torch.Tensor) -> torch.Tensor:
    """(B, H, heads, P, d) -> (B, heads, H, P, d): the frame axis becomes axis 2, as gdn_scan wants."""
    return x.transpose(1, 2).contiguous()


class CellLayout(nn.Module):
    """`window_cells` of one geometry, built with the module and moved with it as buffers (not saved): a query
    looks nothing up, and torch.compile traces no geometry code."""

    def __init__(self, grid: tuple[int, int], window: int, shift: int):
        super().__init__()
        order, inverse, self.groups = window_cells(grid, window, shift)
        self.register_buffer("order", order, persistent=False)
        self.register_buffer("inverse", inverse, persistent=False)


class Attention(nn.Module):
    """Softmax self-attention of the target: 'full', 'W' (8x8 windows) or 'SWA' (shifted windows)."""

    def __init__(self, dim: int, heads: int, kind: str = "full", grid: int = 16, window: int = 8):
        super().__init__()
        self.heads, self.kind, self.grid, self.window = heads, kind, (grid, grid), window
        self.qkv, self.proj = Linear(dim, 3 * dim), Linear(dim, dim)
        if kind != "full":
            self.cells = CellLayout(self.grid, window, window // 2 if kind == "SWA" else 0)

    def flops(self, tokens: int, frames: int) -> int:
        """Matrix-product FLOPs for one query of `tokens` tokens (the target frame alone: `frames` is unused)."""
        dim = self.proj.in_features
        if self.kind == "full":
            return 8 * tokens * dim * dim + 4 * tokens * tokens * dim
        return 8 * tokens * dim * dim + 4 * dim * sum(cells * size**2 for cells, size in self.cells.groups)

    def forward(self, x, ctx=None, state=None):
        if self.kind != "full":
            cells = self.cells
            attended = cell_attention(self.qkv(x.index_select(1, cells.order)), self.heads, cells.groups)
            return self.proj(attended.index_select(1, cells.inverse))
        q, k, v = split_heads(self.qkv(x), 3, self.heads)
        return self.proj(merge_heads(F.scaled_dot_product_attention(q, k, v)))


class HistoryMixer(nn.Module):
    """A mixer that reads the history: what `HistoryCache` stores and what a query reads of it."""

    def products(self, ctx: torch.Tensor) -> dict:
        """ctx (B, H, P, D) -> per-frame tensors, frame axis 2; each frame's depend on that frame alone."""
        raise NotImplementedError

    def state(self, products: dict) -> dict:
        """The per-frame products of the window -> what `forward(x, state=...)` reads."""
        raise NotImplementedError

    def flops(self, tokens: int, frames: int) -> int:
        """Matrix-product FLOPs for one query of `tokens` tokens against a cache of `frames` history frames
        (`bench.flops` sums them; elementwise work is left out)."""
        raise NotImplementedError

    def history_flops(self, tokens: int, frames: int) -> int:
        """Matrix-product FLOPs of this mixer's part of the cache build, `frames` frames of `tokens` tokens."""
        raise NotImplementedError


class KVHistoryMixer(HistoryMixer):
    """The attention-style history mixers: a plain LayerNorm and a K/V projection of the context."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.ctx_norm = nn.LayerNorm(dim)
        self.ctx_kv = Linear(dim, 2 * dim)
        self.proj = Linear(dim, dim)

    def history_kv(self, ctx: torch.Tensor) -> list[torch.Tensor]:
        """ctx (B, H, P, D) -> k, v (B, heads, H, P, d)."""
        return [frames_first(t) for t in split_heads(self.ctx_kv(self.ctx_norm(ctx)), 2, self.heads)]

    def products(self, ctx):
        k, v = self.history_kv(ctx)
        return {"k": k, "v": v}

    def history_flops(self, tokens, frames):
        dim = self.proj.in_features
        return 4 * frames * tokens * dim * dim  # the context's K and V projections


class JointAttention(KVHistoryMixer):
    """Global-Softmax: one softmax over [target; history] keys. History has its own K/V projection."""

    def __init__(self, dim: int, heads: int):
        super().__init__(dim, heads)
        self.qkv = Linear(dim, 3 * dim)

    def state(self, products):
        return {name: t.flatten(2, 3) for name, t in products.items()}  # (B, heads, H*P, d), a view

    def flops(self, tokens, frames):
        dim = self.proj.in_features
        return 8 * tokens * dim * dim + 4 * tokens * (tokens + frames * tokens) * dim

    def forward(self, x, ctx=None, state=None):
        q, k, v = split_heads(self.qkv(x), 3, self.heads)
        if state is None:  # reference: concatenate, one softmax
            kh, vh = (t.flatten(2, 3).expand(q.shape[0], -1, -1, -1) for t in self.history_kv(ctx))
            out = F.scaled_dot_product_attention(q, torch.cat([k, kh], 2), torch.cat([v, vh], 2))
        else:  # shared history keys are attended in place and merged by log-sum-exp
            out = merge_attention([attention_lse(q, k, v), self._history_attention(q, state["k"], state["v"])])
        return self.proj(merge_heads(out))

    @staticmethod
    def _history_attention(q, kh, vh):
        """q (N, heads, P, d) against history keys of batch 1 or N; a shared history (batch 1 or a
        stride-0 fork) takes all candidates' queries in one attention, whose longer query blocks
        the fused CPU kernel runs faster than N batches over the same keys."""
        n, heads, tokens, d = q.shape
        if kh.shape[0] != 1 and kh.stride(0) != 0:
            return attention_lse(q, kh, vh)
        out, lse = attention_lse(q.transpose(0, 1).reshape(1, heads, n * tokens, d), kh[:1], vh[:1])
        return out.reshape(heads, n, tokens, d).transpose(0, 1), lse.reshape(heads, n, tokens).transpose(0, 1)


class LinearCross(KVHistoryMixer):
    """Cached-Linear cross-mixer L: one (M, u) summary per frame; the state is their sum."""

    def __init__(self, dim: int, heads: int):
        super().__init__(dim, heads)
        self.q = Linear(dim, dim)

    def products(self, ctx):
        M, u = linear_summary(*self.history_kv(ctx))  # (B, heads, H, d, d), (B, heads, H, d)
        return {"M": M, "u": u}

    def state(self, products):
        return {"M": products["M"].sum(2), "u": products["u"].sum(2)}

    def flops(self, tokens, frames):  # q and proj, phi(q) M and phi(q) u: flat in the history's length
        dim = self.proj.in_features
        return 4 * tokens * dim * dim + 2 * tokens * dim * (dim // self.heads) + 2 * tokens * dim

    def history_flops(self, tokens, frames):  # K/V and the per-frame summaries phi(K)^T V
        dim = self.proj.in_features
        return super().history_flops(tokens, frames) + 2 * frames * tokens * dim * (dim // self.heads)

    def forward(self, x, ctx=None, state=None):
        (fq,) = split_heads(phi(self.q(x)), 1, self.heads)
        if state is None:
            M, u = linear_summary(*(t.flatten(2, 3) for t in self.history_kv(ctx)))
        else:
            M, u = state["M"], state["u"]
        return self.proj(merge_heads(linear_read(fq, M, u)))


class WindowCross(KVHistoryMixer):
    """Cross SWA: each shifted 8x8 target tile attends to the same tile in every history frame.

    The cached path attends within the mask's cells (`window_cells`), unmasked, so the fused
    kernel runs and nothing the size of candidates x history is materialised: candidates of
    a shared batch-1 (or forked, stride-0) state are folded into the query axis against one
    copy of the history keys.
    """

    def __init__(self, dim: int, heads: int, grid: int, window: int):
        super().__init__(dim, heads)
        self.grid, self.window, self.shift = (grid, grid), window, window // 2
        self.q = Linear(dim, dim)
        self.cells = CellLayout(self.grid, window, self.shift)

    def state(self, products):
        """Per cell size: the cells' tokens in every frame, {k, v: [(B, heads*cells, H*size, d)]}, cut once."""
        order, groups = self.cells.order, self.cells.groups
        state = {}
        for name, t in products.items():  # (B, heads, H, P, d)
            batch, heads, frames, _, d = t.shape
            parts = t.index_select(3, order).split([cells * size for cells, size in groups], 3)
            state[name] = [
                part.unflatten(3, (cells, size)).transpose(2, 3).reshape(batch, heads * cells, frames * size, d)
                for part, (cells, size) in zip(parts, groups)
            ]
        return state

    def flops(self, tokens, frames):
        dim = self.proj.in_features
        return 4 * tokens * dim * dim + 4 * frames * dim * sum(cells * size**2 for cells, size in self.cells.groups)

    def forward(self, x, ctx=None, state=None):
        if state is None:
            (q,) = split_heads(self.q(x), 1, self.heads)
            k, v = (t.flatten(2, 3) for t in self.history_kv(ctx))
            return self.proj(merge_heads(window_attention(q, k, v, self.grid, self.window, self.shift)))
        groups, n, heads = self.cells.groups, x.shape[0], self.heads
        q = self.q(x).index_select(1, self.cells.order)  # tokens by cell
        out, start = torch.empty_like(q), 0
        for (cells, size), k, v in zip(groups, state["k"], state["v"]):
            part = q[:, start : start + cells * size].unflatten(1, (cells, size)).unflatten(-1, (heads, -1))
            # part: (N, cells, size, heads, d)
            if k.shape[0] == 1 or k.stride(0) == 0:  # one history for all: candidates join the query axis
                folded = part.permute(3, 1, 0, 2, 4).reshape(1, heads * cells, n * size, -1)
                attended = sdpa(folded, k[:1], v[:1]).unflatten(1, (heads, cells)).unflatten(3, (n, size))[0]
                attended = attended.permute(2, 1, 3, 0, 4)  # (N, cells, size, heads, d)
            else:
                attended = sdpa(part.permute(0, 3, 1, 2, 4).flatten(1, 2), k, v).unflatten(1, (heads, cells))
                attended = attended.permute(0, 2, 3, 1, 4)
            out[:, start : start + cells * size].view(attended.shape).copy_(attended)
            start += cells * size
        return self.proj(out.index_select(1, self.cells.inverse))


class GatedDeltaNet(HistoryMixer):
    """Frame-wise GDN self-mixer over [history frames; target frame], scanned in time order.

    Both streams use the same projections (it is one sequence of frames); history tokens
    are normalised by a plain LayerNorm, the target by its adaLN. Keys are phi-mapped,
    unit-normalised and scaled by 1/sqrt(P), so the P-token erase sum_p beta_p k_p k_p^T has
    spectral norm <= 1 and the state stays bounded over long histories. alpha (retention)
    comes from the frame's mean token. The cache is (S, r) after the last history frame;
    the target continues the scan from it.
    """

    def __init__(self, dim: int, heads: int, grid: int):
        super().__init__()
        self.heads, self.tokens = heads, grid * grid
        self.ctx_norm = nn.LayerNorm(dim)
        self.qkv, self.proj = Linear(dim, 3 * dim), Linear(dim, dim)
        self.beta, self.alpha = Linear(dim, heads), Linear(dim, heads)
        self.rope = Rope2d(grid, dim // heads)

    def features(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """Frames of tokens x (B, T, P, D) -> gdn_scan's keyword arguments, frames on axis 2."""
        q, k, v = (frames_first(t) for t in split_heads(self.qkv(x), 3, self.heads))
        q, k = F.normalize(phi(q), dim=-1), F.normalize(phi(k), dim=-1) * self.tokens**-0.5
        beta = torch.sigmoid(self.beta(x)).permute(0, 3, 1, 2)  # (B, heads, T, P)
        alpha = torch.sigmoid(self.alpha(x.mean(2))).transpose(1, 2)  # (B, heads, T)
        return dict(q=q, k=k, v=v, q_rot=self.rope(q), k_rot=self.rope(k), beta=beta, alpha=alpha)

    def products(self, ctx):
        f = self.features(self.ctx_norm(ctx))
        return {name: f[name] for name in ("k", "v", "k_rot", "beta", "alpha")}

    @staticmethod
    def with_key_queries(products):
        """History outputs are never read, so history keeps no queries; its keys stand in where
        the reference scans history and target together."""
        return {**products, "q": products["k"], "q_rot": products["k_rot"]}

    def state(self, products):
        S, r = gdn_state(**products)
        return {"S": S, "r": r}

    def flops(self, tokens, frames):  # one target frame on the state: features, one scan step, its read
        D, h = self.proj.in_features, self.heads
        d = D // h
        return 8 * tokens * D * D + 2 * tokens * D * h + 2 * D * h + 8 * tokens * D * d + 2 * D * d * d + 2 * D * d \
            + 2 * tokens * D

    def history_flops(self, tokens, frames):  # features (no queries read) and the scan over the frames
        D, h = self.proj.in_features, self.heads
        d = D // h
        return frames * (6 * tokens * D * D + 2 * tokens * D * h + 2 * D * h + 6 * tokens * D * d + 2 * D * d * d
                         + 2 * D * d)

    def forward(self, x, ctx=None, state=None):
        f = self.features(x[:, None])
        if state is None:  # reference: scan all H + 1 frames at once
            n = x.shape[0]
            history = self.with_key_queries(self.products(ctx))
            f = {name: torch.cat([history[name].expand(n, *history[name].shape[1:]), t], 2) for name, t in f.items()}
            y = gdn_scan(**f)[0][:, :, -1]
        else:
            y = gdn_scan(**f, state=(state["S"], state["r"]))[0][:, :, 0]
        return self.proj(merge_heads(F.rms_norm(y, y.shape[-1:])))


def make_mixer(kind: str, cross: bool, dim: int, heads: int, grid: int, window: int) -> nn.Module:
    """A schedule entry -> its module; 'SWA' is a self-mixer or, with cross=True, the cross SWA."""
    if cross:
        return {"L": lambda: LinearCross(dim, heads), "SWA": lambda: WindowCross(dim, heads, grid, window)}[kind]()
    if kind == "joint":
        return JointAttention(dim, heads)
    if kind == "GDN":
        return GatedDeltaNet(dim, heads, grid)
    return Attention(dim, heads, kind, grid, window)

"""Analytic FLOP count of the world model's query path and of its cache build.

Counted: 2 FLOPs per multiply-add of every matrix product - linear layers, attention
scores and values, the linear-attention read, the GDN frame update. Left out: elementwise
work (norms, activations, adaLN modulation, residuals, softmax, RoPE, phi), which is
memory-bound and small next to the products; leaving it out makes achieved GFLOP/s
directly comparable to a dense matmul rate. Masked window tiles count dense, as the
kernels compute them. Each mixer states its own terms (`flops`, `history_flops` in `model.mixers`); this
module adds the rest and sums them. `tests/bench/test_flops.py` checks the total against a hand count
and against torch's FlopCounterMode on real forward passes.

Notation: P target tokens, D width, h heads, d = D / h, R MLP hidden width, C latent
channels, F history frames, w2 = window^2 tokens per tile, f Fourier features,
Dh / Rh the DDT head's width / MLP width. Per query and velocity call:

    condition MLPs        5 (4 f D + 2 D^2) + 10 D^2          embed x_t    2 P C D
    target block          adaLN 6 (m + 1) D^2 (m mixers; c is one vector per query) + MLP 4 P D R
      self W / SWA          8 P D^2 + 4 D sum_cells size^2    full         8 P D^2 + 4 P^2 D
      joint (Global-Sm.)    8 P D^2 + 4 P (P + F P) D         (history K/V read from the cache)
      GDN (target frame)    8 P D^2 + 2 P D h + 2 D h + 8 P D d + 2 D d^2 + 2 D d + 2 P D   (one frame on the state)
      cross L               4 P D^2 + 2 P D d + 2 P D         (phi(q) M and phi(q) u)
      cross SWA             4 P D^2 + 4 F D sum_cells size^2
    (windows attend within the mask's cells, `window_cells`: W 4 tiles of 64, SWA 64, 4 x 32, 4 x 16 tokens)
    DDT head              2 P C Dh + 2 P D Dh + 4 P Dh^2 + 2 P Dh C
      per head block        12 P Dh^2 (per-token adaLN) + 8 P Dh^2 + 4 P^2 Dh + 4 P Dh Rh

Cache build (batch 1): embed and anchor 2 (F + 1) P C D; per context block and frame
8 P D^2 + 4 P^2 D + 4 P D R; per history-reading mixer the context K/V 4 F P D^2, plus
for cross L the per-frame summaries 2 F P D d, for GDN its features 6 F P D^2 + 2 F P D h
+ 2 F D h (instead of K/V) and the scan over F frames F (6 P D d + 2 D d^2 + 2 D d), which skips outputs.
`global_softmax_recompute` (`velocity_uncached`, the history given to each query) pays the
cache build inside every velocity call, once per query.
"""

from __future__ import annotations

from functools import lru_cache

from nwm_core.model.mixers import HistoryMixer, make_mixer


def _attention(queries: int, keys: int, dim: int) -> int:
    return 4 * queries * keys * dim


def _mlp(cfg, dim: int) -> int:
    return 4 * cfg.tokens * dim * int(dim * cfg.mlp_ratio)


@lru_cache(maxsize=64)
def _mixer(kind: str, cross: bool, width: int, heads: int, grid: int, window: int):
    """One mixer of a schedule entry, built once per shape: each mixer states its own FLOPs (`flops`,
    `history_flops`), so this count follows the modules rather than a copy of them. A few width^2 weights."""
    return make_mixer(kind, cross, width, heads, grid, window)


def _mixers(cfg):
    """Per target block, its self-mixer and, if any, its cross-mixer."""
    def built(kind, cross):
        return _mixer(kind, cross, cfg.width, cfg.heads, cfg.grid, cfg.window)
    return [[built(s, False)] + ([built(c, True)] if c else []) for s, c in cfg.schedule()]


def _head(cfg) -> int:
    P, D, Dh, C = cfg.tokens, cfg.width, cfg.head_width, cfg.latent_channels
    block = 12 * P * Dh * Dh + 8 * P * Dh * Dh + _attention(P, P, Dh) + _mlp(cfg, Dh)
    return 2 * P * C * Dh + 2 * P * D * Dh + cfg.head_depth * block + 4 * P * Dh * Dh + 2 * P * Dh * C


def query_flops(cfg, frames: int) -> int:
    """FLOPs of one velocity call for one query against a built cache of `frames` frames."""
    P, D, f = cfg.tokens, cfg.width, cfg.fourier_features
    total = 5 * (4 * f * D + 2 * D * D) + 10 * D * D + 2 * P * cfg.latent_channels * D
    for mixers in _mixers(cfg):
        total += 6 * (len(mixers) + 1) * D * D + _mlp(cfg, D) + sum(m.flops(P, frames) for m in mixers)
    return total + _head(cfg)


def cache_flops(cfg, frames: int) -> int:
    """FLOPs of `build_cache` for one history window of `frames` frames."""
    P, D = cfg.tokens, cfg.width
    context_block = 8 * P * D * D + _attention(P, P, D) + _mlp(cfg, D)
    total = 2 * (frames + 1) * P * cfg.latent_channels * D + cfg.context_depth * frames * context_block
    for mixers in _mixers(cfg):
        total += sum(m.history_flops(P, frames) for m in mixers if isinstance(m, HistoryMixer))
    return total


def velocity_call_flops(cfg, frames: int, queries: int, recompute: bool = False) -> int:
    """One velocity call for `queries` queries; `recompute` adds the history work that each
    query redoes in `velocity_uncached`."""
    return queries * (query_flops(cfg, frames) + (cache_flops(cfg, frames) if recompute else 0))

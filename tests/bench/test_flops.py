"""The analytic FLOP count: a hand count for one tiny config, and torch's own count of real passes."""

from __future__ import annotations

import math

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from nwm_core.bench.flops import cache_flops, query_flops, velocity_call_flops
from nwm_core.model import ModelConfig, WorldModel

# P = 256 tokens, D = 32, h = 4 (d = 8), R = 128, C = 4, f = 8 Fourier features, w2 = 64, head Dh = 32 of depth 0
SMALL = dict(latent_channels=4, width=32, heads=4, depth=4, context_depth=1, head_width=32, head_heads=4,
             head_depth=0, fourier_features=8)


def _cpu_flash(q, k, v, *args, out_shape=None, **kwargs) -> int:
    """torch's counter has no formula for the fused CPU kernel: QK^T and PV, 2 FLOPs per multiply-add each."""
    return 4 * math.prod(q[:-1]) * k[-2] * q[-1]


def counted(fn) -> int:
    mapping = {torch.ops.aten._scaled_dot_product_flash_attention_for_cpu: _cpu_flash}
    with torch.no_grad(), FlopCounterMode(display=False, custom_mapping=mapping) as counter:
        fn()
    return counter.get_total_flops()


def test_cached_linear_query_matches_a_hand_count():
    cfg = ModelConfig(mixer="cached_linear", **SMALL)
    condition = 5 * (4 * 8 * 32 + 2 * 32 * 32) + 10 * 32 * 32  # five Fourier MLPs + fuse = 25,600
    embed = 2 * 256 * 4 * 32  # 65,536
    ada = 6 * 3 * 32 * 32  # two mixers + MLP, one condition vector per query: 18,432
    mlp = 4 * 256 * 32 * 128  # 4,194,304
    projections = 8 * 256 * 32 * 32  # qkv + proj: 2,097,152
    window = 4 * 32 * (4 * 64**2)  # W: 4 tiles of 64 tokens: 2,097,152
    shifted = 4 * 32 * (64**2 + 4 * 32**2 + 4 * 16**2)  # SWA: the mask's cells, 64 + 4 x 32 + 4 x 16 tokens: 1,179,648
    linear = 4 * 256 * 32 * 32 + 2 * 256 * 32 * 8 + 2 * 256 * 32  # q + proj, phi(q) M, phi(q) u: 1,196,032
    head = 2 * 256 * 4 * 32 + 2 * 256 * 32 * 32 + 4 * 256 * 32 * 32 + 2 * 256 * 32 * 4  # 1,703,936
    hand = condition + embed + 4 * (ada + mlp + projections + linear) + 2 * (window + shifted) + head
    assert hand == 38_372_352
    assert query_flops(cfg, frames=8) == query_flops(cfg, frames=128) == hand  # Cached-Linear: flat in H


@pytest.mark.parametrize("mixer", ["global_softmax", "cached_linear", "balanced_gdn"])
def test_formulas_match_torch_flop_counter(mixer):
    torch.manual_seed(0)
    cfg = ModelConfig(mixer=mixer, **SMALL)
    model = WorldModel(cfg).eval()
    frames, n = 3, 2
    history = torch.randn(1, frames, cfg.latent_channels, cfg.grid, cfg.grid)
    x, t, action, horizon = (torch.randn(n, cfg.latent_channels, cfg.grid, cfg.grid), torch.rand(n),
                             torch.randn(n, 3), torch.ones(n))
    assert counted(lambda: model.build_cache(history)) == cache_flops(cfg, frames)
    cache = model.build_cache(history)
    assert counted(lambda: model.velocity(x, t, action, horizon, cache)) == velocity_call_flops(cfg, frames, n)
    if mixer == "global_softmax":  # the recompute baseline: every query redoes the cache build in every call
        per_query = history.expand(n, *history.shape[1:])
        recompute = counted(lambda: model.velocity_uncached(x, t, action, horizon, per_query))
        assert recompute == velocity_call_flops(cfg, frames, n, recompute=True)

"""Serving cost of a model: parameters, cache bytes and build time, and query time, at two history lengths.

Planning queries one history with many candidates and Euler steps, so the query time over a
built cache is the cost that multiplies; measuring it at H = 8 and H = 32 shows which mixers'
queries grow with the history.
"""

from __future__ import annotations

import time

import torch

from nwm_core.evaluate.serving import query_ms


@torch.inference_mode()
def _cache(model, history: int):
    cfg = model.cfg
    window = torch.randn(1, history, cfg.latent_channels, cfg.grid, cfg.grid,
                         generator=torch.Generator().manual_seed(0))
    started = time.perf_counter()
    cache = model.build_cache(window)
    return cache, 1e3 * (time.perf_counter() - started)


def serving_cost(model, histories: tuple[int, ...] = (8, 32), euler_steps: int = 1) -> dict:
    """Query ms for 32 candidates x `euler_steps`, cache build ms and cache bytes at each history length."""
    out = {"params": sum(p.numel() for p in model.parameters())}
    for h in histories:
        cache, build_ms = _cache(model, h)
        out[f"H{h}"] = {"cache_build_ms": round(build_ms, 1), "cache_kib": round(cache.nbytes() / 1024, 1),
                        "query_ms_32_candidates": round(query_ms(model, h, euler_steps), 1)}
    return out

"""Swin window attention on a row-major token grid, optionally across stacked frames.

Tokens are cut into window x window tiles; each query attends only inside its tile. With
shift = window // 2 (Swin's shifted window) the grid is first rolled by -shift, so tiles
straddle the previous tiling, and a boundary mask keeps tokens that the roll wrapped around
from attending to each other; the result is rolled back.

Keys may stack F frames of the same grid, (B, h, F * G_h * G_w, d): a query tile then
attends to the same tile in every frame (the cross-attention from target to history).
"""

from __future__ import annotations

import functools
import itertools

import torch

from nwm_core.ops.attention import sdpa


def window_partition(x: torch.Tensor, grid: tuple[int, int], window: int, shift: int = 0) -> torch.Tensor:
    """(B, h, F*G_h*G_w, d) -> (B, h, nW, F*window^2, d), rolled by -shift; a tile's tokens frame-major."""
    batch, heads, length, d = x.shape
    gh, gw = grid
    x = x.reshape(batch, heads, length // (gh * gw), gh, gw, d)
    if shift:
        x = x.roll((-shift, -shift), dims=(3, 4))
    x = x.reshape(batch, heads, -1, gh // window, window, gw // window, window, d)
    x = x.permute(0, 1, 3, 5, 2, 4, 6, 7)  # B h nH nW F w w d
    return x.reshape(batch, heads, (gh // window) * (gw // window), -1, d)


def window_reverse(x: torch.Tensor, grid: tuple[int, int], window: int, shift: int = 0) -> torch.Tensor:
    """Inverse of `window_partition` for one frame: (B, h, nW, window^2, d) -> (B, h, G_h*G_w, d)."""
    batch, heads, _, _, d = x.shape
    gh, gw = grid
    x = x.reshape(batch, heads, gh // window, gw // window, window, window, d)
    x = x.permute(0, 1, 2, 4, 3, 5, 6).reshape(batch, heads, gh, gw, d)
    if shift:
        x = x.roll((shift, shift), dims=(2, 3))
    return x.reshape(batch, heads, gh * gw, d)


def _geometry_cache(fn):
    """lru_cache for tensors that depend only on the geometry. They are built outside inference
    mode, so one first made while serving is still usable by a training step (autograd refuses
    inference tensors)."""

    @functools.lru_cache(maxsize=64)
    @functools.wraps(fn)
    def cached(*args, **kwargs):
        with torch.inference_mode(False):
            return fn(*args, **kwargs)

    return cached


@_geometry_cache
def window_mask(grid: tuple[int, int], window: int, shift: int, frames: int = 1, device=None) -> torch.Tensor | None:
    """Swin boundary mask, bool (nW, window^2, frames*window^2), True = may attend; None without shift.

    Cached: it depends only on the geometry, never on the data.
    Regions are labelled in rolled coordinates: the last `shift` rows/columns came from the
    opposite border, so they form their own region inside the boundary tiles.
    """
    if not shift:
        return None
    ids = _tile_regions(grid, window, shift, device)
    return ids[:, :, None] == ids.repeat(1, frames)[:, None, :]


def _tile_regions(grid: tuple[int, int], window: int, shift: int, device=None) -> torch.Tensor:
    """Mask region label of every tile slot, (nW, window^2); all zero without shift."""
    gh, gw = grid
    region = torch.zeros(gh, gw, device=device)
    if shift:
        def cuts(n):
            return slice(0, n - window), slice(n - window, n - shift), slice(n - shift, None)

        for label, (rows, cols) in enumerate(itertools.product(cuts(gh), cuts(gw))):
            region[rows, cols] = label
    return window_partition(region.reshape(1, 1, gh * gw, 1), grid, window)[0, 0, :, :, 0]


@_geometry_cache
def window_cells(grid: tuple[int, int], window: int, shift: int, device=None):
    """(Shifted-)window attention as plain attention within cells, for the flash kernel.

    Inside a rolled tile the boundary mask allows exactly the pairs of one region, so the
    masked tile attention equals unmasked attention within each cell = (tile, region): a
    rectangle of the unrolled grid (8x8, 8x4, 4x8 or 4x4 for a 16-grid shifted by 4).
    Returns `order` (the row-major token indices sorted by cell, cells of one size adjacent),
    its inverse permutation, and per size the pair (cells, tokens per cell).
    """
    gh, gw = grid
    tokens = torch.arange(gh * gw, dtype=torch.float64).reshape(1, 1, -1, 1)
    slots = window_partition(tokens, grid, window, shift)[0, 0, :, :, 0].long()  # (nW, w^2) token of each slot
    regions = _tile_regions(grid, window, shift)
    cells = [slots[t][regions[t] == label] for t in range(len(slots)) for label in regions[t].unique()]
    sizes = sorted({len(c) for c in cells}, reverse=True)
    order = torch.cat([c for size in sizes for c in cells if len(c) == size])
    groups = tuple((sum(len(c) == size for c in cells), size) for size in sizes)
    return order.to(device), torch.argsort(order).to(device), groups


def window_attention(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, grid: tuple[int, int] = (16, 16), window: int = 8, shift: int = 0
) -> torch.Tensor:
    """q (B, h, G_h*G_w, d); k, v (B or 1, h, F*G_h*G_w, d) -> (B, h, G_h*G_w, d)."""
    frames = k.shape[2] // q.shape[2]
    mask = window_mask(grid, window, shift, frames, q.device)
    out = sdpa(*(window_partition(x, grid, window, shift) for x in (q, k, v)), mask)
    return window_reverse(out, grid, window, shift)


def cell_attention(packed: torch.Tensor, heads: int, groups: tuple[tuple[int, int], ...]) -> torch.Tensor:
    """(Shifted-)window self-attention of packed projections (B, P, 3D) -> (B, P, D), heads merged, for tokens
    already in `window_cells` order (the output keeps it).

    Equals `window_attention` on the split heads after `order` and before `inverse`, but attends within the
    cells through the fused kernel: no roll, no tiling of each of q, k and v, no mask. The caller gathers the
    projection's input, not its output, because a per-token projection commutes with the gather:
    qkv(x[order]) = qkv(x)[order] moves a third of the bytes.
    """
    batch, tokens, width = packed.shape
    out = packed.new_empty(batch, tokens, width // 3)
    start = 0
    for cells, size in groups:
        part = packed[:, start : start + cells * size].unflatten(1, (cells, size)).unflatten(-1, (3, heads, -1))
        q, k, v = part.permute(3, 0, 1, 4, 2, 5).flatten(1, 2).unbind(0)  # (B * cells, heads, size, d) views
        attended = sdpa(q, k, v).unflatten(0, (batch, cells)).transpose(2, 3)  # (B, cells, size, heads, d)
        out[:, start : start + cells * size].view(attended.shape).copy_(attended)
        start += cells * size
    return out

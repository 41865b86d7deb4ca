"""The plain loops behind each kernel: the math as written in the kernels' docstrings, one query, token or column
at a time, for reading and as the oracle that `tests/ops` holds the fast kernels to. Slow by design; nothing on a
serving or training path imports them.
"""

from __future__ import annotations

import itertools
import math

import torch


def window_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, grid: int, window: int, shift: int
                     ) -> torch.Tensor:
    """q (B, h, P, d) over keys k, v (B, h, F * P, d) of F frames of a grid x grid token grid -> (B, h, P, d).

    Per query: softmax over the keys in the same rolled tile whose original positions are no more than window - 1
    apart on each axis (so none is wrapped around by the roll)."""
    P, d = q.shape[2], q.shape[3]
    frames = k.shape[2] // P
    out = torch.zeros_like(q)
    position = [(i // grid, i % grid) for i in range(P)]

    def tile(rc):
        return ((rc[0] - shift) % grid) // window, ((rc[1] - shift) % grid) // window

    for i, pi in enumerate(position):
        keys = [f * P + j for f in range(frames) for j, pj in enumerate(position)
                if tile(pi) == tile(pj) and abs(pi[0] - pj[0]) < window and abs(pi[1] - pj[1]) < window]
        scores = (q[:, :, i : i + 1] @ k[:, :, keys].mT) / d**0.5
        out[:, :, i] = (scores.softmax(-1) @ v[:, :, keys])[:, :, 0]
    return out


def linear_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """q (B, h, N, d), k (B, h, L, d), v (B, h, L, dv) -> (B, h, N, dv): each query's phi-weighted mean of the
    values, weight phi(q) . phi(k_j) with phi(x) = ELU(x) + 1."""
    def phi(x):
        return torch.where(x > 0, x + 1, torch.exp(x))

    batch, heads, queries = q.shape[:3]
    out = q.new_zeros(batch, heads, queries, v.shape[-1])
    for b, h, i in itertools.product(range(batch), range(heads), range(queries)):
        weights = torch.stack([phi(q[b, h, i]) @ phi(k[b, h, j]) for j in range(k.shape[2])])
        out[b, h, i] = (weights[:, None] * v[b, h]).sum(0) / (weights.sum() + eps)
    return out


def gdn_scan(q, k, v, q_rot, k_rot, beta, alpha, eps: float = 1e-6
             ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
    """The frame-wise gated delta rule, one head and one frame at a time in column form (`ops.gdn`'s equations):
    q, k, q_rot, k_rot (B, h, T, P, dk), v (B, h, T, P, dv), beta (B, h, T, P), alpha (B, h, T)
    -> outputs (B, h, T, P, dv) and the final state (S (B, h, dv, dk), r (B, h, dk))."""
    batch, heads, frames, tokens, dk = k.shape
    y = v.new_zeros(v.shape)
    S, r = v.new_zeros(batch, heads, v.shape[-1], dk), v.new_zeros(batch, heads, dk)
    for b, h in itertools.product(range(batch), range(heads)):
        Sn, rn = S[b, h], r[b, h]
        for t in range(frames):
            Q, K, V, Qbar, Kbar = (x[b, h, t].T for x in (q, k, v, q_rot, k_rot))  # d x P: a column per token
            a = alpha[b, h, t]
            B, Bbar, U = K * beta[b, h, t], Kbar * beta[b, h, t], V * beta[b, h, t]
            Sn = a * (Sn - (Sn @ Bbar) @ Kbar.T) + U @ Kbar.T
            rn = a * (rn - B @ (K.T @ rn)) + B @ torch.ones(tokens, dtype=v.dtype)
            y[b, h, t] = (Sn @ Qbar / (rn @ Q + eps)).T
        S[b, h], r[b, h] = Sn, rn
    return y, (S, r)


def _resample_columns(rows: torch.Tensor, column_of: list[float | None]) -> torch.Tensor:
    """rows (grid, grid, D) -> the same grid whose new column c linearly interpolates old column `column_of[c]`
    (in column-centre units; None: out of sight, zero)."""
    out = torch.zeros_like(rows)
    for col, x in enumerate(column_of):
        if x is None:
            continue
        for old in (math.floor(x), math.floor(x) + 1):
            if 0 <= old < rows.shape[1]:
                out[:, col] += max(0.0, 1 - abs(x - old)) * rows[:, old]
    return out


def yaw_warp(tokens: torch.Tensor, dtheta: float, grid: int, fov_degrees: float) -> torch.Tensor:
    """tokens (1, grid * grid, D), row-major -> (grid * grid, D): per new column its bearing turned by dtheta, the
    old column it falls on, linear interpolation between the two nearest."""
    focal = (grid / 2) / math.tan(math.radians(fov_degrees) / 2)
    column_of = []
    for col in range(grid):
        bearing = math.atan((grid / 2 - col - 0.5) / focal) + dtheta
        column_of.append(None if abs(bearing) >= math.pi / 2 else grid / 2 - focal * math.tan(bearing) - 0.5)
    return _resample_columns(tokens[0].unflatten(0, (grid, grid)), column_of).flatten(0, 1)


def pose_warp(tokens: torch.Tensor, action: tuple[float, float, float], grid: int, fov_degrees: float,
              range_m: float) -> torch.Tensor:
    """tokens (1, grid * grid, D) -> (grid * grid, D): per new column the point range_m along its ray from the
    moved pose (dx, dy, dtheta), and the old column of that point's bearing from the old pose."""
    dx, dy, dtheta = action
    focal = (grid / 2) / math.tan(math.radians(fov_degrees) / 2)
    column_of = []
    for col in range(grid):
        ray = math.atan((grid / 2 - col - 0.5) / focal) + dtheta
        px, py = dx + range_m * math.cos(ray), dy + range_m * math.sin(ray)
        column_of.append(None if px <= 0 else grid / 2 - focal * py / px - 0.5)  # tan of the old bearing: py / px
    return _resample_columns(tokens[0].unflatten(0, (grid, grid)), column_of).flatten(0, 1)

"""Yaw warp: the columns of a token grid resampled as a pinhole camera turning in place would see them.

A turn by dtheta (positive = left) moves a direction at bearing phi in the old view to
phi - dtheta in the new one. With G columns across a horizontal field of view F, column c
(centre at c + 1/2) looks along phi(c) = atan((G/2 - c - 1/2) / f), f = (G/2) / tan(F/2).
New column c' therefore shows old position x(c') = G/2 - f tan(phi(c') + dtheta), read by
linear interpolation between old column centres; directions outside the old view (or behind
the camera) read nothing. As a matrix A (N, G, G): new[c'] = sum_c A[c', c] old[c], and each
row's sum is how much of that column was seen before (1 inside, 0 where the view is new).
`pose_warp_matrix` adds the move (dx, dy) for points at one assumed range; the model's anchor is the
turn alone (the move's effect, measured: docs/results/ablations/pose_warp.md).

The field of view is the camera's own: a float serves every row (a model's configured camera), a
tensor (N,) or (1,) gives each row its own (each history came from its own camera). The float
path is the one every checkpoint was trained and measured with, kept exactly as it was.
"""

from __future__ import annotations

import math

import torch


def _bearings(grid: int, fov_degrees: float | torch.Tensor) -> tuple[float | torch.Tensor, torch.Tensor, torch.Tensor]:
    """(focal, column centres (G,), the bearing each column looks along (1, G)) of a G-column pinhole view;
    with per-row fields of view (N,), focal is (N, 1) and the bearings (N, G)."""
    centres = torch.arange(grid, dtype=torch.float32) + 0.5
    if isinstance(fov_degrees, torch.Tensor):
        fov = fov_degrees.float().reshape(-1, 1)  # (N, 1)
        focal = (grid / 2) / torch.tan(torch.deg2rad(fov) / 2)
        return focal, centres.to(fov.device), torch.atan((grid / 2 - centres.to(fov.device)) / focal)
    focal = (grid / 2) / math.tan(math.radians(fov_degrees) / 2)
    return focal, centres, torch.atan((grid / 2 - centres) / focal)[None, :]


def _resample(source: torch.Tensor, in_front: torch.Tensor, focal: float | torch.Tensor,
              centres: torch.Tensor) -> torch.Tensor:
    """Old bearings (N, G') read by the new columns -> (N, G', G) hat-interpolation weights over old columns."""
    grid = len(centres)
    x = grid / 2 - focal * torch.tan(source.clamp(-1.5, 1.5))  # (N, G') old column position
    weights = (1 - (x[..., None] - centres.to(x.device)).abs()).clamp(min=0)  # (N, G', G)
    return weights * in_front[..., None]


def yaw_warp_matrix(dtheta: torch.Tensor, grid: int, fov_degrees: float | torch.Tensor) -> torch.Tensor:
    """(N,) turns in radians -> (N, G, G) column-resampling matrices (rows: new columns)."""
    focal, centres, bearing = _bearings(grid, fov_degrees)
    source = bearing.to(dtheta.device) + dtheta.float()[:, None]  # (N, G): old bearing of each new column
    return _resample(source, source.abs() < math.pi / 2, focal, centres)


def pose_warp_matrix(actions: torch.Tensor, grid: int, fov_degrees: float | torch.Tensor,
                     range_m: float) -> torch.Tensor:
    """(N, 3) actions (dx, dy, dtheta) -> (N, G, G): the yaw warp with the move, every point `range_m` away.

    New column c' sees the point `range_m` along its ray from the new pose; it reads the old column at
    that point's bearing from the old pose, and nothing if the point is behind the old camera. As
    `range_m` grows this becomes `yaw_warp_matrix`. An arc drives toward the side it turns to, so near
    content stays in sight longer than the turn alone says, at other columns.
    """
    focal, centres, bearing = _bearings(grid, fov_degrees)
    dx, dy, dtheta = actions.float().unbind(-1)  # (N,) each
    ray = bearing.to(actions.device) + dtheta[:, None]  # (N, G): new column's direction, old frame
    px, py = dx[:, None] + range_m * torch.cos(ray), dy[:, None] + range_m * torch.sin(ray)  # the point seen
    return _resample(torch.atan2(py, px), px > 0, focal, centres)


def seen_fraction(dtheta: torch.Tensor, grid: int, fov_degrees: float | torch.Tensor) -> torch.Tensor:
    """(N,) turns -> (N, G) in [0, 1]: how much of each column of the turned view the old view showed
    (the warp matrix's row sums)."""
    return yaw_warp_matrix(dtheta, grid, fov_degrees).sum(-1)


def seen_columns(dtheta: torch.Tensor, grid: int, fov_degrees: float | torch.Tensor) -> torch.Tensor:
    """(N,) turns -> (N, G) bool: the columns of each turned view that the old view showed (more than half of)."""
    return seen_fraction(dtheta, grid, fov_degrees) > 0.5


def yaw_warp(tokens: torch.Tensor, matrix: torch.Tensor, grid: int) -> torch.Tensor:
    """Row-major tokens (B, G*G, D) of one view, warped per candidate by matrix (N, G, G) -> (N, G*G, D).

    B is 1 (broadcast to every candidate) or N.
    """
    rows = tokens.unflatten(1, (grid, grid))  # (B, rows, cols, D)
    return torch.einsum("nkc,nrcd->nrkd", matrix.to(tokens.dtype),
                        rows.expand(matrix.shape[0], -1, -1, -1)).flatten(1, 2)


def yaw_warp_latent(latent: torch.Tensor, matrix: torch.Tensor) -> torch.Tensor:
    """A latent (B, C, G, G) warped per candidate by matrix (N, G, G) -> (N, C, G, G); B is 1 or N.

    The same resampling as `yaw_warp`, on the channel-first grid the representation emits; the
    columns the turn brings into view are 0, the normalised latents' per-channel mean.
    """
    return torch.einsum("nkc,nfrc->nfrk", matrix.to(latent.dtype), latent.expand(matrix.shape[0], -1, -1, -1))

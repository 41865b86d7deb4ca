"""Linear attention with the feature map phi(x) = ELU(x) + 1.

    M = phi(K)^T V        u = sum_j phi(K_j)        L(q) = phi(q) M / (phi(q) u + eps)

(M, u) has a size independent of the number of keys, and summaries of disjoint key sets
add, which is what lets Cached-Linear keep one summary per history frame and sum them.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def phi(x: torch.Tensor) -> torch.Tensor:
    return F.elu(x) + 1


def linear_summary(k: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """k (..., L, d), v (..., L, dv) -> M (..., d, dv), u (..., d)."""
    fk = phi(k)
    return fk.mT @ v, fk.sum(-2)


def linear_read(fq: torch.Tensor, M: torch.Tensor, u: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Queries already mapped, fq = phi(q) (B, h, N, d), against a summary (B or 1, h, d, dv), (B or 1, h, d)
    -> (B, h, N, dv).

    The caller maps its queries while they are one contiguous projection: phi over a per-head view of
    it runs about 3x slower."""
    return (fq @ M) / (fq @ u[..., None] + eps)

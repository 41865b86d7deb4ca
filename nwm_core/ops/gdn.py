"""Frame-wise gated delta rule (GDN) over a sequence of P-token frames.

Per head, with B = K * beta, Bbar = Kbar * beta, U = V * beta (column = token):

    S_t = alpha_t [ S_{t-1} - (S_{t-1} Bbar_t) Kbar_t^T ] + U_t Kbar_t^T        (dv x dk)
    r_t = alpha_t [ r_{t-1} - B_t (K_t^T r_{t-1}) ] + B_t 1_P                   (dk)
    Y_t = S_t Qbar_t / (r_t^T Q_t + eps)

Frames are scanned in order, the P tokens of a frame in parallel. Here tokens are rows, so
every column-matrix product above appears transposed.
"""

from __future__ import annotations

import torch


def gdn_scan(
    q: torch.Tensor,
    k: torch.Tensor,
    v: torch.Tensor,
    q_rot: torch.Tensor,
    k_rot: torch.Tensor,
    beta: torch.Tensor,
    alpha: torch.Tensor,
    state: tuple[torch.Tensor, torch.Tensor] | None = None,
    eps: float = 1e-6,
) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
    """q, k, q_rot, k_rot (B, h, T, P, dk); v (B, h, T, P, dv); beta (B, h, T, P); alpha (B, h, T).

    Returns y (B, h, T, P, dv) and the state (S (B, h, dv, dk), r (B, h, dk)) after frame T.
    A given `state` (possibly batch 1, broadcast) continues an earlier scan.
    """
    batch, heads, frames, _, dk = k.shape
    if state is None:
        S, r = k.new_zeros(batch, heads, v.shape[-1], dk), k.new_zeros(batch, heads, dk)
    else:
        S, r = state
    b, b_rot, u = k * beta[..., None], k_rot * beta[..., None], v * beta[..., None]
    ys = []
    for t in range(frames):
        a = alpha[:, :, t, None]
        S = a[..., None] * (S - (S @ b_rot[:, :, t].mT) @ k_rot[:, :, t]) + u[:, :, t].mT @ k_rot[:, :, t]
        kr = (k[:, :, t] @ r[..., None]).squeeze(-1)  # K_t^T r_{t-1}: (B, h, P)
        r = a * (r - (b[:, :, t].mT @ kr[..., None]).squeeze(-1)) + b[:, :, t].sum(-2)
        den = (q[:, :, t] @ r[..., None]) + eps  # r_t^T Q_t: (B, h, P, 1)
        ys.append((q_rot[:, :, t] @ S.mT) / den)
    return torch.stack(ys, 2), (S, r)

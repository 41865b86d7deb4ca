"""Frame-wise gated delta rule (GDN) over a sequence of P-token frames.

Per head, with B = K * beta, Bbar = Kbar * beta, U = V * beta (column = token):

    S_t = alpha_t [ S_{t-1} - (S_{t-1} Bbar_t) Kbar_t^T ] + U_t Kbar_t^T        (dv x dk)
    r_t = alpha_t [ r_{t-1} - B_t (K_t^T r_{t-1}) ] + B_t 1_P                   (dk)
    Y_t = S_t Qbar_t / (r_t^T Q_t + eps)

Frames are scanned in order, the P tokens of a frame in parallel. Here tokens are rows, so
every column-matrix product above appears transposed. The P-token products are regrouped
so they do not sit in the sequential loop: (S Bbar) Kbar^T = S (Bbar Kbar^T) and
B (K^T r) = (B K^T) r, with the d x d matrices Bbar Kbar^T, U Kbar^T, B K^T of every frame
formed in one batched product; the loop then carries only d x d work per frame, and the
outputs of all frames are read from the stored states in one batched product.
"""

from __future__ import annotations

import torch


def _states(k, v, k_rot, beta, alpha, state):
    """The state (S, r) after each of the T frames, from `state` (None: zeros)."""
    batch, heads, frames, _, dk = k.shape
    if state is None:
        S, r = k.new_zeros(batch, heads, v.shape[-1], dk), k.new_zeros(batch, heads, dk)
    else:
        S, r = state
    b = k * beta[..., None]
    erase_S = (k_rot * beta[..., None]).mT @ k_rot  # Bbar Kbar^T per frame: (B, h, T, dk, dk)
    write_S = (v * beta[..., None]).mT @ k_rot  # U Kbar^T: (B, h, T, dv, dk)
    erase_r, write_r = b.mT @ k, b.sum(-2)  # B K^T (B, h, T, dk, dk); B 1: (B, h, T, dk)
    states = []
    for t in range(frames):
        a = alpha[:, :, t, None]
        S = a[..., None] * (S - S @ erase_S[:, :, t]) + write_S[:, :, t]
        r = a * (r - (erase_r[:, :, t] @ r[..., None]).squeeze(-1)) + write_r[:, :, t]
        states.append((S, r))
    return states


def gdn_state(
    k: torch.Tensor,
    v: torch.Tensor,
    k_rot: torch.Tensor,
    beta: torch.Tensor,
    alpha: torch.Tensor,
    state: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The state (S (B, h, dv, dk), r (B, h, dk)) after frame T of k, k_rot (B, h, T, P, dk), v (B, h, T, P, dv),
    beta (B, h, T, P), alpha (B, h, T), continuing `state` when given; no output is read (a history needs none)."""
    return _states(k, v, k_rot, beta, alpha, state)[-1]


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

    Returns y (B, h, T, P, dv) and the state (S (B, h, dv, dk), r (B, h, dk)) after frame T. A given `state`
    (possibly batch 1, broadcast) continues an earlier scan.
    """
    states = _states(k, v, k_rot, beta, alpha, state)
    S_all = torch.stack([s for s, _ in states], 2)  # (B, h, T, dv, dk)
    r_all = torch.stack([r for _, r in states], 2)  # (B, h, T, dk)
    return (q_rot @ S_all.mT) / (q @ r_all[..., None] + eps), states[-1]

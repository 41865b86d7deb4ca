"""Softmax attention split over key sets, merged exactly by log-sum-exp.

Global-Softmax attends from each candidate's target tokens to [target; history]. The
history keys are shared by all candidates (batch 1, broadcast with a stride-0 `expand`), so
they cannot be concatenated with per-candidate keys without copying them N times. Instead
each key set is attended separately and the parts are merged (flash-decoding style):

    out = sum_i exp(lse_i - lse) out_i,    lse = logsumexp_i lse_i
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def attention_lse(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Softmax attention and its log-normaliser. q (B, h, Lq, d); k, v (B, h, Lk, d) -> (B, h, Lq, d), (B, h, Lq)."""
    if q.device.type == "cpu" and q.dtype in (torch.float32, torch.bfloat16):
        # The fused CPU kernel returns the lse, keeps memory linear and reads stride-0 keys in place.
        out, lse = torch.ops.aten._scaled_dot_product_flash_attention_for_cpu(q, k, v, 0.0, False)
        return out, lse
    scores = (q @ k.mT) * q.shape[-1] ** -0.5
    return scores.softmax(-1) @ v, scores.logsumexp(-1)


def merge_attention(parts: list[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
    """Combine attention over disjoint key sets into attention over their union."""
    lse = torch.stack([lse for _, lse in parts]).logsumexp(0)  # float32 even for bfloat16 outputs
    return sum(out * (part_lse - lse).exp()[..., None] for out, part_lse in parts).to(parts[0][0].dtype)


SMALL_CELL = 64  # tokens per cell up to which bfloat16 attention on CPU takes `small_attention`


def sdpa(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """SDPA where k, v of batch 1 broadcast over q's batch as a view (never copied); bfloat16 on CPU over cells
    of at most SMALL_CELL tokens by `small_attention`. float32 is SDPA, bit for bit."""
    k, v = k.expand(q.shape[0], *k.shape[1:]), v.expand(q.shape[0], *v.shape[1:])
    if mask is None and q.device.type == "cpu" and q.dtype == torch.bfloat16 and k.shape[-2] <= SMALL_CELL:
        return small_attention(q, k, v)
    return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)


def small_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """softmax(q k^T / sqrt(d)) v as two batched matmuls and a softmax, for many short sequences: the window
    cells' 16-64 tokens. There the CPU flash kernel, which tiles for long sequences, ran 2-3x slower in
    bfloat16 (120 candidates, one core: 30 vs 13 ms for 64-token cells; a whole query 11% faster, compiled
    too). q (B, h, L, d); k, v (B, h, Lk, d) -> (B, h, L, d)."""
    return ((q * q.shape[-1] ** -0.5) @ k.mT).softmax(-1) @ v

"""Learning-rate schedule and EMA weights: the two pieces of training state besides AdamW.

Progress is a fraction in [0, 1] rather than a step so a wall-clock budget and a step budget
drive the same schedule (the trainer passes the larger of the two fractions).
"""

from __future__ import annotations

import math
import time

import torch
from torch import nn


def linear_lr(progress: float, peak: float, final: float) -> float:
    """Linear from `peak` at progress 0 to `final` at progress 1 (clamped outside)."""
    progress = min(max(progress, 0.0), 1.0)
    return peak + (final - peak) * progress


def warmup_cosine_lr(progress: float, peak: float, warmup: float = 0.05) -> float:
    """Linear warm-up over the first `warmup` of progress, then a cosine to 0 at progress 1."""
    return peak * min(1.0, (progress + 1e-3) / warmup) * 0.5 * (1 + math.cos(math.pi * progress))


def budget_progress(step: int, steps: int, since: float, seconds: float) -> float:
    """The larger of the step fraction and the fraction of `seconds` spent since `since` (perf_counter)."""
    return max(step / steps, (time.perf_counter() - since) / seconds)


class EMA:
    """Exponential moving average of a module's parameters and buffers.

    The effective decay is min(decay, (1 + n) / (10 + n)) after n updates, so a short run
    is not dominated by the random initial weights (the usual warm-up of the average).
    """

    def __init__(self, module: nn.Module, decay: float):
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"EMA decay must be in [0, 1), got {decay}")
        self.decay, self.updates = decay, 0
        self.shadow = {name: t.detach().clone().float() for name, t in module.state_dict().items()}

    def current_decay(self) -> float:
        return min(self.decay, (1 + self.updates) / (10 + self.updates))

    @torch.no_grad()
    def update(self, module: nn.Module) -> None:
        decay = self.current_decay()
        for name, value in module.state_dict().items():
            if value.is_floating_point():
                self.shadow[name].lerp_(value.detach().float(), 1.0 - decay)
            else:
                self.shadow[name].copy_(value)
        self.updates += 1

    def copy_to(self, module: nn.Module) -> nn.Module:
        module.load_state_dict(self.shadow, strict=True)
        return module

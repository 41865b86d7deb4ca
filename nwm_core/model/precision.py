"""Serving precision: a float32 model, or a bfloat16 copy of it for AMX / tensor cores.

The copy holds bfloat16 weights, so nothing is cast per call (autocast would re-cast every
weight and every LayerNorm output on every query) and activations stay bfloat16 from the
embedding to the velocity. Two things stay float32: the Fourier frequencies (an angle
2 pi w s of tens of radians would lose whole radians in bfloat16) and the Euler state the
sampler integrates (`WorldModel` returns v in x_t's dtype). The copy also folds adaLN's
1 + scale into the modulation bias (`blocks.Modulated`): one rounding instead of two, and no
pass over the tokens for the sum. Training keeps float32 weights
and uses autocast (`TrainConfig.bf16`).
"""

from __future__ import annotations

import copy

import torch

from nwm_core.errors import NwmError
from nwm_core.model.blocks import Modulated
from nwm_core.model.embed import FourierEmbed

DTYPES: dict[str, torch.dtype] = {"float32": torch.float32, "bfloat16": torch.bfloat16}
CHOICES = ("auto", *DTYPES)


def native_bfloat16(device: str | torch.device = "cpu") -> bool:
    """Whether bfloat16 matmuls run in hardware here: AMX or AVX512-BF16 on CPU, bf16 tensor cores on CUDA.
    Elsewhere bfloat16 is emulated and slower than float32."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return device.type == "cpu" and (torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())


def resolve_dtype(name: str, device: str | torch.device = "cpu") -> torch.dtype:
    """'float32', 'bfloat16', or 'auto': bfloat16 where it is native (`native_bfloat16`), else float32."""
    if name == "auto":
        return torch.bfloat16 if native_bfloat16(device) else torch.float32
    if name not in DTYPES:
        raise NwmError(f"dtype must be one of {list(CHOICES)}, got {name!r}")
    return DTYPES[name]


def inference_copy(model, dtype: torch.dtype):
    """`model` itself for float32, else an eval-mode copy in `dtype` (the original is left as it was)."""
    if dtype == model.dtype:
        return model
    cast = copy.deepcopy(model).eval().to(dtype)
    for original, module in zip(model.modules(), cast.modules()):
        if isinstance(module, FourierEmbed):
            module.freqs = original.freqs.clone()
        if isinstance(module, Modulated):
            module.fold_unit_scale()
    return cast

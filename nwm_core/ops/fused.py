"""Dense layers with bias and activation in one oneDNN call, for the bfloat16 query path on CPU.

At 120 candidates a layer's activation is 30720 tokens x 128-1152 features. `addmm` first
copies the broadcast bias into the output and then accumulates the product into it, and a
tanh-GELU is a further pass over the MLP's hidden activation costing about 4x the matmul
that produced it. oneDNN applies bias and GELU in the matmul's epilogue while each tile is
still in cache (the fusion inductor emits for the same pattern). Its epilogue evaluates the
exact erf GELU about twice as fast as the tanh approximation the model was trained with; the
two differ by at most 4.7e-4, an eighth of the bfloat16 rounding error at 1 (2^-8), so
the fused path uses erf and its output is the tanh form to within one bfloat16 rounding.
Other dtypes and devices,
training (autograd), and builds or CPUs without oneDNN bfloat16 take the plain path, so
float32 serving and training stay bit-identical to `F.linear`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

# oneDNN's bfloat16 kernels need AVX512 (BW/VL/DQ) or newer; elsewhere the plain path runs
_ONEDNN = (torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_linear_pointwise")
           and torch.ops.mkldnn._is_mkldnn_bf16_supported())
ACTIVATIONS = ("none", "gelu")  # gelu = the tanh approximation (erf on the fused bfloat16 path)


def fusable(x: torch.Tensor, weight: torch.Tensor) -> bool:
    """Whether the oneDNN call applies. Not while torch.compile traces: inductor emits the same fusion from the
    plain ops (and cannot lower the pre-fused op over weights it has not frozen)."""
    return (_ONEDNN and x.device.type == "cpu" and x.dtype == weight.dtype == torch.bfloat16
            and not torch.is_grad_enabled() and not torch.compiler.is_compiling())


def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, activation: str = "none") -> torch.Tensor:
    """activation(x W^T + b) for x (..., D_in), W (D_out, D_in) -> (..., D_out)."""
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {ACTIVATIONS}, got {activation!r}")
    if fusable(x, weight):
        algorithm = "none" if activation == "gelu" else ""  # "none": the erf GELU
        return torch.ops.mkldnn._linear_pointwise(x, weight, bias, activation, [], algorithm)
    out = F.linear(x, weight, bias)
    return F.gelu(out, approximate="tanh") if activation == "gelu" else out

"""Functional kernels, no modules and no parameters; `ops.naive` holds the plain loop each one is checked against."""

from nwm_core.ops.attention import attention_lse, merge_attention
from nwm_core.ops.gdn import gdn_scan, gdn_state
from nwm_core.ops.linear import linear_read, linear_summary, phi
from nwm_core.ops.window import (
    cell_attention,
    window_attention,
    window_cells,
    window_mask,
    window_partition,
    window_reverse,
)

__all__ = [
    "attention_lse",
    "cell_attention",
    "gdn_scan",
    "gdn_state",
    "linear_read",
    "linear_summary",
    "merge_attention",
    "phi",
    "window_attention",
    "window_cells",
    "window_mask",
    "window_partition",
    "window_reverse",
]

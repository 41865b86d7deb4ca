"""Keep freed large blocks in the heap for reuse instead of returning them to the OS.

A 120-candidate request allocates dozens of temporaries of 8-70 MB (30720 tokens x up to 1152
features). glibc serves blocks that large with mmap and unmaps them on free, so every request
page-faults its whole working set back in, and the kernel zeroes every page: about a tenth of
a request's time here, in float32 and bfloat16 alike. Raising glibc's mmap and trim thresholds
lets freed blocks be reused; the process keeps its peak footprint, as a serving process would
anyway. Call it at process start: in a process that already holds many mappings glibc may still
fall back to mmap for a large block. Linux/glibc only: elsewhere nothing changes.
"""

from __future__ import annotations

import ctypes
import ctypes.util

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters
LARGEST_BLOCK = 1 << 30  # blocks up to 1 GiB come from the heap


def retain_freed_memory() -> bool:
    """Set the thresholds for this process; True where glibc took them."""
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(M_MMAP_THRESHOLD, LARGEST_BLOCK)) and bool(mallopt(M_TRIM_THRESHOLD, 2**31 - 1))

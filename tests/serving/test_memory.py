"""serving.memory: freed large blocks stay in the process for the next request."""

import sys
from pathlib import Path

import numpy as np
import pytest

from nwm_core.serving.memory import retain_freed_memory

BLOCK = 64 * 2**20  # above glibc's default (dynamic) mmap threshold, which tops out at 32 MiB


def rss_bytes() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no VmRSS")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt and /proc are Linux's")
def test_a_freed_large_block_stays_resident_for_reuse():
    assert retain_freed_memory()
    block = np.ones(BLOCK, dtype=np.uint8)  # touched, so resident
    before = rss_bytes()
    del block
    assert before - rss_bytes() < BLOCK // 2  # not handed back to the OS: the next request reuses it

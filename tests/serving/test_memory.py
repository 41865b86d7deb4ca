"""serving.memory: freed large blocks stay in the process for the next request.

Checked in fresh interpreters, as a node process starts: in a long-lived process with many
mappings glibc may fall back to mmap for a large block whatever the threshold says.
"""

import subprocess
import sys

import pytest

PROBE = """
import sys
from pathlib import Path
import numpy as np
from nwm_core.serving.memory import retain_freed_memory

def rss():
    return next(int(l.split()[1]) * 1024 for l in Path("/proc/self/status").read_text().splitlines()
                if l.startswith("VmRSS:"))

retained = retain_freed_memory() if sys.argv[1] == "retain" else None
block = np.ones(64 * 2**20, dtype=np.uint8)  # touched, so resident; above glibc's 32 MiB mmap ceiling
before = rss()
del block
print(retained, (before - rss()) // 2**20)
"""


def freed_mib(mode: str) -> tuple[str, int]:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True).stdout
    retained, dropped = out.split()
    return retained, int(dropped)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt and /proc are Linux's")
def test_a_freed_large_block_stays_resident_for_reuse():
    assert freed_mib("default")[1] >= 60  # glibc hands a freed 64 MiB block back to the OS ...
    retained, dropped = freed_mib("retain")
    assert retained == "True" and dropped < 8  # ... unless told to keep it for the next request

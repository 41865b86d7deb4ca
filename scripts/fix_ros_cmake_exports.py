"""Point the ROS wheels' CMake exports at this machine's Python and numpy headers.

The PyPI ROS 2 wheels are built in a manylinux container, so their CMake export files name
`/opt/python/cp3XX-cp3XX/include/python3.XX` and that interpreter's numpy include dir. CMake
then fails to find Python.h when rosidl builds our interfaces. Rewriting is idempotent: a
file that no longer names /opt/python is left untouched (not even re-written).
"""

from __future__ import annotations

import re
import sys
import sysconfig
from pathlib import Path

import numpy

WHEEL_PYTHON = r"/opt/python/cp3\d+-cp3\d+"
PATTERNS = [
    (re.compile(WHEEL_PYTHON + r"/lib/python3\.\d+/site-packages/numpy/_core/include"), numpy.get_include()),
    (re.compile(WHEEL_PYTHON + r"/include/python3\.\d+"), sysconfig.get_paths()["include"]),
]


def rewrite(prefix: Path) -> int:
    changed = 0
    for path in sorted(prefix.glob("share/*/cmake/*.cmake")):
        text = path.read_text()
        new = text
        for pattern, local in PATTERNS:
            new = pattern.sub(local, new)
        if new != text:
            path.write_text(new)
            changed += 1
    return changed


if __name__ == "__main__":
    prefix = Path(sys.argv[1] if len(sys.argv) > 1 else sys.prefix)
    count = rewrite(prefix)
    if count:
        print(f"rewrote /opt/python include paths in {count} CMake export files under {prefix}")

"""Shared fixtures.

Real robot data lives in ../shared/data beside the checkout. A user's clone lacks it, so
tests that need it skip and say why; under CI (CI=true) a missing folder is a failure,
because CI must run everything.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if SHARED_DATA.is_dir():
        return SHARED_DATA
    reason = f"real-data fixtures not found at {SHARED_DATA} (only the project's workspace has them)"
    if os.environ.get("CI") == "true":
        pytest.fail(reason + "; CI must provide them")
    pytest.skip(reason)

"""Shared fixtures.

Real robot data lives in ../shared/data beside the checkout. A user's clone lacks it, so
tests that need it skip and say why; under CI (CI=true) a missing folder is a failure,
because CI must run everything.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from nwm_core.data.splits import SHARED_DATA
from nwm_core.model import ModelConfig, WorldModel
from nwm_core.representation import load_representation
from nwm_core.trained_model import TrainedModel


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if SHARED_DATA.is_dir():
        return SHARED_DATA
    reason = f"real-data fixtures not found at {SHARED_DATA} (only the project's workspace has them)"
    if os.environ.get("CI") == "true":
        pytest.fail(reason + "; CI must provide them")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def checkpoint(tmp_path_factory):
    """A tiny random-weight model on the weights-free pixel representation: fast and self-contained."""
    torch.manual_seed(0)
    representation = load_representation("pixel")
    model = WorldModel(ModelConfig.preset("tiny", latent_channels=representation.channels))
    serving = {"history_frames": 4, "euler_steps": 2, "action_prior": "go_stanford"}
    return str(TrainedModel(model, representation, "pixel", serving).save(tmp_path_factory.mktemp("ckpt") / "tiny"))


@pytest.fixture(autouse=True)
def restore_torch_threads():
    """CLIs run in-process set torch's thread count; give every later test the original."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)

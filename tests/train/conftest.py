"""Small shapes so a training step takes milliseconds: the tests check the loop, not the model."""

from __future__ import annotations

from pathlib import Path

import pytest

from nwm_core.train.trainer import TrainConfig

TINY = dict(width=32, depth=2, heads=2, context_depth=1, head_width=32, head_depth=1, head_heads=2, fourier_features=8)
TINY_FLAGS = [arg for key, value in TINY.items() for arg in ("--set", f"{key}={value}")]


@pytest.fixture
def tiny_config(tmp_path: Path):
    def make(**changes) -> TrainConfig:
        base = dict(out=tmp_path / "run" / "model", data=("synth:2@0@24",), representation="pixel", history=2,
                    max_horizon=4, batch_size=4, steps=4, overrides=dict(TINY), checkpoint_every=2, log_every=1,
                    threads=1, ema_decay=0.9)
        return TrainConfig(**{**base, **changes})

    return make

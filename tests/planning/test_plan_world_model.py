"""The planner on the real (tiny, random-weight) world model and its HistoryCache.

Plans here are 3 steps of a few candidates: enough to fork, append and slide the window, and
cheap on a 2-core CPU.
"""

from __future__ import annotations

import pytest
import torch

from nwm_core import flow
from nwm_core.model import ModelConfig, WorldModel
from nwm_core.planning import PlanConfig, plan, plan_from_history, predict
from nwm_core.planning.samplers import knots_to_steps

C, H = 8, 3


@pytest.fixture(scope="module")
def model() -> WorldModel:
    """Perturbed off its zero-initialised gates and output layer, which make a fresh model's velocity 0."""
    torch.manual_seed(0)
    model = WorldModel(ModelConfig.preset("tiny", mixer="cached_linear", latent_channels=C)).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return model


@pytest.fixture(scope="module")
def history() -> torch.Tensor:
    return torch.randn(H, C, 16, 16, generator=torch.Generator().manual_seed(1))


def snapshot(cache) -> list[torch.Tensor]:
    return [cache.anchor.clone()] + [t.clone() for block in cache.states for state in block if state is not None
                                     for t in (state.values() if isinstance(state, dict) else [state])]


@pytest.mark.parametrize("mode", ["direct", "rollout"])
def test_one_cache_build_per_planning_call(model, history, mode):
    before = model.cache_builds
    goal = torch.randn(C, 16, 16)
    result = plan_from_history(model, history, goal,
                               PlanConfig(candidates=3, top_k=2, iterations=2, steps=3, euler_steps=1, mode=mode),
                               torch.Generator().manual_seed(0))
    assert model.cache_builds - before == 1
    assert result.predicted_goal_latent.shape == (C, 16, 16) and torch.isfinite(result.predicted_goal_latent).all()
    assert 0.0 <= result.score <= 2.0


def test_rollout_leaves_the_shared_cache_as_it_was(model, history):
    cache = model.build_cache(history[None])
    before = snapshot(cache)
    plan(model, cache, torch.randn(C, 16, 16),
         PlanConfig(candidates=2, top_k=2, steps=2, euler_steps=1, mode="rollout"), torch.Generator().manual_seed(0))
    for old, new in zip(before, snapshot(cache), strict=True):
        torch.testing.assert_close(new, old, rtol=0, atol=0)


def test_rollout_on_forks_equals_rebuilding_each_candidates_window(model, history):
    """Each fork is its candidate's own sliding window: history, then its own predictions."""
    steps = H + 1  # one past the history length: the last real frame has slid out of every window
    actions = knots_to_steps(0.2 * torch.randn(2, 3, 3, generator=torch.Generator().manual_seed(2)), steps)
    got = predict(model, model.build_cache(history[None]), actions, "rollout", 1, torch.Generator().manual_seed(3))
    generator = torch.Generator().manual_seed(3)  # same noise, drawn in the same order
    window = history.expand(2, H, C, 16, 16)
    with torch.inference_mode():
        for k in range(steps):
            latent = flow.sample(model, model.build_cache(window), actions[:, k], torch.full((2,), 0.25), 1, generator)
            window = torch.cat([window[:, 1:], latent[:, None]], 1)
    torch.testing.assert_close(got, latent, rtol=1e-4, atol=1e-4)

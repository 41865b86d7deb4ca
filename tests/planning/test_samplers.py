"""Candidate samplers and the goal score."""

from __future__ import annotations

import pytest
import torch

from nwm_core.errors import RequestError
from nwm_core.planning import PRIORS, ActionPrior, goal_distance
from nwm_core.data.trajectory import arc_action
from nwm_core.planning.samplers import (
    first_round_knots, fixed_knots, initial_knots, knots_to_steps, sample_knots, velocity_step,
)


def test_line_repeats_one_step_and_curve_passes_through_its_knots():
    line = knots_to_steps(torch.tensor([[[0.3, 0.01, 0.1]]]), 8)
    assert line.shape == (1, 8, 3)
    torch.testing.assert_close(line[0], torch.tensor([0.3, 0.01, 0.1]).expand(8, 3))
    knots = torch.tensor([[[0.1, 0.0, -0.2], [0.3, 0.1, 0.0], [0.2, -0.1, 0.4]]])
    curve = knots_to_steps(knots, 8)[0]
    torch.testing.assert_close(curve[0], knots[0, 0])
    torch.testing.assert_close(curve[-1], knots[0, 2])
    k0, k1, k2 = knots[0]  # knots at steps 0, 3.5 and 7
    torch.testing.assert_close(curve[3], k0 + (3 / 3.5) * (k1 - k0))
    torch.testing.assert_close(curve[4], k1 + (0.5 / 3.5) * (k2 - k1))
    torch.testing.assert_close(curve[1] - curve[0], curve[2] - curve[1])  # linear between knots


def test_samples_follow_the_prior():
    prior = PRIORS["scand"]
    for sampler, k in (("line", 1), ("curve", 3)):
        mean, std = initial_knots(prior, sampler)
        assert mean.shape == std.shape == (k, 3)
        knots = sample_knots(mean, std, 40_000, torch.Generator().manual_seed(0))  # (n, k, 3)
        sigma = torch.tensor(prior.std)
        # 5 standard errors: a wrong mean or a variance-for-std mix-up fails by far more
        assert ((knots.mean(0) - torch.tensor(prior.mean)).abs() < 5 * sigma / 200).all()
        assert ((knots.std(0) / sigma - 1).abs() < 5 * (0.5**0.5) / 200).all()


def test_samples_centre_on_the_given_velocity():
    prior = PRIORS["go_stanford"]
    for velocity in ((0.8, 0.0), (0.3, 1.2), (0.0, 0.0), (-0.2, -0.5)):
        step = arc_action(*velocity, 0.25)
        mean, std = initial_knots(prior, "curve", velocity)
        torch.testing.assert_close(mean, torch.tensor(step, dtype=torch.float32).expand(3, 3))
        torch.testing.assert_close(std, torch.tensor(prior.std).expand(3, 3))  # the spread stays the prior's
        knots = sample_knots(mean, std, 40_000, torch.Generator().manual_seed(1))
        centre = torch.tensor(step, dtype=torch.float32)
        assert ((knots.mean(0) - centre).abs() < 5 * torch.tensor(prior.std) / 200).all()
    with pytest.raises(RequestError, match="finite"):
        velocity_step((float("nan"), 0.0))


def test_first_round_splits_between_the_velocity_and_the_prior():
    prior, velocity = PRIORS["go_stanford"], (0.0, 0.8)  # turning in place
    knots = first_round_knots(prior, "line", 40_000, torch.Generator().manual_seed(2), velocity)
    bound = 5 * torch.tensor(prior.std) / 20_000**0.5
    step = torch.tensor(arc_action(*velocity, 0.25), dtype=torch.float32)
    assert ((knots[:20_000, 0].mean(0) - step).abs() < bound).all()
    assert ((knots[20_000:, 0].mean(0) - torch.tensor(prior.mean)).abs() < bound).all()
    plain = first_round_knots(prior, "line", 10, torch.Generator().manual_seed(3))
    torch.testing.assert_close(plain, sample_knots(*initial_knots(prior, "line"), 10, torch.Generator().manual_seed(3)))


def test_fixed_knots_keep_the_motion_and_stand_still():
    step = velocity_step((0.5, 0.4))
    for sampler in ("line", "curve"):
        actions = knots_to_steps(fixed_knots(step, sampler), 8)  # (2, 8, 3)
        torch.testing.assert_close(actions[0], step.expand(8, 3))
        torch.testing.assert_close(actions[1], torch.zeros(8, 3))


def test_dataset_priors():
    assert ActionPrior.for_dataset("go_stanford").mean[0] == pytest.approx(0.12)
    assert ActionPrior.for_dataset("scand").mean[0] == pytest.approx(0.38)
    with pytest.raises(RequestError, match="go_stanford"):
        ActionPrior.for_dataset("nowhere")


def test_goal_distance_is_mean_token_cosine_distance():
    goal = torch.randn(8, 16, 16)
    assert goal_distance(goal[None], goal).item() == pytest.approx(0.0, abs=1e-6)
    assert goal_distance(3 * goal[None], goal).item() == pytest.approx(0.0, abs=1e-6)  # scale-free per token
    assert goal_distance(-goal[None], goal).item() == pytest.approx(2.0, abs=1e-6)
    half = goal.clone()
    half[:, :8] *= -1  # half the tokens opposite, half identical
    assert goal_distance(half[None], goal).item() == pytest.approx(1.0, abs=1e-6)
    flipped_channels = goal.clone()
    flipped_channels[:4] *= -1  # flips part of every token: not a token-wise 0/2 split
    assert 0.0 < goal_distance(flipped_channels[None], goal).item() < 2.0
    assert goal_distance(torch.stack([goal, -goal]), goal).shape == (2,)

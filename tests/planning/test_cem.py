"""CEM on the analytic world of conftest.py: convergence, build-once, forks, result contents."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nwm_core.errors import RequestError
from nwm_core.data.trajectory import arc_action
from nwm_core.planning import (
    PlanConfig, compose_steps, goal_distance, plan_from_history, pooled_goal_distance, predict,
)
from nwm_core.planning.cem import motion_deviation
from nwm_core.planning.samplers import knots_to_steps

# A fast left curve, about one prior std off the go_stanford mean: the best of 120 random
# candidates misses its end by 0.3-0.7 m, so refinement has something to do.
TRUE_KNOTS = torch.tensor([[[0.18, 0.0, 0.2], [0.2, 0.02, 0.3], [0.16, 0.0, 0.35]]])
TRUE_STEPS = knots_to_steps(TRUE_KNOTS, 8)[0].double().numpy()  # (8, 3)


@pytest.fixture
def goal(world):
    return world.encode(torch.as_tensor(compose_steps(TRUE_STEPS)[-1:]))[0]  # (C, 16, 16)


def endpoint_errors(poses: np.ndarray) -> np.ndarray:
    return np.linalg.norm(poses[..., -1, :2] - compose_steps(TRUE_STEPS)[-1, :2], axis=-1)


def test_direct_and_rollout_predict_the_same_endpoint(world, history):
    """Direct composes the 8 steps in SE(2) into one action; rollout steps through forks."""
    cache = world.build_cache(history[None])
    actions = knots_to_steps(torch.randn(6, 3, 3, generator=torch.Generator().manual_seed(0)) * 0.3, 8)
    direct = predict(world, cache, actions, "direct", 3, torch.Generator().manual_seed(1))
    rollout = predict(world, cache, actions, "rollout", 3, torch.Generator().manual_seed(2))
    torch.testing.assert_close(world.decode(direct), world.decode(rollout), atol=1e-3, rtol=0)
    endpoints = torch.as_tensor(compose_steps(actions.double())[:, -1])
    torch.testing.assert_close(world.decode(direct), endpoints, atol=1e-3, rtol=0)
    assert world.forks == 1
    torch.testing.assert_close(cache.pose, torch.zeros(1, 3, dtype=torch.float64))  # shared history untouched


@pytest.mark.parametrize("mode", ["direct", "rollout"])
def test_cache_is_built_once_per_planning_call(world, history, goal, mode):
    config = PlanConfig(candidates=16, iterations=3, euler_steps=2, mode=mode)
    result = plan_from_history(world, history, goal, config, torch.Generator().manual_seed(0))
    assert world.cache_builds == 1
    assert world.forks == (config.iterations + 1 if mode == "rollout" else 0)  # one per round + the plan
    assert set(result.timings) == {"cache_build_s", "sampling_s", "scoring_s", "total_s"}


@pytest.mark.parametrize("sampler", ["line", "curve"])
def test_cem_refines_the_random_candidates(world, history, goal, sampler):
    seen = []
    config = PlanConfig(iterations=3, euler_steps=2, sampler=sampler)
    result = plan_from_history(world, history, goal, config, torch.Generator().manual_seed(0),
                               on_iteration=lambda i, best: seen.append((i, best)))
    random_best = result.candidates[0][result.scores[0].argmin()]  # the no-CEM baseline
    assert endpoint_errors(result.poses) < 0.5 * endpoint_errors(compose_steps(random_best))
    assert endpoint_errors(result.poses) < 0.2  # metres, on a 1.4 m path
    assert result.score < result.scores[0].min()
    assert [i for i, _ in seen] == [1, 2, 3]
    assert all(a >= b for (_, a), (_, b) in zip(seen, seen[1:]))  # best so far never gets worse


def test_result_holds_the_plan_and_every_scored_candidate(world, history, goal):
    config = PlanConfig(candidates=30, top_k=4, iterations=2, euler_steps=2, mode="rollout")
    result = plan_from_history(world, history, goal, config, torch.Generator().manual_seed(0))
    assert result.actions.shape == result.poses.shape == (8, 3)
    np.testing.assert_allclose(result.poses, compose_steps(result.actions))
    assert result.candidates.shape == (2, 30, 8, 3) and result.scores.shape == (2, 30)
    # the elites are the last round's best, best first, and the plan is their mean
    order = np.argsort(result.scores[-1])[:4]
    np.testing.assert_array_equal(result.elites, result.candidates[-1][order])
    np.testing.assert_allclose(result.actions, result.elites.mean(0), atol=1e-6)
    expected = pooled_goal_distance(result.predicted_goal_latent[None], goal, config.goal_pools).item()
    assert result.score == pytest.approx(expected, abs=1e-6)
    assert result.stop_score == pytest.approx(result.scores[-1, -1], abs=1e-6)  # the last row stands still


def test_keep_and_stop_are_candidates_of_every_round_and_half_the_samples_follow_the_velocity(world, history, goal):
    velocity = (1.0, -0.8)  # m/s, rad/s: what odometry reports (0.25 m steps; the prior's mean is 0.12)
    step = arc_action(*velocity, 0.25)
    config = PlanConfig(candidates=200, top_k=3, iterations=2, euler_steps=1, sampler="line")
    result = plan_from_history(world, history, goal, config, torch.Generator().manual_seed(0), velocity=velocity)
    for round_ in result.candidates:
        np.testing.assert_allclose(round_[-2], np.broadcast_to(step, (8, 3)), atol=1e-6)  # keep the current motion
        np.testing.assert_array_equal(round_[-1], np.zeros((8, 3)))  # stand still
    samples = result.candidates[0, :99, 0]  # round 0's first half of samples, first steps (99, 3)
    sigma = np.array(config.prior.std)
    assert (np.abs(samples.mean(0) - step) < 5 * sigma / np.sqrt(len(samples))).all()
    assert abs(samples.mean(0)[0] - config.prior.mean[0]) > 10 * sigma[0] / np.sqrt(len(samples))  # not the prior's


def test_a_plan_never_scores_worse_than_standing_still_or_keeping_on(world, history):
    """Goal: standing where the robot is. The stop candidate wins and the stop score says so."""
    config = PlanConfig(candidates=20, top_k=1, euler_steps=2)
    result = plan_from_history(world, history, world.encode(torch.zeros(1, 3, dtype=torch.float64))[0], config,
                               torch.Generator().manual_seed(0), velocity=(0.5, 0.0))
    assert result.stop_score == pytest.approx(0.0, abs=1e-5)
    assert result.scores[0].argmin() == config.candidates - 1
    np.testing.assert_allclose(result.actions, 0.0, atol=1e-6)


def test_the_motion_prior_trades_goal_score_against_keeping_the_current_motion(world, history, goal):
    """Goal: the fast left curve. Without the prior CEM turns toward it; with a weight far above any
    goal-score difference the elites are the candidates nearest the held motion, keep first."""
    velocity = (0.5, 0.0)
    keep = arc_action(*velocity, 0.25)
    common = dict(candidates=60, top_k=3, euler_steps=2, sampler="line")
    free, held = (plan_from_history(world, history, goal, PlanConfig(**common, motion_prior_weight=w),
                                    torch.Generator().manual_seed(0), velocity=velocity) for w in (0.0, 1e6))
    np.testing.assert_array_equal(free.candidates, held.candidates)  # same samples: only the choice differs
    np.testing.assert_array_equal(free.scores, held.scores)  # the goal scores themselves are untouched
    np.testing.assert_allclose(held.elites[0], np.broadcast_to(keep, (8, 3)), atol=1e-6)
    knots = torch.as_tensor(held.candidates[0][:, :1])  # line sampler: every step is the knot
    deviation = motion_deviation(knots, torch.as_tensor(keep), torch.tensor(PlanConfig().prior.std))
    np.testing.assert_allclose(held.elites, held.candidates[0][deviation.argsort()[:3].numpy()])
    assert endpoint_errors(free.poses) < endpoint_errors(held.poses)
    assert abs(held.actions[:, 2]).max() < abs(free.actions[:, 2]).max()  # the prior holds the plan straighter


def test_motion_deviation_is_in_prior_standard_deviations():
    keep, std = torch.tensor([0.1, 0.0, 0.2]), torch.tensor([0.05, 0.01, 0.1])
    knots = torch.stack([keep.expand(3, 3), (keep + std).expand(3, 3), (keep + torch.tensor([0.0, 0.0, 0.3]))
                         .expand(3, 3)])
    torch.testing.assert_close(motion_deviation(knots, keep, std), torch.tensor([0.0, 1.0, 3.0]))


def test_pooled_goal_distance():
    goal = torch.randn(8, 16, 16)
    tokens = torch.stack([goal, goal.roll(1, dims=2)])  # the second shifted by one token column
    torch.testing.assert_close(pooled_goal_distance(tokens, goal, (1,)), goal_distance(tokens, goal))
    both = pooled_goal_distance(tokens, goal, (4, 8))
    assert both[0].item() == pytest.approx(0.0, abs=1e-6)
    assert 0 < both[1] < goal_distance(tokens, goal)[1]  # a small shift costs less once pooled


def test_same_generator_seed_same_plan(world, history, goal):
    config = PlanConfig(candidates=20, euler_steps=2)
    a, b = (plan_from_history(world, history, goal, config, torch.Generator().manual_seed(7)) for _ in range(2))
    np.testing.assert_array_equal(a.candidates, b.candidates)
    np.testing.assert_array_equal(a.actions, b.actions)


@pytest.mark.parametrize("bad", [dict(top_k=0), dict(top_k=121), dict(iterations=0), dict(euler_steps=0),
                                 dict(steps=0), dict(step_seconds=0.0), dict(sampler="spline"), dict(mode="dream"),
                                 dict(goal_pools=()), dict(goal_pools=(3,)), dict(motion_prior_weight=-1.0),
                                 dict(motion_prior_weight=float("nan"))])
def test_bad_config_is_a_request_error(bad):
    with pytest.raises(RequestError):
        PlanConfig(**bad)


def test_goal_of_the_wrong_shape_is_a_request_error(world, history):
    with pytest.raises(RequestError, match="goal latent"):
        plan_from_history(world, history, torch.zeros(16, 16), PlanConfig(candidates=4, euler_steps=1))
    with pytest.raises(RequestError, match="goal latent"):
        plan_from_history(world, history, torch.zeros(5, 16, 16), PlanConfig(candidates=4, euler_steps=1))

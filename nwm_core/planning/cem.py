"""CEM over 2 s of planar actions, every candidate reading one shared history cache.

The history is encoded once (`model.build_cache`), before planning; each CEM round samples
candidates, predicts the frame each one ends at, scores it against the goal latent and refits
the sampling Gaussian on the top-k. The plan is the final mean, as in NWM's protocol.

Closed loop needs three things the open-loop protocol does not (measured in `nwm nav-eval`):
- the robot's current twist: half the first samples are centred on the step it drives (the rest
  on the prior's mean step, so a robot at rest still considers driving on), and keeping
  that motion and standing still are candidates in every round (`samplers.fixed_knots`), so a
  plan never scores worse than either and the caller can stop when standing still wins;
- a goal score that is smooth in the pose: token-wise 1 - cos is near 0 only at the exact goal
  pose and as large 0.25 m or 15 degrees off as 5 m away (the floor's checkerboard and wall
  textures alias), so the score compares the latents average-pooled to coarse grids
  (`goal_pools`: 4 x 4 and 2 x 2 cells by default), which fall off steadily with distance and yaw.

Elites are chosen on the goal score plus `motion_prior_weight` times the squared deviation of a
candidate's knots from the current motion, in prior standard deviations (`motion_deviation`): a
Gaussian prior on the robot keeping its motion, so a weak goal score moves the plan only as far as
it has evidence for. It is off by default: with one elite and weight 1 it makes open-loop plans better
forecasts than constant velocity, and it costs closed-loop success (docs/results.md, Planning).

The goal score (`PlanConfig.goal_score`): "cosine", the pooled 1 - cos above, a similarity that is flat
past a few metres; or "learned", a `GoalDistance` network's estimate of the metres still to drive from
the predicted endpoint to the goal (`nwm train-distance`): the terminal cost that lets a 2 s horizon
head for a goal 6 m away or around a corner.

A metric goal replaces the goal score where one is known: `goal_pose`, e.g. a taught route node located by
matching the live scan to the node's (`route.scan_match`), ranks candidates by the metres from their endpoint
to it (`poses.metres_to_pose`), which the view score cannot measure a metre from the goal; the world model is then
asked only for the plan's own endpoint.

Two more inputs make the same CEM the planner's own ceiling and keep it safe:
- `forecast`: any function from candidates to endpoint latents in place of the world model, e.g. the
  synthetic renderer's true view (`nwm nav-eval --predictions truth`), scored by the very same rule;
- `obstacles`: scan returns in the start frame; candidates whose swept footprint reaches one are
  dropped before the elites are chosen (`planning.safety`), and a plan whose elite mean would is
  replaced by its best elite. Standing still is always safe.

Prediction modes (`predict`):
- direct: one prediction of the endpoint, the 8 steps composed in SE(2), at horizon 2 s;
- rollout: 8 predictions of 0.25 s, each candidate extending its own fork of the cache with its
  predicted latent; the shared history part is read, never recomputed or copied.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F

from nwm_core import flow
from nwm_core.data.trajectory import STEP_SECONDS
from nwm_core.errors import RequestError
from nwm_core.planning.poses import compose_steps, metres_to_pose
from nwm_core.planning.safety import safe_candidates
from nwm_core.planning.samplers import (
    KNOTS, PRIORS, ActionPrior, first_round_knots, fixed_knots, initial_knots, knots_to_steps, sample_knots,
    velocity_step,
)
from nwm_core.planning.scoring import goal_distance

MODES = ("direct", "rollout")
GOAL_SCORES = ("cosine", "learned")
CLEARANCE_M = 0.4  # robot radius (0.3 m, `sim.robot.ROBOT_RADIUS`) + the node's default safety_margin (0.1 m)


@dataclass(frozen=True)
class PlanConfig:
    """One planning call. Defaults are the paper's protocol but for Euler steps (50 there)."""

    candidates: int = 120
    top_k: int = 3
    iterations: int = 1  # CEM updates: sample, score, refit
    steps: int = 8
    step_seconds: float = STEP_SECONDS
    euler_steps: int = 50
    sampler: str = "curve"  # see samplers.KNOTS
    mode: str = "direct"  # see MODES
    prior: ActionPrior = PRIORS["go_stanford"]
    # token pooling of the goal score: each k pools k x k tokens (1 = token-wise); the score is the mean over them
    goal_pools: tuple[int, ...] = (4, 8)
    # elites minimise goal score + motion_prior_weight * motion_deviation (0: the goal score alone)
    motion_prior_weight: float = 0.0
    hide_unseen: bool = False  # score predictions with the newly seen columns at the latents' mean (see `predict`)
    goal_score: str = "cosine"  # see GOAL_SCORES; "learned" needs a GoalDistance passed to `plan`
    clearance_m: float = CLEARANCE_M  # with obstacles: the swept footprint keeps this far from every return

    def __post_init__(self) -> None:
        if not 1 <= self.top_k <= self.candidates:
            raise RequestError(f"top_k must be in [1, candidates={self.candidates}], got {self.top_k}")
        for name in ("iterations", "steps", "euler_steps"):
            if getattr(self, name) < 1:
                raise RequestError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.step_seconds <= 0:
            raise RequestError(f"step_seconds must be positive, got {self.step_seconds}")
        if self.sampler not in KNOTS:
            raise RequestError(f"unknown sampler {self.sampler!r}; choose one of: {', '.join(KNOTS)}")
        if self.mode not in MODES:
            raise RequestError(f"unknown mode {self.mode!r}; choose one of: {', '.join(MODES)}")
        if self.goal_score not in GOAL_SCORES:
            raise RequestError(f"unknown goal_score {self.goal_score!r}; choose one of: {', '.join(GOAL_SCORES)}")
        if not (np.isfinite(self.clearance_m) and self.clearance_m >= 0):
            raise RequestError(f"clearance_m must be finite and non-negative, got {self.clearance_m}")
        if not (np.isfinite(self.motion_prior_weight) and self.motion_prior_weight >= 0):
            raise RequestError(f"motion_prior_weight must be finite and non-negative, got {self.motion_prior_weight}")
        if not self.goal_pools or any(k < 1 or 16 % k for k in self.goal_pools):
            raise RequestError(f"goal_pools must be divisors of the 16-token grid, got {self.goal_pools}")


@dataclass(frozen=True)
class PlanResult:
    """The plan, what it predicts, and every candidate CEM scored on the way (for baselines/plots)."""

    actions: np.ndarray  # (steps, 3) per-step (dx, dy, dtheta): the mean of the last elites
    poses: np.ndarray  # (steps, 3) compose_steps(actions), start frame
    score: float  # the goal score (config.goal_score) of the plan's own prediction
    stop_score: float  # the same score of standing still in the last round (nan with fewer than 3 candidates)
    predicted_goal_latent: torch.Tensor  # (C, 16, 16) the plan's predicted endpoint
    candidates: np.ndarray  # (iterations, N, steps, 3); the last two rows keep the motion and stand still (N > 2)
    scores: np.ndarray  # (iterations, N) goal scores (elites minimise them plus the motion prior term)
    elites: np.ndarray  # (top_k, steps, 3) the last round's elites, best first
    timings: dict[str, float]  # sampling_s, scoring_s, total_s (+ cache_build_s from plan_from_history)
    unsafe: int = 0  # candidates of the last round dropped by the obstacle filter


def predict(model, cache, actions: torch.Tensor, mode: str, euler_steps: int, generator: torch.Generator,
            step_seconds: float = STEP_SECONDS, shared_noise: bool = False, hide_unseen: bool = False,
            stop: threading.Event | None = None) -> torch.Tensor:
    """Predicted latents (N, C, 16, 16) at the end of each action sequence (N, T, 3).

    `cache` holds one history (B = 1) and is left as it was: rollout works on forks of it.
    `shared_noise`: every candidate starts from the same flow noise (see `flow.sample`).
    `hide_unseen`: the columns the whole turn brings into view become the latents' mean (see `flow`).
    `stop`: see `flow.sample`.
    """
    n, steps, _ = actions.shape
    if mode == "direct":
        endpoint = torch.as_tensor(compose_steps(actions.cpu())[:, -1], dtype=actions.dtype, device=actions.device)
        horizon = torch.full((n,), steps * step_seconds, device=actions.device)
        return flow.sample(model, cache, endpoint, horizon, euler_steps, generator, shared_noise, hide_unseen, stop)
    return flow.rollout(model, cache, actions, step_seconds, euler_steps, generator, shared_noise, hide_unseen, stop)


def pooled_goal_distance(predicted: torch.Tensor, goal: torch.Tensor, pools: tuple[int, ...] = (1,)) -> torch.Tensor:
    """(N,) mean over `pools` of `goal_distance` between the latents average-pooled over k x k tokens.

    predicted (N, C, 16, 16), goal (C, 16, 16); pools (1,) is the token-wise `goal_distance`.
    """
    return torch.stack([goal_distance(F.avg_pool2d(predicted, k), F.avg_pool2d(goal[None], k)[0])
                        for k in pools]).mean(0)


def goal_scorer(config: PlanConfig, distance: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None
                ) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """The goal score of `config`, latents (N, C, 16, 16) and a goal (C, 16, 16) -> (N,), lower is nearer:
    what CEM ranks candidates by and what arrival (`planning.arrival`) thresholds, so the two agree."""
    if config.goal_score == "learned":
        if distance is None:
            raise RequestError("goal_score 'learned' needs a goal distance model; none is loaded")
        return lambda latents, goal: distance(latents, goal.to(latents)).float()
    return lambda latents, goal: pooled_goal_distance(latents, goal.to(latents), config.goal_pools)


def motion_deviation(knots: torch.Tensor, keep: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """(N,) mean squared deviation of knots (N, K, 3) from the held step `keep` (3,), in units of `std` (3,)."""
    return ((knots - keep.to(knots)) / std.to(knots)).square().mean((1, 2))


@torch.inference_mode()
def plan(model, cache, goal_latent: torch.Tensor, config: PlanConfig = PlanConfig(),
         generator: torch.Generator | None = None,
         on_iteration: Callable[[int, float], None] | None = None,
         velocity: tuple[float, float] | None = None,
         stop: threading.Event | None = None,
         distance: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
         forecast: Callable[[torch.Tensor], torch.Tensor] | None = None,
         obstacles: np.ndarray | None = None, goal_pose: np.ndarray | None = None) -> PlanResult:
    """CEM toward `goal_latent` (C, 16, 16) from the history in `cache` (built once by the caller).

    `on_iteration(iterations_done, best_score_so_far)` is called after each CEM update, e.g.
    for ROS action feedback. The node keeps its cache current and passes it here as is.
    `velocity`: the robot's (speed m/s, yaw rate rad/s) from odometry; samples are centred on it
    and keeping it is a candidate (without it: the prior's mean step).
    `stop`: see `flow.sample`; a plan ends at its next Euler step, in whichever CEM round.
    `distance`: the learned goal distance, (N, C, 16, 16), (C, 16, 16) -> (N,) metres; needed for
    config.goal_score "learned".
    `forecast`: actions (N, T, 3) -> endpoint latents (N, C, 16, 16), used instead of `model` and `cache`.
    `obstacles`: (P, 2) scan returns in the start frame (`safety.scan_points`); candidates that sweep
    within config.clearance_m of one are never elites.
    `goal_pose`: (3,) the goal's pose (x, y, yaw) in the start frame, when it is known metrically: candidates are
    ranked by `metres_to_pose` to it instead of the goal score, and only the plan is predicted.
    """
    if goal_pose is not None:
        goal_pose = np.asarray(goal_pose, dtype=np.float64)
        if goal_pose.shape != (3,) or not np.isfinite(goal_pose).all():
            raise RequestError(f"goal_pose must be a finite (x, y, yaw), got {goal_pose}")
    if goal_latent.ndim != 3:
        raise RequestError(f"goal latent must be (C, 16, 16), got {tuple(goal_latent.shape)}")
    goal_score = goal_scorer(config, distance)
    generator = generator if generator is not None else torch.Generator(goal_latent.device)
    timings = {"sampling_s": 0.0, "scoring_s": 0.0}
    start = time.perf_counter()

    def score(actions: torch.Tensor, plan_itself: bool = False) -> tuple[torch.Tensor | None, torch.Tensor]:
        """(latents or None, scores): with a metric goal the candidates are scored by metres, unpredicted."""
        if goal_pose is not None:
            metres = torch.as_tensor(metres_to_pose(actions.double().cpu().numpy(), goal_pose), dtype=torch.float32,
                                     device=actions.device)
            if not plan_itself:
                return None, metres
        t0 = time.perf_counter()
        latents = (forecast(actions) if forecast is not None else
                   predict(model, cache, actions, config.mode, config.euler_steps, generator, config.step_seconds,
                           hide_unseen=config.hide_unseen, stop=stop))
        t1 = time.perf_counter()
        if latents.shape[1:] != goal_latent.shape:
            raise RequestError(f"goal latent is {tuple(goal_latent.shape)}, "
                               f"the model predicts {tuple(latents.shape[1:])}")
        scores = goal_score(latents, goal_latent) if goal_pose is None else metres.to(latents.device)
        timings["sampling_s"] += t1 - t0
        timings["scoring_s"] += time.perf_counter() - t1
        return latents, scores

    def is_safe(actions: torch.Tensor) -> torch.Tensor:
        if obstacles is None:
            return torch.ones(len(actions), dtype=torch.bool)
        return safe_candidates(actions, obstacles, config.clearance_m).cpu()

    keep = torch.tensor(config.prior.mean) if velocity is None else velocity_step(velocity, config.step_seconds)
    fixed = fixed_knots(keep, config.sampler) if config.candidates > 2 else torch.zeros(0, KNOTS[config.sampler], 3)
    mean, std = initial_knots(config.prior, config.sampler)  # refit after every round; round 0 draws first_round_knots
    prior_std = torch.tensor(config.prior.std)
    rounds, best = [], float("inf")
    for iteration in range(config.iterations):
        n = config.candidates - len(fixed)
        samples = (first_round_knots(config.prior, config.sampler, n, generator, velocity, config.step_seconds)
                   if iteration == 0 else sample_knots(mean, std, n, generator))
        knots = torch.cat([samples, fixed.to(samples)])  # (N, K, 3): keep and stop last
        actions = knots_to_steps(knots, config.steps)  # (N, steps, 3)
        _, scores = score(actions)
        safe = is_safe(actions).to(scores.device)
        objective = scores + config.motion_prior_weight * motion_deviation(knots, keep, prior_std)
        objective = torch.where(safe, objective, torch.full_like(objective, float("inf")))
        elite = objective.topk(min(config.top_k, max(1, int(safe.sum()))), largest=False).indices  # best first
        mean, std = knots[elite].mean(0), knots[elite].std(0, correction=0)
        rounds.append((actions, scores, elite, int((~safe).sum())))
        best = min(best, scores[elite[0]].item())
        if on_iteration is not None:
            on_iteration(iteration + 1, best)

    actions, scores, elite, unsafe = rounds[-1]
    final = knots_to_steps(mean.unsqueeze(0), config.steps)  # (1, steps, 3)
    if not is_safe(final)[0]:  # the mean of safe elites can cut a corner: keep the best elite itself
        final = actions[elite[0]][None]
    latent, final_score = score(final, plan_itself=True)
    timings["total_s"] = time.perf_counter() - start
    plan_actions = final[0].double().cpu().numpy()
    return PlanResult(
        actions=plan_actions,
        poses=compose_steps(plan_actions),
        score=final_score.item(),
        stop_score=scores[-1].item() if len(fixed) else float("nan"),
        predicted_goal_latent=latent[0],
        candidates=torch.stack([r[0] for r in rounds]).double().cpu().numpy(),
        scores=torch.stack([r[1] for r in rounds]).double().cpu().numpy(),
        elites=actions[elite].double().cpu().numpy(),
        timings=timings,
        unsafe=unsafe,
    )


def plan_from_history(model, history: torch.Tensor, goal_latent: torch.Tensor, config: PlanConfig = PlanConfig(),
                      generator: torch.Generator | None = None,
                      on_iteration: Callable[[int, float], None] | None = None,
                      velocity: tuple[float, float] | None = None, fov_degrees: float | None = None,
                      **plan_inputs) -> PlanResult:
    """`plan` for callers that hold frames, not a cache (evaluation, benchmarks): history (H, C, 16, 16) from a
    camera of `fov_degrees` across the latents (None: the model's configured one).
    `plan_inputs`: `plan`'s distance, forecast and obstacles.

    Builds the cache exactly once and reports its cost as timings["cache_build_s"].
    """
    if history.ndim != 4:
        raise RequestError(f"history must be (H, C, 16, 16), got {tuple(history.shape)}")
    start = time.perf_counter()
    with torch.inference_mode():
        camera = None if fov_degrees is None else torch.tensor([float(fov_degrees)], device=history.device)
        cache = model.build_cache(history.unsqueeze(0), camera)
    build_s = time.perf_counter() - start
    result = plan(model, cache, goal_latent, config, generator, on_iteration, velocity, **plan_inputs)
    return replace(result, timings={"cache_build_s": build_s, **result.timings})

"""Candidate action sequences: a Gaussian over a few knots, interpolated to the plan's steps.

"line" has one knot (one constant step repeated); "curve" has three control points of
(dx, dy, dtheta) linearly interpolated over the steps. CEM samples knots, not steps, and refits
the Gaussian on the elites' knots, so both samplers share one code path. Given the robot's
current twist (odometry), the Gaussian starts centred on the step that twist drives instead of
the dataset's mean step, and keeping that motion and standing still are always candidates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from nwm_core.data.trajectory import STEP_SECONDS, arc_action
from nwm_core.errors import RequestError

KNOTS = {"line": 1, "curve": 3}


@dataclass(frozen=True)
class ActionPrior:
    """Mean and std of one 0.25 s step (dx m, dy m, dtheta rad) of a dataset's robot.

    dx means match the datasets' waypoint spacing (go_stanford 0.12 m, scand 0.38 m per step);
    the stds are wide enough that 120 samples cover the turns seen in 2 s of driving.
    "synthetic" is the step mean/std of the training worlds' controller (seeds 0-199, 64 steps).
    """

    mean: tuple[float, float, float]
    std: tuple[float, float, float]

    @classmethod
    def for_dataset(cls, name: str) -> "ActionPrior":
        if name not in PRIORS:
            raise RequestError(f"no action prior for dataset {name!r}; known: {', '.join(sorted(PRIORS))}")
        return PRIORS[name]


PRIORS = {
    "go_stanford": ActionPrior(mean=(0.12, 0.0, 0.0), std=(0.06, 0.03, 0.15)),
    "scand": ActionPrior(mean=(0.38, 0.0, 0.0), std=(0.15, 0.05, 0.10)),
    "synthetic": ActionPrior(mean=(0.16, 0.0, 0.0), std=(0.11, 0.02, 0.21)),
}


def velocity_step(velocity: tuple[float, float], step_seconds: float = STEP_SECONDS) -> torch.Tensor:
    """(3,) the (dx, dy, dtheta) step of holding (speed m/s, yaw rate rad/s) for one step: the exact arc."""
    speed, yaw_rate = (float(v) for v in velocity)
    if not (np.isfinite(speed) and np.isfinite(yaw_rate)):
        raise RequestError(f"velocity must be finite (speed, yaw rate), got {velocity}")
    return torch.tensor(arc_action(speed, yaw_rate, step_seconds), dtype=torch.float32)


def initial_knots(prior: ActionPrior, sampler: str, velocity: tuple[float, float] | None = None,
                  step_seconds: float = STEP_SECONDS) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and std (K, 3) of the knots before any CEM update: the prior's std at every knot, centred on the
    prior's mean step, or, given the robot's (speed, yaw rate), on the step that keeping it drives."""
    shape = (KNOTS[sampler], 3)
    mean = torch.tensor(prior.mean) if velocity is None else velocity_step(velocity, step_seconds)
    return mean.expand(shape).clone(), torch.tensor(prior.std).expand(shape).clone()


def first_round_knots(prior: ActionPrior, sampler: str, n: int, generator: torch.Generator,
                      velocity: tuple[float, float] | None = None, step_seconds: float = STEP_SECONDS) -> torch.Tensor:
    """(n, K, 3) CEM's first samples: from the prior, or, given the robot's (speed, yaw rate), the first half centred on
    the step it drives and the rest on the prior's mean step (a robot at rest still considers driving on)."""
    mean, std = initial_knots(prior, sampler)
    if velocity is None:
        return sample_knots(mean, std, n, generator)
    moving, _ = initial_knots(prior, sampler, velocity, step_seconds)
    half = (n + 1) // 2
    return torch.cat([sample_knots(moving, std, half, generator), sample_knots(mean, std, n - half, generator)])


def fixed_knots(keep_step: torch.Tensor, sampler: str) -> torch.Tensor:
    """(2, K, 3) knots of the two candidates every CEM round scores besides its samples: holding `keep_step` (3,),
    the current motion (row 0), and standing still (row 1, all zeros)."""
    keep = keep_step.to(torch.float32).expand(KNOTS[sampler], 3)
    return torch.stack([keep, torch.zeros_like(keep)])


def sample_knots(mean: torch.Tensor, std: torch.Tensor, n: int, generator: torch.Generator) -> torch.Tensor:
    """n knot sets (n, K, 3) from the Gaussian (K, 3) mean / std."""
    noise = torch.randn((n, *mean.shape), generator=generator, device=generator.device)
    return mean.to(noise) + std.to(noise) * noise


def knots_to_steps(knots: torch.Tensor, steps: int) -> torch.Tensor:
    """Per-step actions (N, steps, 3) linearly interpolated through the knots (N, K, 3).

    Knots sit at the first and last steps and evenly between; one knot gives a constant step.
    """
    return F.interpolate(knots.transpose(1, 2), size=steps, mode="linear", align_corners=True).transpose(1, 2)

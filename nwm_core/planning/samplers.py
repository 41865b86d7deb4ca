"""Candidate action sequences: a Gaussian over a few knots, interpolated to the plan's steps.

"line" has one knot (one constant step repeated); "curve" has three control points of
(dx, dy, dtheta) linearly interpolated over the steps. CEM samples knots, not steps, and refits
the Gaussian on the elites' knots, so both samplers share one code path.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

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


def initial_knots(prior: ActionPrior, sampler: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and std (K, 3) of the knots before any CEM update: the prior at every knot."""
    shape = (KNOTS[sampler], 3)
    return torch.tensor(prior.mean).expand(shape).clone(), torch.tensor(prior.std).expand(shape).clone()


def sample_knots(mean: torch.Tensor, std: torch.Tensor, n: int, generator: torch.Generator) -> torch.Tensor:
    """n knot sets (n, K, 3) from the Gaussian (K, 3) mean / std."""
    noise = torch.randn((n, *mean.shape), generator=generator, device=generator.device)
    return mean.to(noise) + std.to(noise) * noise


def knots_to_steps(knots: torch.Tensor, steps: int) -> torch.Tensor:
    """Per-step actions (N, steps, 3) linearly interpolated through the knots (N, K, 3).

    Knots sit at the first and last steps and evenly between; one knot gives a constant step.
    """
    return F.interpolate(knots.transpose(1, 2), size=steps, mode="linear", align_corners=True).transpose(1, 2)

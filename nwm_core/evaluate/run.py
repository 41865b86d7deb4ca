"""Run the protocol for one model: per dataset and horizon, the model, its baselines and its corruptions.

Every condition of one (dataset, horizon) uses the same anchors and the same generator seed,
so the model, the zero-action baseline and each corruption see identical noise and their
per-sample differences are paired. Copy-last-frame predicts the last history latent; it is
decoded like every prediction, so image metrics compare world models, not the decoder.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from tqdm import tqdm

from nwm_core.data.trajectory import STEP_SECONDS
from nwm_core.evaluate.metrics import all_metrics
from nwm_core.evaluate.protocol import Batch, EvalSet, choose_anchors, direct, make_batch, rollout

METHODS = ("model", "copy_last", "zero_action")
CORRUPTIONS = ("zero", "shuffle", "sign_flip", "wrong_horizon")


@dataclass
class Cell:
    """Per-sample metrics of every method at one (dataset, mode, horizon), plus the episode of each sample."""

    episodes: np.ndarray
    metrics: dict[str, dict[str, np.ndarray]]  # method or corruption -> metric -> (N,)


@dataclass
class ModelRun:
    cells: dict[tuple[str, str, float], Cell] = field(default_factory=dict)  # (dataset, mode, seconds)
    # dataset -> seconds -> too-short trajectories
    skipped: dict[str, dict[float, list[str]]] = field(default_factory=dict)
    grids: dict[str, list] = field(default_factory=dict)  # dataset -> [(history images, predicted, truth)]


def _score(trained, latents: torch.Tensor, batch: Batch) -> dict[str, np.ndarray]:
    return all_metrics(latents, batch.truth, trained.representation.decode(latents), batch.truth_images)


def _shuffled(n: int, seed: int) -> torch.Tensor:
    """A seeded permutation that moves every row (a rotation when n > 1), so no action stays with its sample."""
    perm = np.random.default_rng(seed).permutation(n)
    index = np.empty(n, dtype=np.int64)
    index[perm] = np.roll(perm, -1)
    return torch.as_tensor(index)


def evaluate_model(trained, eval_sets: list[EvalSet], horizons: list[float], samples: int, euler_steps: int,
                   history: int, modes=("direct", "rollout"), seed: int = 0, grid_rows: int = 4,
                   hide_unseen: bool = False, diagnostics: bool = True) -> ModelRun:
    """`diagnostics=False` predicts only the model's Direct cell beside copy-last (no zero action or corruptions):
    what a caller that reads nothing else (`real_eval`) pays for."""
    model, run = trained.model, ModelRun()
    steps_of = {h: int(round(h / STEP_SECONDS)) for h in horizons}
    for eval_set in eval_sets:
        anchors = choose_anchors(eval_set, history, sorted(set(steps_of.values())), samples, seed)
        run.skipped[eval_set.name] = {h: anchors.skipped[steps_of[h]] for h in horizons}
        for h in tqdm(horizons, desc=f"eval {eval_set.name}", unit="horizon"):
            k = steps_of[h]
            if not anchors.chosen[k]:
                continue
            batch = make_batch(eval_set, anchors.chosen[k], history, k)
            cell_seed = seed * 7919 + k
            last = _score(trained, batch.last, batch)
            if "direct" in modes:
                cell, images = _direct_cell(trained, batch, h, euler_steps, cell_seed, last, hide_unseen, diagnostics)
                run.cells[(eval_set.name, "direct", h)] = cell
                if eval_set.name not in run.grids:  # the first (shortest) horizon a dataset has
                    run.grids[eval_set.name] = [(eval_set.images[k_][now - history + 1 : now + 1], images[i],
                                                 batch.truth_images[i])
                                                for i, (k_, now) in enumerate(anchors.chosen[k][:grid_rows])]
            if "rollout" in modes:
                predicted = rollout(model, batch.history, batch.step_actions, euler_steps, cell_seed, hide_unseen,
                                    batch.fov_degrees)
                zeroed = rollout(model, batch.history, torch.zeros_like(batch.step_actions), euler_steps, cell_seed,
                                 hide_unseen, batch.fov_degrees)
                run.cells[(eval_set.name, "rollout", h)] = Cell(batch.episodes, {
                    "model": _score(trained, predicted, batch), "copy_last": last,
                    "zero_action": _score(trained, zeroed, batch)})
    return run


def _direct_cell(trained, batch: Batch, h: float, euler: int, seed: int, last: dict,
                 hide_unseen: bool = False, diagnostics: bool = True) -> tuple[Cell, np.ndarray]:
    """The Direct cell and the model's decoded predictions (for the grid)."""
    model, n = trained.model, len(batch.endpoint)
    def go(endpoint, seconds=h):
        return _score(trained, direct(model, batch.history, endpoint, seconds, euler, seed, hide_unseen,
                                      batch.fov_degrees), batch)
    predicted = direct(model, batch.history, batch.endpoint, h, euler, seed, hide_unseen, batch.fov_degrees)
    images = trained.representation.decode(predicted)
    metrics = {"model": all_metrics(predicted, batch.truth, images, batch.truth_images), "copy_last": last}
    if not diagnostics:
        return Cell(batch.episodes, metrics), images
    metrics["zero_action"] = go(torch.zeros_like(batch.endpoint))
    metrics |= {"zero": metrics["zero_action"], "shuffle": go(batch.endpoint[_shuffled(n, seed)]),
                "sign_flip": go(-batch.endpoint), "wrong_horizon": go(batch.endpoint, 2 * h)}
    return Cell(batch.episodes, metrics), images

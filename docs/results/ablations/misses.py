"""Where the default's mirrored-pair misses lie at 2 s: how different were the two truths where it looked?

A pair check asks the prediction for a left arc to be nearer the left arc's true view than the right
arc's. As served, the columns a turn brings into view are hidden (the latents' mean, equally far from
every truth), so the check is decided on the columns the last frame still shows. This script sets the
default's margin on each check (d(P, mirrored truth) - d(P, own truth), > 0 = right) beside the gap
the check can resolve there (the two truths' distance over those columns). Tuning worlds only (seeds
900000+, history 1, as served):

    .venv/bin/python docs/results/ablations/misses.py > docs/results/ablations/misses.md
"""

from __future__ import annotations

import numpy as np
import torch

from nwm_core.data.splits import SERVING_SEED
from nwm_core.evaluate.counterfactual import FAN, PAIRS, fan_starts, model_predictor, score_fan
from nwm_core.ops.warp import seen_fraction
from nwm_core.trained_model import load_trained_model

WORLDS, SECONDS = 24, 2.0


def main() -> None:
    trained = load_trained_model(None)
    serving = trained.serving
    starts = fan_starts(trained.representation, WORLDS, serving["history_frames"], (SECONDS,),
                        first_seed=SERVING_SEED)
    model = score_fan(starts, model_predictor(trained.model, serving["euler_steps"],
                                              hide_unseen=serving["hide_unseen"]),
                      trained.representation, SECONDS, image_metrics=False)
    # the truths as predictions: their distances over each action's seen columns are the resolvable gap
    truths = [score_fan([s], lambda history, actions, seconds, s=s: s.truth[seconds], trained.representation,
                        SECONDS, image_metrics=False).cross_seen[0] for s in starts]
    print(f"The embedded default's 2 s mirrored-pair checks on {len(starts)} starts in {WORLDS} tuning worlds "
          f"(seeds {SERVING_SEED}+), as served (history {serving['history_frames']}, Euler "
          f"{serving['euler_steps']}, new columns hidden). Gap: the two truths' latent distance over the "
          "columns the prediction's turn keeps in sight; margin: d(P, mirrored truth) - d(P, own truth).\n")
    grid = starts[0].truth[SECONDS].shape[-1]
    print("| pair | columns in sight | checks | misses | worlds with a miss | gap, hits (median) | "
          "gap, misses (median) | misses among the smallest fifth of gaps |")
    print("|---|---|---|---|---|---|---|---|")
    for name, (left, right) in PAIRS.items():
        checks = [(i, own, other) for i in range(len(starts)) for own, other in ((left, right), (right, left))]
        margin = np.array([model.cross[i, own, other] - model.cross[i, own, own] for i, own, other in checks])
        gap = np.array([truths[i][own, other] for i, own, other in checks])
        missed = margin <= 0
        smallest = gap <= np.quantile(gap, 0.2)
        worlds = {starts[i].episode for (i, _, _), m in zip(checks, missed) if m}
        turn = torch.tensor([np.radians(FAN[left].yaw_degrees * SECONDS)])
        in_sight = float(seen_fraction(turn, grid, trained.model.cfg.fov_degrees).sum())
        print(f"| {name} (±{FAN[left].yaw_degrees * SECONDS:g}°) | {in_sight:.1f} of {grid} | {len(checks)} | "
              f"{int(missed.sum())} | {len(worlds)} | {np.median(gap[~missed]):.3f} | "
              f"{np.median(gap[missed]) if missed.any() else float('nan'):.3f} | "
              f"{int((missed & smallest).sum())} of {int(missed.sum())} |")


if __name__ == "__main__":
    main()

"""Would a different hidden-column mask decide more ±64° arcs? The default as served, masks side by side.

As served, the columns an action's turn brings into view are scaled by how much of them the last frame
showed (`WorldModel.hide_unseen`). The token cosine ignores a scale, so a boundary column that is partly
new counts in full; and an arc also moves the camera, so near content sits at other columns than the turn
alone says (`ops.warp.pose_warp_matrix`). Each mask below multiplies the same unmasked prediction (the same
starts and flow noise), and its paired gain over the served mask is given. Tuning worlds only (seeds
900000+):

    .venv/bin/python docs/results/ablations/serving_masks.py --worlds 96 > docs/results/ablations/serving_masks.md
"""

from __future__ import annotations

import argparse
from typing import Callable

import torch

from nwm_core.data.splits import SERVING_SEED
from nwm_core.evaluate.counterfactual import (HORIZONS, PAIRS, fan_actions, fan_starts, model_predictor,
                                             pair_accuracy, paired_gain, score_fan)
from nwm_core.ops.warp import pose_warp_matrix, seen_fraction
from nwm_core.trained_model import load_trained_model

Mask = Callable[[torch.Tensor], torch.Tensor]  # actions (K, 3) -> column weights (K, G)


def masks(grid: int, fov: float) -> dict[str, Mask]:
    def turn(actions):
        return seen_fraction(actions[:, 2], grid, fov)

    def harder(threshold):
        return lambda actions: turn(actions) * (turn(actions) > threshold)

    def moved(range_m):
        return lambda actions: pose_warp_matrix(actions, grid, fov, range_m).sum(-1).clamp(max=1)

    return {"the turn's seen fraction (served)": turn, "none hidden": lambda actions: torch.ones(len(actions), grid),
            **{f"seen fraction, 0 at or below {t:g}": harder(t) for t in (0.25, 0.5, 0.75, 0.99)},
            **{f"the move at {r:g} m": moved(r) for r in (1.5, 3.0, 6.0)},
            "turn or move at 3 m (max)": lambda a: torch.maximum(turn(a), moved(3.0)(a)),
            "turn and move at 3 m (min)": lambda a: torch.minimum(turn(a), moved(3.0)(a))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worlds", type=int, default=96)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    trained = load_trained_model(None)
    serving, cfg = trained.serving, trained.model.cfg
    starts = fan_starts(trained.representation, args.worlds, serving["history_frames"], first_seed=SERVING_SEED)
    model = model_predictor(trained.model, serving["euler_steps"], hide_unseen=False)
    # one unmasked prediction per start and horizon, shared by every mask (a start's history is one tensor)
    unmasked = {(s.history.data_ptr(), h): model(s.history[None], fan_actions(h), h) for s in starts for h in HORIZONS}
    print(f"The embedded default on {len(starts)} starts in {args.worlds} tuning worlds (seeds {SERVING_SEED}+), "
          f"history {serving['history_frames']}, Euler {serving['euler_steps']}; one unmasked prediction per start "
          "times each mask. Pair accuracy pools the four mirrored pairs; per-pair columns name the left action "
          "(deg/s); gain: paired over the served mask, 95% world-bootstrap interval.\n")
    print("| mask | " + " | ".join(f"{h:g} s pairs | " + " | ".join(p.split("/")[0] for p in PAIRS)
                                     for h in HORIZONS) + " | 2 s pair gain |")
    print("|---|" + "---|" * (len(HORIZONS) * (len(PAIRS) + 1) + 1))
    served = None
    for name, mask in masks(cfg.grid, cfg.fov_degrees).items():
        def predict(history, actions, seconds, mask=mask):
            return unmasked[history.data_ptr(), seconds] * mask(actions)[:, None, None, :]

        scores = {h: score_fan(starts, predict, trained.representation, h, image_metrics=False) for h in HORIZONS}
        cells = []
        for h, s in scores.items():
            pooled = pair_accuracy(s, PAIRS.values())
            cells.append(f"{pooled['mean']:.3f} [{pooled['low']:.3f}, {pooled['high']:.3f}] | "
                         + " | ".join(f"{pair_accuracy(s, [ij])['mean']:.3f}" for ij in PAIRS.values()))
        served = served or scores
        gain = paired_gain(scores, served)["2s"]["pair_accuracy"]
        print(f"| {name} | " + " | ".join(cells)
              + f" | {gain['mean']:+.3f} [{gain['low']:+.3f}, {gain['high']:+.3f}] |", flush=True)


if __name__ == "__main__":
    main()

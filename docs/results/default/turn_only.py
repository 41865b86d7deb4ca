"""How far the geometry alone gets on the counterfactual fan: the turn-only baseline.

Its prediction for an action is the last history latent with its columns turned by the action's
dtheta through the pinhole geometry (`ops.warp`, the model's own anchor), and the columns the turn
brings into view set to 0, the per-channel mean of the normalised latents. It knows nothing the
last frame did not show and ignores the forward motion. Pair accuracy on the same held-out worlds
as `nwm eval` (seeds 920000+, 24 worlds, history 1) says how much of the left/right decision the
visible part of the view carries by itself; what a model scores above it, it has inferred.

    .venv/bin/python docs/results/default/turn_only.py > docs/results/default/turn_only.md
"""

from __future__ import annotations

import torch

from nwm_core.evaluate.counterfactual import copy_last, fan_starts, model_predictor, pair_table, score_fan
from nwm_core.ops.warp import yaw_warp_latent, yaw_warp_matrix
from nwm_core.trained_model import load_trained_model

WORLDS, HISTORY, HORIZONS = 24, 1, (1.0, 2.0)


def turn_only(fov_degrees: float):
    def predict(history: torch.Tensor, actions: torch.Tensor, seconds: float) -> torch.Tensor:
        last = history[:, -1]  # (1, C, G, G)
        matrix = yaw_warp_matrix(actions[:, 2], last.shape[-1], fov_degrees)  # (K, G, G): new column <- old columns
        return yaw_warp_latent(last, matrix)  # unseen columns: all-zero rows of the matrix
    return predict


def main() -> None:
    trained = load_trained_model(None)
    starts = fan_starts(trained.representation, WORLDS, HISTORY, HORIZONS)
    predictors = {"model": model_predictor(trained.model, trained.serving["euler_steps"]),
                  "turn-only": turn_only(trained.model.cfg.fov_degrees), "copy-last": copy_last}
    print(f"Pair accuracy on {len(starts)} starts in {WORLDS} held-out worlds (history {HISTORY}); "
          "95% world-bootstrap intervals.\n")
    print(pair_table({h: {name: score_fan(starts, p, trained.representation, h, image_metrics=False)
                          for name, p in predictors.items()} for h in HORIZONS}))


if __name__ == "__main__":
    main()

"""How far the geometry alone gets on the counterfactual fan: the turn-only baseline.

Its prediction for an action is the last history latent with its columns turned by the action's
dtheta through the pinhole geometry (`ops.warp`, the model's own anchor), and the columns the turn
brings into view set to 0, the per-channel mean of the normalised latents. It knows nothing the
last frame did not show and ignores the forward motion. Pair accuracy on the same held-out worlds
and starts as `nwm eval` (seeds 920000+, 96 worlds, starts drawn for 8 history frames, the model as
served) says how much of the left/right decision the visible part of the view carries by itself; what
a model scores above it, it has inferred.

    .venv/bin/python docs/results/default/turn_only.py > docs/results/default/turn_only.md
"""

from __future__ import annotations

import torch

from nwm_core.evaluate.counterfactual import (TEST_WORLDS, copy_last, fan_starts, model_predictor, pair_table,
                                              read_last, score_fan, history_for_test_starts)
from nwm_core.ops.warp import yaw_warp_latent, yaw_warp_matrix
from nwm_core.trained_model import load_trained_model

HORIZONS = (1.0, 2.0)


def turn_only(fov_degrees: float):
    def predict(history: torch.Tensor, actions: torch.Tensor, seconds: float) -> torch.Tensor:
        last = history[:, -1]  # (1, C, G, G)
        matrix = yaw_warp_matrix(actions[:, 2], last.shape[-1], fov_degrees)  # (K, G, G): new column <- old columns
        return yaw_warp_latent(last, matrix)  # unseen columns: all-zero rows of the matrix
    return predict


def main() -> None:
    trained = load_trained_model(None)
    history = trained.serving["history_frames"]
    start_history = history_for_test_starts(history)
    starts = read_last(fan_starts(trained.representation, TEST_WORLDS, start_history, HORIZONS), history)
    predictors = {"model": model_predictor(trained.model, trained.serving["euler_steps"],
                                           hide_unseen=trained.serving["hide_unseen"]),
                  "turn-only": turn_only(trained.model.cfg.fov_degrees), "copy-last": copy_last}
    print(f"Pair accuracy on {len(starts)} starts in {TEST_WORLDS} held-out worlds (drawn for "
          f"{start_history} history frames; the model, as served, reads {history}); "
          "95% world-bootstrap intervals.\n")
    print(pair_table({h: {name: score_fan(starts, p, trained.representation, h, image_metrics=False)
                          for name, p in predictors.items()} for h in HORIZONS}))


if __name__ == "__main__":
    main()

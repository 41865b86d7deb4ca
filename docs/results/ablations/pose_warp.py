"""Does the forward motion matter to the left/right decision? The turn-only anchor against a pose warp.

The model's anchor (`ops.warp`) turns the last latent's columns by the action's dtheta alone. On a
2 s arc of 64 degrees the robot also moves about 1.2 m forward and 0.75 m toward the side it turns
to, so near content stays in sight longer than the turn alone says, at other columns. The pose warp
(`ops.warp.pose_warp_matrix`) reads each new column along its ray from the new pose, at an assumed
range of D metres, and looks up the old column at that point's bearing (D -> infinity is the
turn-only warp). Both know nothing the last frame did not show, and the columns they cannot read
stay 0, the normalised latents' mean, as served.

Measured on the tuning worlds (seeds 900000+, history 1), never the test worlds, so the range is
chosen where it may be:

    .venv/bin/python docs/results/ablations/pose_warp.py > docs/results/ablations/pose_warp.md
"""

from __future__ import annotations

import torch

from nwm_core.data.splits import SERVING_SEED
from nwm_core.evaluate.counterfactual import fan_starts, model_predictor, pair_table, score_fan
from nwm_core.ops.warp import pose_warp_matrix, yaw_warp_latent, yaw_warp_matrix
from nwm_core.trained_model import load_trained_model

WORLDS, HISTORY, HORIZONS = 24, 1, (1.0, 2.0)
RANGES_M = (1.5, 2.0, 3.0, 4.0, 6.0, 10.0)


def warp_predictor(fov_degrees: float, range_m: float | None):
    def predict(history: torch.Tensor, actions: torch.Tensor, seconds: float) -> torch.Tensor:
        last = history[:, -1]  # (1, C, G, G)
        grid = last.shape[-1]
        matrix = (yaw_warp_matrix(actions[:, 2], grid, fov_degrees) if range_m is None
                  else pose_warp_matrix(actions, grid, fov_degrees, range_m))
        return yaw_warp_latent(last, matrix)
    return predict


def main() -> None:
    trained = load_trained_model(None)
    fov = trained.model.cfg.fov_degrees
    starts = fan_starts(trained.representation, WORLDS, HISTORY, HORIZONS, first_seed=SERVING_SEED)
    serving = trained.serving
    predictors = {"default model, as served": model_predictor(trained.model, serving["euler_steps"],
                                                              hide_unseen=serving["hide_unseen"]),
                  "turn only": warp_predictor(fov, None),
                  **{f"pose, {d:g} m": warp_predictor(fov, d) for d in RANGES_M}}
    print(f"Pair accuracy of geometry alone (no model) on {len(starts)} starts in {WORLDS} tuning worlds "
          f"(seeds {SERVING_SEED}+, history {HISTORY}); unreadable columns at the latents' mean; 95% "
          "world-bootstrap intervals. The default model as served is there for scale.\n")
    print(pair_table({h: {name: score_fan(starts, p, trained.representation, h, image_metrics=False)
                          for name, p in predictors.items()} for h in HORIZONS}))


if __name__ == "__main__":
    main()

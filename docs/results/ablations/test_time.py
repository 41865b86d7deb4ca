"""Can serving alone separate the mirrored turns better? Two test-time averages of the default model.

Five fine-tunes moved the 2 s pairs by at most +0.011, so before a new pathway is trained, the cheap
levers at serving: the mean of two predictions from different flow noise, and the mean of the
prediction with its mirror image. The mirror needs the mirrored world: the last frame flipped
left-right and encoded, the action mirrored (dx, -dy, -dtheta), and the prediction decoded, flipped
back and encoded again. Flipping the latent grid instead is no mirror: the autoencoder is far from
flip-equivariant, which the first line of the output measures. Every prediction is hidden as
served. Each costs twice the model calls.

Tuning worlds only (seeds 900000+, history 1):

    .venv/bin/python docs/results/ablations/test_time.py > docs/results/ablations/test_time.md
"""

from __future__ import annotations

import numpy as np
import torch

from nwm_core.data.splits import SERVING_SEED
from nwm_core.data.trajectory import mirror_action
from nwm_core.evaluate.counterfactual import fan_starts, model_predictor, pair_table, score_fan
from nwm_core.planning.scoring import goal_distance
from nwm_core.trained_model import load_trained_model

WORLDS, HISTORY, HORIZONS = 24, 1, (1.0, 2.0)


def main() -> None:
    trained = load_trained_model(None)
    model, representation, euler = trained.model, trained.representation, trained.serving["euler_steps"]
    starts = fan_starts(representation, WORLDS, HISTORY, HORIZONS, first_seed=SERVING_SEED)
    mirrored_history = {s.history.data_ptr(): representation.encode(s.image[None, :, ::-1].copy())[None]
                        for s in starts}  # (1, 1, C, G, G): the last frame's mirror image, encoded; by start

    def mirrored(latents: torch.Tensor) -> torch.Tensor:
        return representation.encode(representation.decode(latents)[:, :, ::-1].copy())

    whole = [model_predictor(model, euler, seed) for seed in (0, 1)]  # unhidden: averaged first, hidden after

    @torch.inference_mode()
    def noise_average(history, actions, seconds):
        mean = (whole[0](history, actions, seconds) + whole[1](history, actions, seconds)) / 2
        return model.hide_unseen(mean, actions[:, 2])

    @torch.inference_mode()
    def mirror_average(history, actions, seconds):
        mirror = torch.as_tensor(mirror_action(actions.numpy()), dtype=actions.dtype)
        other = mirrored(whole[0](mirrored_history[history.data_ptr()], mirror, seconds))
        return model.hide_unseen((whole[0](history, actions, seconds) + other) / 2, actions[:, 2])

    flips = [float(goal_distance(mirrored_history[s.history.data_ptr()][0], s.history[-1].flip(-1)))
             for s in starts]
    print(f"Autoencoder flip-equivariance: 1 - cos between the flipped frame's latent and the flipped latent, "
          f"mean over {len(starts)} starts: {np.mean(flips):.3f} (two mirrored 2 s truths differ by about 0.6-1.1).\n")
    predictors = {"as served": model_predictor(model, euler, hide_unseen=True),
                  "two noise draws, averaged": noise_average, "with its mirror image, averaged": mirror_average}
    print(f"The default model's pair accuracy on {len(starts)} starts in {WORLDS} tuning worlds (seeds "
          f"{SERVING_SEED}+, history {HISTORY}, Euler {euler}, new columns hidden); 95% world-bootstrap intervals.\n")
    print(pair_table({h: {name: score_fan(starts, p, representation, h, image_metrics=False)
                          for name, p in predictors.items()} for h in HORIZONS}))


if __name__ == "__main__":
    main()

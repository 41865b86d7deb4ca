"""Where the 2 s pair accuracy is lost: in the columns the last frame still shows, or in the new ones.

On the tuning worlds (seeds 900000+, as the ablation table). Two model-free rows: the turn-only
origin (the last latent turned by dtheta, new columns 0, `ops.warp`), and the same origin with the
new columns filled with the last frame's mean token: familiar content where the view is new. Per
checkpoint: the model; the model with its new columns set to 0 (only what it says about the seen
columns counts: a 0 token is equally far from every truth under the token cosine); and the origin
with the model's new columns pasted in (only what it says about the new columns counts).

    .venv/bin/python docs/results/ablations/decompose.py out/ablations/C_warp ... > docs/results/ablations/decompose.md
"""

from __future__ import annotations

import sys

import torch

from nwm_core.data.splits import SERVING_SEED
from nwm_core.evaluate.counterfactual import FAN, PAIRS, fan_starts, model_predictor, pair_accuracy, score_fan
from nwm_core.model import ModelConfig
from nwm_core.ops.warp import yaw_warp_latent, yaw_warp_matrix
from nwm_core.trained_model import load_trained_model

WORLDS, HISTORY, SECONDS = 24, 2, 2.0
DEFAULTS = ModelConfig()  # the model-free rows turn with the models' grid and field of view


def turned(history: torch.Tensor, actions: torch.Tensor, grid: int = DEFAULTS.grid,
           fov_degrees: float = DEFAULTS.fov_degrees):
    """The origin (K, C, G, G) and where it is seen (K, 1, 1, G): 1 where the last frame reaches."""
    matrix = yaw_warp_matrix(actions[:, 2], grid, fov_degrees)  # (K, G, G)
    return yaw_warp_latent(history[:, -1], matrix), matrix.sum(-1)[:, None, None, :]


def origin(history, actions, seconds):
    return turned(history, actions)[0]


def origin_with_familiar_fill(history, actions, seconds):
    latent, seen = turned(history, actions)
    return latent + (1 - seen) * history[:, -1].mean((-1, -2), keepdim=True)


def decomposed(model, euler_steps: int) -> dict:
    base = model_predictor(model, euler_steps)

    def parts(history, actions):
        return turned(history, actions, model.cfg.grid, model.cfg.fov_degrees)

    def seen_only(history, actions, seconds):
        return base(history, actions, seconds) * parts(history, actions)[1]

    def new_only(history, actions, seconds):
        turned, seen = parts(history, actions)
        return turned + base(history, actions, seconds) * (1 - seen)

    return {"model": base, "model, seen columns only": seen_only, "origin + model's new columns": new_only}


def row(label: str, name: str, s) -> str:
    pooled = pair_accuracy(s, list(PAIRS.values()))
    cells = [f"{pair_accuracy(s, [ij])['mean']:.3f}" for ij in PAIRS.values()]
    return (f"| {label} | {name} | {pooled['mean']:.3f} [{pooled['low']:.3f}, {pooled['high']:.3f}] | "
            + " | ".join(cells) + " |")


def main(paths: list[str]) -> None:
    representation = load_trained_model(paths[0]).representation
    starts = fan_starts(representation, WORLDS, HISTORY, (SECONDS,), first_seed=SERVING_SEED)
    print(f"Pair accuracy at {SECONDS:g} s on the tuning worlds ({WORLDS} worlds, history {HISTORY}, 1 Euler step); "
          "95% world-bootstrap intervals on the pooled column.\n")
    print("| checkpoint | predictor | pooled | " + " | ".join(f"{pair} (±{abs(FAN[i].yaw_degrees) * SECONDS:g}°)"
                                                        for pair, (i, _) in PAIRS.items()) + " |")
    print("|---|---|---|" + "---|" * len(PAIRS))
    for name, predict in (("turn-only origin", origin), ("origin, new columns familiar", origin_with_familiar_fill)):
        print(row("(no model)", name, score_fan(starts, predict, representation, SECONDS, image_metrics=False)))
    for path in paths:
        trained = load_trained_model(path)
        for name, predict in decomposed(trained.model, 1).items():
            s = score_fan(starts, predict, trained.representation, SECONDS, image_metrics=False)
            print(row(path.rstrip("/").split("/")[-1], name, s), flush=True)


if __name__ == "__main__":
    torch.set_num_threads(1)
    main(sys.argv[1:])

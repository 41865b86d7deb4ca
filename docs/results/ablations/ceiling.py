"""What the whole-view 2 s pair test can reward: oracles that know the truth only where the last frame reaches.

On the tuning worlds (seeds 900000+, as decompose.py). Each oracle is given the rendered truth on the columns
the last frame still shows after the action's turn (`ops.warp`) and fills the new columns three ways: 0 (the
latents' mean), the last frame's mean token (familiar content), or the embedded model's own prediction there.
Beside them, the embedded model as served, with and without its new columns hidden (`flow`'s hide_unseen).

    .venv/bin/python docs/results/ablations/ceiling.py > docs/results/ablations/ceiling.md
"""

from __future__ import annotations

import torch
from decompose import HISTORY, SECONDS, WORLDS, row, turned

from nwm_core.data.splits import SERVING_SEED
from nwm_core.evaluate.counterfactual import FAN, PAIRS, fan_starts, model_predictor, score_fan
from nwm_core.trained_model import load_trained_model


def main() -> None:
    trained = load_trained_model()
    representation, euler = trained.representation, trained.serving["euler_steps"]
    starts = fan_starts(representation, WORLDS, HISTORY, (SECONDS,), first_seed=SERVING_SEED)
    truth = {s.history.data_ptr(): s.truth[SECONDS] for s in starts}  # predictors get the history they were given
    model = model_predictor(trained.model, euler)

    def oracle_with(fill):
        def predict(history, actions, seconds):
            _, seen = turned(history, actions)
            return truth[history[0].data_ptr()] * seen + (1 - seen) * fill(history, actions, seconds)
        return predict

    predictors = {
        "oracle seen, new columns 0": oracle_with(lambda h, a, s: 0.0),
        "oracle seen, new columns familiar": oracle_with(lambda h, a, s: h[:, -1].mean((-1, -2), keepdim=True)),
        "oracle seen, new columns the model's": oracle_with(model),
        "model": model,
        "model, new columns hidden": model_predictor(trained.model, euler, hide_unseen=True),
    }
    print(f"Pair accuracy at {SECONDS:g} s on the tuning worlds ({WORLDS} worlds, history {HISTORY}, "
          f"Euler {euler}); 95% world-bootstrap intervals on the pooled column.\n")
    print("| | predictor | pooled | " + " | ".join(f"{pair} (±{abs(FAN[i].yaw_degrees) * SECONDS:g}°)"
                                              for pair, (i, _) in PAIRS.items()) + " |")
    print("|---|---|---|" + "---|" * len(PAIRS))
    for name, predict in predictors.items():
        label = "(oracle)" if name.startswith("oracle") else "embedded default"
        print(row(label, name, score_fan(starts, predict, representation, SECONDS, image_metrics=False)), flush=True)


if __name__ == "__main__":
    torch.set_num_threads(1)
    main()

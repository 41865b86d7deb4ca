"""Confirm on fresh worlds what the tuning worlds suggested: the range-anchor fine-tune served with 4 frames.

`nwm tune-serving` kept history 1 for the range-anchor fine-tune (its rule: the shortest history within
0.02 of the best mean of 1 s and 2 s pairs), and by that serving it missed the adoption rule (+0.014 at
2 s). Read at 4 frames on the same tuning worlds it reached 0.952 at 2 s, but that reading was chosen
after looking. So the question is asked again on worlds nobody has looked at (`splits.CONFIRM_SEED`),
with the rule of `finetune_rule.md` fixed before this ran. Both models see the same starts and the same
noise: the starts are drawn for 4 history frames and the default, served with 1, reads only the last.

    .venv/bin/python docs/results/training/confirm.py out/ft_ranges/world_model.safetensors \
      > docs/results/training/confirm.md

The fine-tune trained for 4 frames is asked the same way (its row named by the second argument):

    .venv/bin/python docs/results/training/confirm.py out/ft_ranges_h4/world_model.safetensors \
      "range-anchor fine-tune trained for 4 frames" > docs/results/training/confirm_h4.md
"""

from __future__ import annotations

import sys

import torch

from nwm_core.data.splits import CONFIRM_SEED
from nwm_core.evaluate.action_eval import table
from nwm_core.evaluate.counterfactual import counterfactual_accuracy, fan_starts
from nwm_core.trained_model import describe, load_trained_model

WORLDS, HISTORY = 48, 4


def main(candidate: str, name: str = "range-anchor fine-tune") -> None:
    torch.set_num_threads(2)
    default, grown = load_trained_model(None), load_trained_model(candidate)
    starts = fan_starts(default.representation, WORLDS, HISTORY, first_seed=CONFIRM_SEED)
    rows = {"embedded default, as served (history 1)": counterfactual_accuracy(default, starts=starts, history=1),
            f"{name}, history 4": counterfactual_accuracy(grown, starts=starts, history=HISTORY)}
    for row, trained in zip(rows.values(), (default, grown)):
        row["train_steps"] = trained.training.get("step")
    print(f"Fresh worlds (seeds {CONFIRM_SEED}+, {WORLDS} worlds, {len(starts)} starts), Euler 1, new columns hidden, "
          f"the same starts and noise for both; 95% world-bootstrap intervals.\n\ndefault: {describe(default)}\n"
          f"candidate: {describe(grown)}\n")
    print(table(rows), end="")  # per-pair columns name the left action (yaw rate deg/s)


if __name__ == "__main__":
    main(*sys.argv[1:3])

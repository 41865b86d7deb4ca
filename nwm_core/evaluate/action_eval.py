"""`nwm action-eval`: counterfactual action accuracy of several checkpoints side by side, one table.

    nwm action-eval --checkpoint runs/a --checkpoint runs/b --split tuning --markdown table.md

Model choices (ablations, serving settings) are made on the `tuning` worlds (`splits.SERVING_SEED`);
the `test` worlds (`splits.COUNTERFACTUAL_SEED`) are for the final report only, as `nwm eval` uses them,
and the `adoption` worlds (`splits.adoption_seed`, a round of its own per candidate) decide once whether
a candidate replaces the default. Every checkpoint sees the same starts (drawn for the longest history
any of them reads, and on the test worlds for `counterfactual.history_for_test_starts` of it, as in
`nwm eval`; the others read their last frames) and the same flow noise, so each one after the first
also gets its paired gain over the first: per-start differences, worlds resampled together.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from nwm_core.data.splits import COUNTERFACTUAL_SEED, SERVING_SEED, adoption_seed
from nwm_core.errors import CheckpointError, NwmError
from nwm_core.evaluate.counterfactual import (HORIZONS, PAIRS, TEST_WORLDS, accuracy_scores, accuracy_summary,
                                             fan_starts, paired_gain, history_for_test_starts)
from nwm_core.evaluate.report import _fmt
from nwm_core.trained_model import describe, load_trained_model

SPLITS = ("tuning", "test", "adoption")
TUNING_WORLDS = 24  # what `tune-serving` and the ablations chose on; test and adoption read `TEST_WORLDS`


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", action="append",
                        help="world-model checkpoint, repeatable (default: the embedded one)")
    parser.add_argument("--split", choices=SPLITS, default="tuning", help="which held-out worlds (default: tuning)")
    parser.add_argument("--round", type=int, help="adoption round: each candidate default is judged on its own")
    parser.add_argument("--worlds", type=int,
                        help=f"how many worlds (default: {TUNING_WORLDS} tuning, {TEST_WORLDS} test or adoption, "
                             "the protocol the reported figures use)")
    parser.add_argument("--euler-steps", type=int, help="default: each checkpoint's serving value")
    parser.add_argument("--history", type=int, help="history frames (default: each checkpoint's serving value)")
    parser.add_argument("--hide-unseen", action=argparse.BooleanOptionalAction, default=None,
                        help="newly seen columns at the latents' mean (default: each checkpoint's serving value)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--json", type=Path, help="write every result here")
    parser.add_argument("--markdown", type=Path, help="write the table here")


def table(results: dict[str, dict]) -> str:
    cells = [f"{h:g}s" for h in HORIZONS]
    pairs = list(PAIRS)
    lines = ["| checkpoint | steps | " + " | ".join(f"{c} pair acc | {c} fan acc | {c} " + " | ".join(
                 f"{p.split('/')[0]}" for p in pairs) + f" | {c} sharpness" for c in cells) + " |",
             "|---|---|" + "---|" * (len(cells) * (len(pairs) + 3))]
    for name, r in results.items():
        row = [f"{_fmt(r[c]['pair_accuracy'], ci=True)} | {_fmt(r[c]['fan_accuracy'], ci=True)} | "
               + " | ".join(f"{r[c]['pairs'][p]['mean']:.3f}" for p in pairs)
               + f" | {r[c]['sharpness']:.3f}" for c in cells]
        lines.append(f"| {name} | {r['train_steps']} | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def gain_table(gains: dict[str, dict], baseline: str) -> str:
    cells = [f"{h:g}s" for h in HORIZONS]
    lines = [f"| gain over {baseline} | " + " | ".join(f"{c} pair acc | {c} fan acc" for c in cells) + " |",
             "|---|" + "---|" * (2 * len(cells))]
    lines += [f"| {name} | " + " | ".join(f"{_fmt(g[c]['pair_accuracy'], ci=True)} | "
                                         f"{_fmt(g[c]['fan_accuracy'], ci=True)}" for c in cells) + " |"
              for name, g in gains.items()]
    return "\n".join(lines) + "\n"


def first_world_seed(split: str, round_: int | None) -> int:
    if split == "adoption":
        return adoption_seed(round_ or 0)
    if round_ is not None:
        raise NwmError(f"--round picks adoption worlds; the {split} worlds have no rounds")
    return {"tuning": SERVING_SEED, "test": COUNTERFACTUAL_SEED}[split]


def world_count(split: str, given: int | None) -> int:
    """The worlds asked for, else the split's protocol: a held-out figure is quoted on `TEST_WORLDS`."""
    if given is not None:
        if given < 1:
            raise NwmError(f"--worlds must be at least 1, got {given}")
        return given
    return TUNING_WORLDS if split == "tuning" else TEST_WORLDS


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    first_seed = first_world_seed(args.split, args.round)
    args.worlds = world_count(args.split, args.worlds)
    models = [load_trained_model(checkpoint) for checkpoint in args.checkpoint or [None]]
    if len({m.representation_name for m in models}) > 1:
        raise CheckpointError("action-eval compares checkpoints on one representation; these use "
                              + ", ".join(sorted({m.representation_name for m in models})))
    histories = [args.history or m.serving["history_frames"] for m in models]
    start_history = history_for_test_starts(max(histories)) if args.split == "test" else max(histories)
    starts = fan_starts(models[0].representation, args.worlds, start_history, seed=args.seed, first_seed=first_seed)
    results, gains, first = {}, {}, None
    for trained, history in zip(models, histories):
        print(f"action-eval {describe(trained)}", flush=True)
        settings, read, scores = accuracy_scores(trained, args.worlds, euler_steps=args.euler_steps, history=history,
                                                 seed=args.seed, first_seed=first_seed, starts=starts,
                                                 hide_unseen=args.hide_unseen)
        name = Path(trained.source).stem if Path(trained.source).stem not in results else trained.source
        results[name] = {**accuracy_summary(settings, read, scores), "split": args.split,
                         "start_history": start_history, "train_steps": trained.training.get("step")}
        if first is None:
            first = name, scores
        else:
            gains[name] = results[name]["gain_over_first"] = paired_gain(scores, first[1])
    text = (f"Counterfactual action accuracy on the {args.split} worlds (seeds {first_seed}+, {args.worlds} "
            f"worlds, {len(starts)} starts drawn for {start_history} history frames); pair accuracy pools the four "
            f"mirrored pairs, per-pair columns name the left action (yaw rate deg/s); chance: pair 0.5, fan 0.1; 95% "
            f"world-bootstrap intervals.\n\n"
            + table(results))
    if gains:
        text += ("\nPaired gain (each checkpoint minus the first, per start on the same starts and noise; 95% "
                 "world-bootstrap interval of the difference):\n\n" + gain_table(gains, first[0]))
    print(text)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(text)
    return 0

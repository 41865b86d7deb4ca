"""`nwm action-eval`: counterfactual action accuracy of several checkpoints side by side, one table.

    nwm action-eval --checkpoint runs/a --checkpoint runs/b --split tuning --markdown table.md

Model choices (ablations, serving settings) are made on the `tuning` worlds (`splits.SERVING_SEED`);
the `test` worlds (`splits.COUNTERFACTUAL_SEED`) are for the final report only, as `nwm eval` uses them.
Every checkpoint sees the same starts and the same flow noise.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from nwm_core.data.splits import COUNTERFACTUAL_SEED, SERVING_SEED
from nwm_core.evaluate.counterfactual import HORIZONS, PAIRS, counterfactual_accuracy
from nwm_core.evaluate.report import _fmt
from nwm_core.trained_model import describe, load_trained_model

SPLITS = {"tuning": SERVING_SEED, "test": COUNTERFACTUAL_SEED}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", action="append",
                        help="world-model checkpoint, repeatable (default: the embedded one)")
    parser.add_argument("--split", choices=sorted(SPLITS), default="tuning",
                        help="which held-out worlds (default: tuning)")
    parser.add_argument("--worlds", type=int, default=24)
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


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    results = {}
    for checkpoint in args.checkpoint or [None]:
        trained = load_trained_model(checkpoint)
        print(f"action-eval {describe(trained)}", flush=True)
        result = counterfactual_accuracy(trained, args.worlds, euler_steps=args.euler_steps, history=args.history,
                                         seed=args.seed, first_seed=SPLITS[args.split], hide_unseen=args.hide_unseen)
        name = Path(trained.source).stem if Path(trained.source).stem not in results else trained.source
        results[name] = {**result, "split": args.split, "train_steps": trained.training.get("step")}
    text = (f"Counterfactual action accuracy on the {args.split} worlds (seeds {SPLITS[args.split]}+, {args.worlds} "
            f"worlds); pair accuracy pools the four mirrored pairs, per-pair columns name the left action "
            f"(yaw rate deg/s); chance: pair 0.5, fan 0.1; 95% world-bootstrap intervals.\n\n" + table(results))
    print(text)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(text)
    return 0

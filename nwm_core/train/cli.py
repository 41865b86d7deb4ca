"""`nwm train`: flags over a named recipe over `TrainConfig`'s defaults.

    nwm train --recipe default          # the embedded default model, ~45 CPU minutes
    nwm train --data synth:50 --steps 200 --out runs/try
    torchrun --nproc_per_node 2 -m nwm_core.cli train ...   # DDP

A flag given on the command line wins over the recipe, which wins over `TrainConfig`'s
defaults (LR 2e-4 -> 2e-6, EMA 0.9999, seed 42).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import fields
from pathlib import Path

from nwm_core.data.splits import train_sources
from nwm_core.errors import NwmError
from nwm_core.evaluate.serving import tune_serving  # imported up front: a run outlives edits to the checkout
from nwm_core.model.config import MIXERS, PRESETS, ModelConfig
from nwm_core.trained_model import DEFAULT_CHECKPOINT
from nwm_core.train.trainer import TrainConfig, train

REPO = Path(__file__).resolve().parents[2]

RECIPES: dict[str, dict] = {
    "default": dict(
        preset="tiny", mixer="cached_linear", representation="ae", out=DEFAULT_CHECKPOINT.with_suffix(""),
        state_dir=REPO / "out" / "default", overrides=["anchor=yaw_warp"],
        data=train_sources(), mirror=True, counterfactual_worlds=400, focus_horizon=8, history=2,
        batch_size=16, steps=50_000, minutes=85.0, lr=2e-3, final_lr=2e-5, ema_decay=0.995, checkpoint_every=100,
        threads=2, bf16=True, tune_serving=True,
        note="Action-faithful CPU recipe (issue 13, docs/results/ablations): the yaw-warped anchor, 400 counterfactual "
             "worlds (targets rendered for actions drawn independently of the history), every trajectory and world "
             "also mirrored, horizons up to 2 s four times likelier; synthetic paths, go_stanford and Go2 training "
             "runs beside them, each dataset equal weight. Peak LR 2e-3 (10x the paper's 2e-4, same linear decay to "
             "peak/100) and EMA 0.995 because 85 minutes on a 2-core CPU allow about ten thousand steps, not the "
             "paper's 100k+; the schedule follows the wall-clock budget. bfloat16 autocast (AMX) and two threads; on "
             "a machine other jobs share, pass --threads 1.",
    ),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--recipe", choices=sorted(RECIPES), help="named settings (flags override them)")
    parser.add_argument("--data", action="append", metavar="SPEC",
                        help="data source, repeatable: synth:COUNT[@SEED[@STEPS]], gnm[@HZ]:FOLDER[:traj,...], "
                             "recon:PATH, bag:PATH; a '?' after the kind makes it optional; @HZ is the rate a GNM "
                             "folder was recorded at (default 4), resampled to 4 Hz, e.g. gnm?@10:../shared/data/go2")
    parser.add_argument("--out", type=Path, help="checkpoint path without suffix")
    parser.add_argument("--preset", choices=sorted(PRESETS))
    parser.add_argument("--mixer", choices=MIXERS)
    parser.add_argument("--representation", help="pixel, ae, or an ae checkpoint path")
    for name, kind in (("history", int), ("max-horizon", int), ("focus-horizon", int), ("counterfactual-worlds", int),
                       ("counterfactual-first-seed", int), ("counterfactual-steps", int),
                       ("counterfactual-per-anchor", int), ("counterfactual-weight", int),
                       ("counterfactual-max-yaw-rate", float), ("counterfactual-sharp", float),
                       ("batch-size", int), ("steps", int), ("stop-at", int),
                       ("minutes", float), ("lr", float), ("final-lr", float), ("weight-decay", float),
                       ("ema-decay", float), ("seed", int), ("repa-weight", float), ("unseen-weight", float),
                       ("checkpoint-every", int), ("log-every", int), ("threads", int), ("real-turn-weight", int)):
        parser.add_argument(f"--{name}", type=kind)
    parser.add_argument("--set", action="append", dest="overrides", metavar="FIELD=VALUE",
                        help="ModelConfig field over the preset, repeatable (e.g. --set width=64)")
    parser.add_argument("--device", help="cpu or cuda")
    parser.add_argument("--state-dir", type=Path,
                        help="folder for the resume state and JSONL log (default: beside --out)")
    parser.add_argument("--repa", action="store_true", default=None, help="train the iREPA variant")
    parser.add_argument("--mirror", action=argparse.BooleanOptionalAction, default=None,
                        help="add each trajectory's left-right mirror image (frames flipped, dy and dtheta negated)")
    parser.add_argument("--bf16", action=argparse.BooleanOptionalAction, default=None,
                        help="bfloat16 autocast where the hardware has it (AMX or AVX512-BF16; on by itself on "
                        "CUDA): a tiny-preset step is 1.1-1.2x faster on AMX; elsewhere the run stays float32")
    parser.add_argument("--balance-turns", action="store_true", default=None,
                        help="with --unseen-weight below 1, normalise the column weights per sample, so a large "
                             "turn's few seen columns count as much as a straight sample's whole view")
    parser.add_argument("--t1-share", type=float,
                        help="chance (0-1) that a sample is trained at t = 1, pure noise: the one time a one-step "
                             "Euler sampler queries the model (default 0: t uniform on [0, 1])")
    parser.add_argument("--resume", action="store_true", default=None, help="continue from <out>.resume")
    parser.add_argument("--init", type=Path, metavar="CHECKPOINT",
                        help="start from a finished checkpoint's weights (same model and representation) with a fresh "
                             "optimiser, LR schedule and EMA: fine-tuning when the resume state is gone. The run may "
                             "grow the start: add anchor_ranges or append target blocks (--set depth=N), which "
                             "begin as the identity")
    parser.add_argument("--tune-serving", action=argparse.BooleanOptionalAction, default=None,
                        help="measure Euler steps / history length on held-out synthetic data and store the choice")


def resolve(args: argparse.Namespace) -> tuple[TrainConfig, bool]:
    """(TrainConfig, tune_serving) from flags over the recipe over the defaults."""
    chosen = dict(RECIPES[args.recipe]) if args.recipe else {}
    given = {k: v for k, v in vars(args).items() if v is not None and not k.startswith("_") and k != "command"}
    merged = {**chosen, **given, "recipe": args.recipe or ""}
    tune = bool(merged.pop("tune_serving", False))
    if "out" not in merged or "data" not in merged:
        raise NwmError("nwm train needs --out and at least one --data (or a --recipe that sets them)")
    merged["data"] = tuple(merged["data"])
    # --set FIELD=VALUE wins over the recipe's value of that field alone; the recipe's other fields stay
    merged["overrides"] = dict(_override(text) for text in [*chosen.get("overrides", []), *(args.overrides or [])])
    known = {f.name for f in fields(TrainConfig)}
    return TrainConfig(**{k: v for k, v in merged.items() if k in known}), tune


def _override(text: str) -> tuple[str, object]:
    field_name, sep, value = text.partition("=")
    known = {f.name for f in fields(ModelConfig)}
    if not sep or field_name not in known:
        raise NwmError(f"--set {text!r}: expected FIELD=VALUE with FIELD one of {sorted(known)}")
    try:
        return field_name, json.loads(value)
    except json.JSONDecodeError:
        return field_name, value


def run(args: argparse.Namespace) -> int:
    cfg, tune = resolve(args)
    trained = train(cfg)
    if trained is None:  # a non-zero DDP rank
        return 0
    if tune:
        trained.serving, trained.training["serving_measurement"] = tune_serving(trained, seed=cfg.seed)
        trained.save(cfg.out)
    print(f"saved {cfg.out}.safetensors: step {trained.training['step']}, loss {trained.training['final_loss']}, "
          f"{trained.training['wall_seconds']:.0f} s, serving {trained.serving}")
    return 0

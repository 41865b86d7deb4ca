"""`nwm bench plan`: what one planning call costs, per mode, split into its parts.

The cache build is timed once per call (the node pays it per frame, not per plan); sampling
is the flow integration of every candidate; scoring is the goal distance. Random weights are
enough: cost depends on the architecture alone, which `--checkpoint` takes from a trained
model (e.g. the embedded default) instead of a preset. A small warm-up call per mode keeps
one-off allocator and kernel set-up out of the figures.
"""

from __future__ import annotations

import json
import os
import platform
from dataclasses import asdict
from pathlib import Path

import torch

from nwm_core.model import MIXERS, PRESETS, ModelConfig, WorldModel
from nwm_core.model.precision import CHOICES, inference_copy, resolve_dtype
from nwm_core.planning import KNOTS, MODES, PlanConfig, plan_from_history
from nwm_core.trained_model import describe, load_trained_model

PARTS = ("cache_build_s", "sampling_s", "scoring_s")


def add_arguments(parser) -> None:
    parser.add_argument("--checkpoint",
                        help="time this world model (its architecture, and its history unless --history)")
    parser.add_argument("--preset", default="tiny", choices=sorted(PRESETS))
    parser.add_argument("--mixer", default="cached_linear", choices=MIXERS)
    parser.add_argument("--latent-channels", type=int, default=48, help="C of the representation (pixel: 48)")
    parser.add_argument("--history", type=int, help="history frames H (default: 8, or the checkpoint's serving value)")
    parser.add_argument("--candidates", type=int, default=120)
    parser.add_argument("--top-k", type=int, default=3)
    parser.add_argument("--iterations", type=int, default=1, help="CEM updates")
    parser.add_argument("--euler-steps", type=int, default=4, help="the paper uses 50; CPU serving fewer")
    parser.add_argument("--sampler", default="curve", choices=list(KNOTS))
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--dtype", default="float32", choices=CHOICES,
                        help="model precision (nwm_node's default: auto)")
    parser.add_argument("--json", type=Path, help="also write the figures here")


def run(args) -> int:
    torch.manual_seed(args.seed)
    if args.checkpoint:
        trained = load_trained_model(args.checkpoint)
        model, args.history = trained.model, args.history or trained.serving["history_frames"]
    else:
        model = WorldModel(ModelConfig.preset(args.preset, mixer=args.mixer,
                                              latent_channels=args.latent_channels)).eval()
        args.history = args.history or 8
    model, cfg = inference_copy(model, resolve_dtype(args.dtype)), model.cfg
    history = torch.randn(args.history, cfg.latent_channels, cfg.grid, cfg.grid)
    goal = torch.randn(cfg.latent_channels, cfg.grid, cfg.grid)
    rows = []
    for mode in args.modes:
        config = PlanConfig(candidates=args.candidates, top_k=args.top_k, iterations=args.iterations,
                            euler_steps=args.euler_steps, sampler=args.sampler, mode=mode)
        warm_up = PlanConfig(candidates=args.top_k, top_k=args.top_k, steps=2, euler_steps=1, mode=mode)
        plan_from_history(model, history, goal, warm_up, torch.Generator().manual_seed(args.seed))
        result = plan_from_history(model, history, goal, config, torch.Generator().manual_seed(args.seed))
        rows.append({"mode": mode, **{k: result.timings[k] for k in PARTS},
                     "total_s": result.timings["cache_build_s"] + result.timings["total_s"]})

    what = describe(trained) if args.checkpoint else f"preset {args.preset}, mixer {args.mixer}"
    print(f"plan call: {what}, C={cfg.latent_channels}, H={args.history}, "
          f"{args.candidates} candidates x {args.iterations} update(s), Euler-{args.euler_steps}, {model.dtype}, "
          f"{torch.get_num_threads()} threads\n")
    print("| mode | cache build (s) | sampling (s) | scoring (s) | total (s) |")
    print("|---|---:|---:|---:|---:|")
    for row in rows:
        print(f"| {row['mode']} | " + " | ".join(f"{row[k]:.3f}" for k in (*PARTS, "total_s")) + " |")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        report = {
            "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()
                       if not k.startswith("_")},
            "model": asdict(cfg),
            "machine": {"cpu_count": os.cpu_count(), "threads": torch.get_num_threads(),
                        "torch": torch.__version__, "platform": platform.platform()},
            "results": rows,
        }
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"\nwrote {args.json}")
    return 0

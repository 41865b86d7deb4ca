"""`nwm bench plan`: what one planning call costs, per mode, split into its parts.

The cache build is timed once per call (the node pays it per frame, not per plan); sampling
is the flow integration of every candidate; scoring is the goal distance. Random weights are
enough: cost depends on the architecture alone, which `--checkpoint` takes from a trained
model (e.g. the embedded default) instead of a preset. A small warm-up call per mode keeps
one-off allocator and kernel set-up out of the figures. `--goal-scores` and `--scan` add rows for the
learned goal distance (random weights of its architecture) and for the obstacle filter (a 360-beam
scan of a room 1-3 m around the robot), timed in the same run as the cosine rows.
"""

from __future__ import annotations

import json
import os
import platform
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from nwm_core.model import MIXERS, PRESETS, ModelConfig, WorldModel
from nwm_core.model.precision import CHOICES, inference_copy, resolve_dtype
from nwm_core.planning import KNOTS, MODES, PlanConfig, plan_from_history
from nwm_core.planning.cem import GOAL_SCORES
from nwm_core.planning.learned_distance import DistanceConfig, GoalDistance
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
    parser.add_argument("--goal-scores", nargs="+", default=["cosine"], choices=GOAL_SCORES)
    parser.add_argument("--scan", nargs="+", default=["off"], choices=("off", "on"),
                        help="time the plan without and/or with the scan obstacle filter")
    parser.add_argument("--repeats", type=int, default=1, help="timed calls per row, rows alternating; medians")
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
    distance = GoalDistance(DistanceConfig(channels=cfg.latent_channels)).eval()
    angles = torch.linspace(-torch.pi, torch.pi, 361)[:-1]
    room = (1.0 + 2.0 * torch.rand(360, generator=torch.Generator().manual_seed(args.seed)))[:, None] * \
        torch.stack([angles.cos(), angles.sin()], dim=-1)
    cells = [(mode, score, scan) for mode in args.modes for score in args.goal_scores for scan in args.scan]
    timings = {cell: [] for cell in cells}
    for repeat in range(max(1, args.repeats)):
        for mode, score, scan in cells:
            config = PlanConfig(candidates=args.candidates, top_k=args.top_k, iterations=args.iterations,
                                euler_steps=args.euler_steps, sampler=args.sampler, mode=mode, goal_score=score)
            inputs = {"distance": distance if score == "learned" else None,
                      "obstacles": room.numpy() if scan == "on" else None}
            if repeat == 0:
                warm_up = replace(config, candidates=args.top_k, steps=2, euler_steps=1)
                plan_from_history(model, history, goal, warm_up, torch.Generator().manual_seed(args.seed), **inputs)
            result = plan_from_history(model, history, goal, config, torch.Generator().manual_seed(args.seed),
                                       **inputs)
            total = result.timings["cache_build_s"] + result.timings["total_s"]
            timings[(mode, score, scan)].append({**{k: result.timings[k] for k in PARTS}, "total_s": total})
    rows = [{"mode": mode, "goal_score": score, "scan": scan,
             **{k: float(np.median([t[k] for t in timings[(mode, score, scan)]])) for k in (*PARTS, "total_s")}}
            for mode, score, scan in cells]

    what = describe(trained) if args.checkpoint else f"preset {args.preset}, mixer {args.mixer}"
    print(f"plan call: {what}, C={cfg.latent_channels}, H={args.history}, "
          f"{args.candidates} candidates x {args.iterations} update(s), Euler-{args.euler_steps}, {model.dtype}, "
          f"{torch.get_num_threads()} threads\n")
    print("| mode | goal score | scan filter | cache build (s) | sampling (s) | scoring (s) | total (s) |")
    print("|---|---|---|---:|---:|---:|---:|")
    for row in rows:
        print(f"| {row['mode']} | {row['goal_score']} | {row['scan']} | "
              + " | ".join(f"{row[k]:.3f}" for k in (*PARTS, "total_s")) + " |")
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

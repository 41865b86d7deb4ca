"""`nwm bench serving`: what the node's two requests cost, float32 and bfloat16 side by side.

    nwm bench serving                                    # the embedded default, 120 candidates
    nwm bench serving --compile --json docs/bench/serving.json

Requests as the node serves them: a `Predictor` over a full history window of the serving
length; predict = 120 candidates of 8 steps in direct mode with the serving Euler steps and
no frames decoded; plan = one CEM call (120 candidates, top-3, 1 update) toward a goal frame.
`--compile` adds each dtype's compiled query path (`Predictor.compile_queries` for the candidate
count, as the node's `compile_candidates` does) and reports its one-off compile seconds.
Like the node's process, the bench keeps freed memory for reuse (`serving.memory`).
The variants alternate within every repeat, so all see the same machine load, and the
reported ratios are of medians from this one run. The predicted latents of every variant
come from the same noise; their relative difference from the first is reported beside the times.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from nwm_core.model.precision import DTYPES
from nwm_core.serving import Predictor
from nwm_core.serving.memory import retain_freed_memory
from nwm_core.trained_model import describe, load_trained_model

REQUESTS = ("predict", "plan")


def add_arguments(parser) -> None:
    parser.add_argument("--checkpoint", help="world model to serve (default: the embedded one)")
    parser.add_argument("--dtypes", nargs="+", default=list(DTYPES), choices=list(DTYPES))
    parser.add_argument("--compile", action="store_true",
                        help="also time each dtype with its query path compiled for --candidates")
    parser.add_argument("--candidates", type=int, default=120)
    parser.add_argument("--steps", type=int, default=8, help="0.25 s action steps per candidate")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's choice)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, help="also write the figures here")
    parser.add_argument("--profile", type=Path, help="also write torch.profiler's operator table of one predict "
                        "request per dtype here (markdown)")


def _requests(predictor: Predictor, args, frame: np.ndarray, actions: np.ndarray):
    """The two timed calls; each returns the latents it predicted (for the precision comparison)."""
    return {
        "predict": lambda: predictor.predict(actions, "direct", return_frames=False, shared_noise=True).latents,
        "plan": lambda: predictor.plan(frame, num_candidates=args.candidates, top_k=3, iterations=1).predicted_goal,
    }


def measure(args) -> dict:
    retained = retain_freed_memory()  # as every nwm node process does (nwm_ros.executor.run_node)
    if args.threads:
        torch.set_num_threads(args.threads)
    trained = load_trained_model(args.checkpoint)
    rng = np.random.default_rng(args.seed)
    size = trained.representation.image_size
    frames = rng.integers(0, 256, (trained.serving["history_frames"] + 1, size, size, 3), dtype=np.uint8)
    actions = (rng.normal(size=(args.candidates, args.steps, 3)) * [0.15, 0.05, 0.1]).astype(np.float32)
    variants = list(args.dtypes) + [f"{name} compiled" for name in args.dtypes if args.compile]
    calls, compile_seconds = {}, {}
    for variant in variants:
        dtype, _, compiled = variant.partition(" ")
        predictor = Predictor(trained, dtype=dtype, seed=args.seed)
        if compiled:
            compile_seconds[variant] = predictor.compile_queries(args.candidates)
        for i, frame in enumerate(frames[:-1]):
            predictor.add_frame(frame, i * 250_000_000, np.zeros(3))
        calls[variant] = _requests(predictor, args, frames[-1], actions)
        for call in calls[variant].values():  # warm-up: one-off allocations and oneDNN primitive creation
            call()
    seconds = {(variant, request): [] for variant in variants for request in REQUESTS}
    for _ in tqdm(range(args.repeats), desc="bench serving", unit="repeat"):
        for request in REQUESTS:
            for variant in variants:
                started = time.perf_counter()
                calls[variant][request]()
                seconds[variant, request].append(time.perf_counter() - started)
    rows = [{"variant": variant, "dtype": variant.split()[0], "compiled": variant in compile_seconds,
             "request": request, "median_s": float(np.median(seconds[variant, request])),
             "min_s": float(np.min(seconds[variant, request])), "repeats": args.repeats}
            for request in REQUESTS for variant in variants]
    reference = variants[0]
    for row in rows:
        row["speedup_vs_" + reference] = next(r["median_s"] for r in rows if r["variant"] == reference
                                              and r["request"] == row["request"]) / row["median_s"]
    profiles = {variant: _profile(calls[variant]["predict"]) for variant in variants} if args.profile else {}
    outputs = {variant: calls[variant]["predict"]().float() for variant in variants}
    difference = {variant: float((outputs[variant] - outputs[reference]).norm() / outputs[reference].norm())
                  for variant in variants}
    return {
        "model": describe(trained), "serving": trained.serving, "candidates": args.candidates, "steps": args.steps,
        "rows": rows, "relative_difference_vs_" + reference: difference, "compile_seconds": compile_seconds,
        "profiles": profiles,
        "retained_freed_memory": retained,
        "machine": {"cpu_count": os.cpu_count(), "threads": torch.get_num_threads(), "torch": torch.__version__,
                    "platform": platform.platform()},
    }


def _profile(call, rows: int = 20) -> str:
    """torch.profiler's operator table (self CPU time) of one call."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        call()
    return prof.key_averages(group_by_input_shape=True).table(sort_by="self_cpu_time_total", row_limit=rows,
                                                              max_name_column_width=48, max_shapes_column_width=60)


def markdown(report: dict) -> str:
    reference = report["rows"][0]["variant"]
    lines = [f"{report['model']}; history {report['serving']['history_frames']}, Euler "
             f"{report['serving']['euler_steps']}; {report['candidates']} candidates x {report['steps']} steps, "
             f"{report['machine']['threads']} threads, median of {report['rows'][0]['repeats']}", "",
             f"| request | variant | median (s) | min (s) | speed-up vs {reference} "
             f"| latent difference vs {reference} |",
             "|---|---|---:|---:|---:|---:|"]
    difference = report["relative_difference_vs_" + reference]
    for row in report["rows"]:
        latent = f"{difference[row['variant']]:.2%}" if row["request"] == "predict" else ""
        lines.append(f"| {row['request']} | {row['variant']} | {row['median_s']:.3f} | {row['min_s']:.3f} | "
                     f"{row['speedup_vs_' + reference]:.2f}x | {latent} |")
    compiled = report["compile_seconds"]
    lines += [f"\n{variant}: compiled once, in {seconds:.1f} s" for variant, seconds in compiled.items()]
    return "\n".join(lines)


def run(args) -> int:
    report = measure(args)
    print(markdown(report))
    if args.profile:
        args.profile.parent.mkdir(parents=True, exist_ok=True)
        args.profile.write_text("\n".join(f"## predict, {variant}\n\n```\n{table}\n```\n"
                                          for variant, table in report["profiles"].items()))
        print(f"wrote {args.profile}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({k: v for k, v in report.items() if k != "profiles"}, indent=2) + "\n")
        print(f"\nwrote {args.json}")
    return 0

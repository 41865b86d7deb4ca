"""Serving defaults by measurement: Euler steps and history length on worlds of their own.

A serving setting is judged by what planning needs: that each action gets its own future.
The primary measure is the counterfactual mirrored-pair accuracy (`evaluate.counterfactual`)
at 1 s and 2 s on held-out tuning worlds (`splits.SERVING_SEED`, never the evaluation's), read
beside the predictions' sharpness and the latent distance on held-out driven paths, because
latent distance alone rewards blur. The choice is the cheapest Euler count within `tolerance`
of the best pair accuracy (at the training history), then `hide_unseen` (`flow`) if it raises the
pair accuracy there by more than `tolerance` (it costs latent distance and PSNR wherever the
model's guess at the new columns was right), then the shortest history within `tolerance` of the
best, measured with the unseen columns as they will be served. A history fixed by the caller (a rule set
before the tuning ran, say) replaces the training history in the first two steps and skips the third.
Cost is the wall time of one planning-style query (32 candidates over one history cache).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from nwm_core.data.splits import SERVING_SEED, synth_source
from nwm_core.data.trajectory import STEP_SECONDS
from nwm_core.evaluate.counterfactual import counterfactual_accuracy, fan_starts
from nwm_core.evaluate.metrics import latent_distance
from nwm_core.evaluate.protocol import choose_anchors, direct, load_eval_sets, make_batch
from nwm_core.errors import RequestError
from nwm_core.flow import sample
from nwm_core.trained_model import DEFAULT_CHECKPOINT, describe, load_trained_model

HELD_OUT_SYNTHETIC = synth_source(8, SERVING_SEED, 48)  # worlds of their own: not trained on, not evaluated on
EULER_CHOICES, HISTORY_CHOICES, HORIZONS = (1, 2, 4, 8), (1, 2, 4), (4, 8)
TUNING_WORLDS = 12


def _latent_distance(model, eval_set, history: int, euler: int, limit: int, seed: int,
                     hide_unseen: bool = False) -> float:
    """Mean latent distance at Direct@1s and 2s on the driven paths."""
    anchors = choose_anchors(eval_set, max(HISTORY_CHOICES), list(HORIZONS), limit, seed)
    values = []
    for steps, chosen in anchors.chosen.items():
        batch = make_batch(eval_set, chosen, history, steps)
        predicted = direct(model, batch.history, batch.endpoint, steps * STEP_SECONDS, euler, seed, hide_unseen)
        values.append(latent_distance(predicted, batch.truth))
    return float(np.concatenate(values).mean())


@torch.inference_mode()
def query_ms(model, history: int, euler: int, candidates: int = 32, repeats: int = 3) -> float:
    cfg = model.cfg
    cache = model.build_cache(torch.zeros(1, history, cfg.latent_channels, cfg.grid, cfg.grid))
    actions, horizon = torch.zeros(candidates, 3), torch.full((candidates,), 1.0)
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        sample(model, cache, actions, horizon, euler, torch.Generator().manual_seed(0))
        times.append(time.perf_counter() - started)
    return 1e3 * min(times)


def tune_serving(trained, seed: int = 42, tolerance: float = 0.02, limit: int = 24,
                 history: int | None = None) -> tuple[dict, dict]:
    """(serving dict, the measurements behind it, including the seconds it took); `history` fixes the
    served history instead of choosing it."""
    started = time.perf_counter()
    train_history = trained.training.get("arguments", {}).get("history", 4)
    model, tuned_at = trained.model, history or train_history  # the history Euler and hide_unseen are chosen at
    eval_set = load_eval_sets([HELD_OUT_SYNTHETIC], trained.representation)[0]
    choices = (history,) if history else HISTORY_CHOICES
    starts = {h: fan_starts(trained.representation, TUNING_WORLDS, h, seed=seed, first_seed=SERVING_SEED)
              for h in sorted({tuned_at, *choices})}

    def measure(euler: int, length: int, hide_unseen: bool = False) -> dict:
        fan = counterfactual_accuracy(trained, TUNING_WORLDS, euler_steps=euler, history=length, seed=seed,
                                      first_seed=SERVING_SEED, starts=starts[length], hide_unseen=hide_unseen)
        cells = [fan[f"{h:g}s"] for h in (1.0, 2.0)]
        return {"pair_accuracy": float(np.mean([c["pair_accuracy"]["mean"] for c in cells])),
                "fan_accuracy": float(np.mean([c["fan_accuracy"]["mean"] for c in cells])),
                "sharpness": float(np.mean([c["sharpness"] for c in cells])),
                "latent_cos": _latent_distance(model, eval_set, length, euler, limit, seed, hide_unseen)}

    euler = {e: {**measure(e, tuned_at), "query_ms_32_candidates": query_ms(model, tuned_at, e)}
             for e in EULER_CHOICES}
    best = max(v["pair_accuracy"] for v in euler.values())
    steps = min(e for e, v in euler.items() if v["pair_accuracy"] >= best - tolerance)
    shown = {k: v for k, v in euler[steps].items() if k != "query_ms_32_candidates"}
    unseen = {"predicted": shown, "hidden": measure(steps, tuned_at, hide_unseen=True)}
    hide = unseen["hidden"]["pair_accuracy"] > unseen["predicted"]["pair_accuracy"] + tolerance
    chosen = unseen["hidden" if hide else "predicted"]  # the tuned-at history, already measured as served
    by_history = {h: chosen if h == tuned_at else measure(steps, h, hide) for h in choices}
    best_h = max(v["pair_accuracy"] for v in by_history.values())
    frames = min(h for h, v in by_history.items() if v["pair_accuracy"] >= best_h - tolerance)
    measurement = {"data": {"fan_worlds": [SERVING_SEED, SERVING_SEED + TUNING_WORLDS - 1],
                            "paths": HELD_OUT_SYNTHETIC},
                   "metric": "counterfactual pair accuracy at 1 s and 2 s (sharpness, fan accuracy and Direct@1s,2s "
                             "latent_cos reported beside it)",
                   "rule": f"cheapest Euler count within {tolerance} of the best pair accuracy, then hide_unseen if "
                           f"it gains more than {tolerance} there, then "
                           + (f"history {history}, fixed by the caller" if history else
                              f"the shortest history within {tolerance} with the unseen columns as chosen"),
                   "train_history": train_history,
                   "euler_steps": euler, "history_frames_at_chosen_steps": by_history, "unseen_columns": unseen,
                   "seconds": round(time.perf_counter() - started, 1)}
    return {**trained.serving, "euler_steps": steps, "history_frames": frames, "hide_unseen": hide}, measurement


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", help="world-model checkpoint (default: the embedded one)")
    parser.add_argument("--seed", type=int, help="fan and anchor seed (default: the checkpoint's training seed)")
    parser.add_argument("--write", action="store_true",
                        help="store the chosen serving settings and their measurement in the checkpoint")
    parser.add_argument("--history", type=int,
                        help="serve this many history frames instead of choosing (Euler steps and unseen columns "
                             "are tuned at it)")
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads")


def run(args: argparse.Namespace) -> int:
    """`nwm tune-serving`: what `nwm train` does at its end, for a checkpoint that exists (e.g. after a new
    serving choice was added)."""
    torch.set_num_threads(args.threads)
    trained = load_trained_model(args.checkpoint)
    seed = args.seed if args.seed is not None else trained.training.get("arguments", {}).get("seed", 0)
    print(f"tune-serving {describe(trained)}: seed {seed}", flush=True)
    if args.history is not None and args.history < 1:
        raise RequestError(f"--history must be at least 1 frame, got {args.history}")
    serving, measurement = tune_serving(trained, seed=seed, history=args.history)
    print(json.dumps(measurement, indent=1))
    print(f"serving: {trained.serving} -> {serving}")
    if args.write:
        trained.serving, trained.training["serving_measurement"] = serving, measurement
        print(f"wrote {trained.save(args.checkpoint or DEFAULT_CHECKPOINT)}")
    return 0

"""Serving defaults by measurement: Euler steps and history length on held-out synthetic trajectories.

Quality is the mean latent cosine distance at Direct@1s and Direct@2s; cost is the wall time
of one planning-style query (32 candidates over one shared history cache). The choice is the
cheapest Euler count within `tolerance` of the best quality, then the history length with
the best quality at that count (the smaller one on a tie within `tolerance`).
"""

from __future__ import annotations

import time

import numpy as np
import torch

from nwm_core.data.splits import SERVING_SEED, synth_source
from nwm_core.data.trajectory import STEP_SECONDS
from nwm_core.evaluate.metrics import latent_distance
from nwm_core.evaluate.protocol import choose_anchors, direct, load_eval_sets, make_batch
from nwm_core.flow import sample

HELD_OUT_SYNTHETIC = synth_source(8, SERVING_SEED, 48)  # worlds of their own: not trained on, not evaluated on
EULER_CHOICES, HISTORY_CHOICES, HORIZONS = (1, 2, 4, 8), (1, 2, 4, 8), (4, 8)


def _quality(model, eval_set, history: int, euler: int, limit: int, seed: int) -> float:
    anchors = choose_anchors(eval_set, max(HISTORY_CHOICES), list(HORIZONS), limit, seed)
    values = []
    for steps, chosen in anchors.chosen.items():
        batch = make_batch(eval_set, chosen, history, steps)
        predicted = direct(model, batch.history, batch.endpoint, steps * STEP_SECONDS, euler, seed)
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


def tune_serving(trained, seed: int = 42, tolerance: float = 0.03, limit: int = 24) -> tuple[dict, dict]:
    """(serving dict, the measurements behind it, including the seconds it took)."""
    started = time.perf_counter()
    model, train_history = trained.model, trained.training.get("arguments", {}).get("history", 4)
    eval_set = load_eval_sets([HELD_OUT_SYNTHETIC], trained.representation)[0]
    euler = {e: {"latent_cos": _quality(model, eval_set, train_history, e, limit, seed),
                 "query_ms_32_candidates": query_ms(model, train_history, e)} for e in EULER_CHOICES}
    best = min(v["latent_cos"] for v in euler.values())
    steps = min(e for e, v in euler.items() if v["latent_cos"] <= best * (1 + tolerance))
    history = {h: _quality(model, eval_set, h, steps, limit, seed) for h in HISTORY_CHOICES}
    best_h = min(history.values())
    frames = min(h for h, v in history.items() if v <= best_h * (1 + tolerance / 3))
    measurement = {"data": HELD_OUT_SYNTHETIC, "metric": "latent_cos at Direct@1s,2s", "tolerance": tolerance,
                   "euler_steps": euler, "history_frames_at_chosen_steps": history,
                   "seconds": round(time.perf_counter() - started, 1)}
    return {**trained.serving, "euler_steps": steps, "history_frames": frames}, measurement

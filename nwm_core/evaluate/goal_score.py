"""`nwm score-eval`: does a goal score fall with the distance still to go? The pooled cosine against the learned one.

    nwm score-eval                                        # nav test worlds + held-out real episodes
    nwm score-eval --tasks 12 --datasets synthetic --out out/score

Synthetic: in each held-out navigation world (`splits.NAV_SEED` on, the nav-eval test tasks), true
views every 0.25 m along the shortest path to the goal, facing along it; the truth is the path length
still to drive. Real: in each held-out episode (go_stanford, Go2; never trained on), every 8th frame
is a goal and the 24 frames before it (6 s) are the views; the truth is the driven path length from
the view to the goal. Per goal: Spearman's rho of the score with the truth, monotonicity (the share of
consecutive views, 0.5 m or two frames apart, whose score falls as the goal nears), and for synthetic
goals the farthest distance at which the score already meets its arrival threshold ("arrives early").
Means [95 % bootstrap over goals; real: over episodes].
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from nwm_core.data.splits import (GO2, GO2_HELD_OUT, GO2_RATE_HZ, GO_STANFORD, GO_STANFORD_HELD_OUT, NAV_SEED,
                                  NAV_TUNING_SEED, gnm_source)
from nwm_core.data.synth.render import Camera, Renderer
from nwm_core.evaluate.bootstrap import interval
from nwm_core.planning.metrics import rank_correlation
from nwm_core.evaluate.protocol import load_eval_sets
from nwm_core.planning.arrival import default_threshold
from nwm_core.planning.cem import GOAL_SCORES, PlanConfig, goal_scorer
from nwm_core.planning.learned_distance import load_goal_distance
from nwm_core.representation import load_representation
from nwm_core.sim.tasks import navigation_task

SPACING_M = 0.25
REAL_GOAL_EVERY, REAL_VIEWS = 8, 24


def path_views(waypoints: np.ndarray, spacing: float = SPACING_M) -> tuple[np.ndarray, np.ndarray]:
    """(poses (K, 3) every `spacing` m along the polyline, facing along it; remaining path length (K,))."""
    legs = np.diff(waypoints, axis=0)
    lengths = np.linalg.norm(legs, axis=1)
    total = lengths.sum()
    along = np.arange(0.0, total, spacing)
    ends = np.cumsum(lengths)
    leg = np.minimum(np.searchsorted(ends, along, side="right"), len(legs) - 1)
    into = along - (ends[leg] - lengths[leg])
    unit = legs[leg] / lengths[leg, None]
    positions = waypoints[leg] + unit * into[:, None]
    return np.column_stack([positions, np.arctan2(unit[:, 1], unit[:, 0])]), total - along


def goal_stats(scores: np.ndarray, remaining: np.ndarray, stride: int) -> dict:
    """Spearman's rho and monotonicity of one goal's scores (any order) against the remaining distance."""
    order = np.argsort(-remaining)  # far to near
    s = scores[order][::stride]
    return {"spearman": rank_correlation(scores, remaining), "monotonic": float(np.mean(np.diff(s) < 0))}


def synthetic_rows(scorers: dict, representation, tasks: int, first_seed: int = NAV_SEED) -> dict[str, list[dict]]:
    rows = {name: [] for name in scorers}
    for seed in tqdm(range(first_seed, first_seed + tasks), desc="score-eval synthetic", unit="goal"):
        world, task = navigation_task(seed)
        renderer = Renderer(world, Camera())
        poses, remaining = path_views(task.waypoints)
        poses[-1:, 2] = task.goal[2]  # the last view before the goal faces as the goal does
        views = representation.encode(renderer.render(poses))
        goal = representation.encode(renderer.render(task.goal[None]))[0]
        for name, (score, threshold) in scorers.items():
            s = score(views, goal).numpy()
            early = remaining[s <= threshold]
            rows[name].append({"seed": seed, **goal_stats(s, remaining, 2),
                               "arrives_early_m": float(early.max()) if len(early) else 0.0})
    return rows


def real_rows(scorers: dict, representation, specs: dict[str, str]) -> dict[str, dict[str, list[dict]]]:
    out = {}
    for dataset, spec in specs.items():
        (eval_set,) = load_eval_sets([spec], representation)
        rows = {name: [] for name in scorers}
        for trajectory in eval_set.trajectories:
            steps = np.linalg.norm(np.diff(trajectory.poses[:, :2], axis=0), axis=1)
            driven = np.concatenate([[0.0], np.cumsum(steps)])
            for g in range(REAL_VIEWS, len(trajectory), REAL_GOAL_EVERY):
                views = trajectory.latents[g - REAL_VIEWS:g]
                remaining = driven[g] - driven[g - REAL_VIEWS:g]
                if remaining[0] < 0.5:  # the robot stood still: no distance to rank
                    continue
                for name, (score, _) in scorers.items():
                    s = score(views, trajectory.latents[g]).numpy()
                    rows[name].append({"episode": trajectory.name, **goal_stats(s, remaining, 2)})
        out[dataset] = rows
    return out


def summarise(rows: list[dict], by: str) -> dict:
    groups = np.array([r[by] for r in rows])
    return {k: interval(np.array([r[k] for r in rows]), groups) for k in rows[0] if k not in ("seed", "episode")}


def markdown(report: dict) -> str:
    def f(d):
        return "–" if d is None else f"{d['mean']:.2f} [{d['low']:.2f}, {d['high']:.2f}]"
    lines = ["# nwm score-eval\n", f"{report['tasks']} {report['split']} navigation goals (seeds "
             f"{report['first_seed']}+) and the held-out real episodes; Spearman's rho of the score with the "
             "distance still to go (1 = ranks views exactly by it), monotonicity (share of steps toward the goal "
             "that lower the score), the farthest distance at which the view already meets the arrival threshold. "
             "Mean [95% bootstrap over goals / episodes].\n",
             "| data | score | goals | Spearman | monotonic | arrives early (m) |", "|---|---|---:|---:|---:|---:|"]
    for data, by_score in report["summary"].items():
        for name, d in by_score.items():
            lines.append(f"| {data} | {name} | {d['goals']} | {f(d['spearman'])} | {f(d['monotonic'])} | "
                         f"{f(d.get('arrives_early_m'))} |")
    return "\n".join(lines) + "\n"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--tasks", type=int, default=50, help="navigation goals of the split")
    parser.add_argument("--split", choices=("test", "tuning"), default="test",
                        help=f"test: the nav-eval test goals (seeds {NAV_SEED} on, report only); tuning: seeds "
                             f"{NAV_TUNING_SEED} on, synthetic only, for choosing settings")
    parser.add_argument("--datasets", default="synthetic,go_stanford,go2", help="comma-separated")
    parser.add_argument("--scores", default=",".join(GOAL_SCORES), help="comma-separated goal scores to compare")
    parser.add_argument("--goal-distance", help="goal-distance checkpoint (default: the embedded one)")
    parser.add_argument("--representation", default="ae")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("docs/results/goal_score"))


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    representation = load_representation(args.representation)
    scorers = {}
    for name in [s.strip() for s in args.scores.split(",") if s.strip()]:
        distance = load_goal_distance(args.goal_distance, args.representation) if name == "learned" else None
        scorers[name] = (torch.inference_mode()(goal_scorer(PlanConfig(goal_score=name), distance)),
                         default_threshold(name, distance))
    datasets = [d.strip() for d in args.datasets.split(",") if d.strip()]
    if args.split == "tuning":  # the real episodes here are held out for reporting
        datasets = [d for d in datasets if d == "synthetic"]
    first_seed = NAV_SEED if args.split == "test" else NAV_TUNING_SEED
    summary, raw = {}, {}
    if "synthetic" in datasets:
        raw["synthetic"] = synthetic_rows(scorers, representation, args.tasks, first_seed)
    real = {name: spec for name, spec in (("go_stanford", gnm_source(GO_STANFORD, GO_STANFORD_HELD_OUT)),
                                          ("go2", gnm_source(GO2, GO2_HELD_OUT, GO2_RATE_HZ)))
            if name in datasets}
    missing = [n for n in real if not (GO_STANFORD if n == "go_stanford" else GO2).is_dir()]
    for name in missing:
        print(f"score-eval: skipping {name}: {GO_STANFORD if name == 'go_stanford' else GO2} not found "
              "(the shared real data is not beside this checkout)")
        real.pop(name)
    raw.update(real_rows(scorers, representation, real))
    for data, by_score in raw.items():
        by = "seed" if data == "synthetic" else "episode"
        summary[data] = {name: {"goals": len(rows), **summarise(rows, by)} for name, rows in by_score.items() if rows}
    report = {"tasks": args.tasks, "split": args.split, "first_seed": first_seed,
              "thresholds": {k: v[1] for k, v in scorers.items()}, "summary": summary, "rows": raw}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "score_eval.json").write_text(json.dumps(report, indent=1) + "\n")
    (args.out / "score_eval.md").write_text(markdown(report))
    print(markdown(report))
    return 0

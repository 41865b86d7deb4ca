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

What CEM asks of a score is narrower: the order of one pose's candidates, about a metre apart. So at poses
every 0.75 m along each synthetic path (facing along it), 48 candidates are drawn as CEM's first round draws
them (`samplers.first_round_knots`, the robot driving at 0.3 m/s) and their true endpoint views are scored;
per pose, Spearman's rho of the score with the true metres still to go from each endpoint
(`GoalField.metres_to_go`, the learned distance's target) and the regret: the metres the score's pick is
farther than the best candidate (a random pick's regret beside it). Means [95 % bootstrap over goals; real:
over episodes].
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
from nwm_core.data.synth.paths import is_free
from nwm_core.data.synth.render import Camera, Renderer
from nwm_core.data.trajectory import compose_pose
from nwm_core.evaluate.bootstrap import interval
from nwm_core.planning.metrics import candidate_ranking, rank_correlation
from nwm_core.evaluate.protocol import load_eval_sets
from nwm_core.planning.arrival import default_threshold
from nwm_core.planning.cem import GOAL_SCORES, PlanConfig, goal_scorer
from nwm_core.planning.learned_distance import load_goal_distance
from nwm_core.planning.poses import compose_steps
from nwm_core.planning.samplers import first_round_knots, knots_to_steps
from nwm_core.representation import load_representation
from nwm_core.sim.goal_field import GoalField
from nwm_core.sim.robot import ROBOT_RADIUS
from nwm_core.sim.tasks import navigation_task

SPACING_M = 0.25
REAL_GOAL_EVERY, REAL_VIEWS = 8, 24
CANDIDATE_SPACING_M, CANDIDATES, CANDIDATE_TWIST = 0.75, 48, (0.3, 0.0)  # the candidate-ranking poses and draws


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


def candidate_endpoints(world, pose: np.ndarray, generator: torch.Generator) -> np.ndarray:
    """(N, 3) world endpoints of CEM's first-round candidates from `pose`, those on free ground (N <= CANDIDATES)."""
    config = PlanConfig()
    knots = first_round_knots(config.prior, config.sampler, CANDIDATES, generator, CANDIDATE_TWIST,
                              config.step_seconds)
    ends = compose_pose(pose, compose_steps(knots_to_steps(knots, config.steps).double().numpy())[:, -1])
    return ends[[is_free(world, e[:2], ROBOT_RADIUS) for e in ends]]


def candidate_stats(scores: np.ndarray, metres: np.ndarray, random_pick: int) -> dict:
    """How one pose's candidates rank: Spearman with the true metres to go, and the regret (m) of the score's
    pick and of the candidate `random_pick` (one random draw per pose, the same for every score) against the
    nearest candidate."""
    return {**candidate_ranking(scores, metres), "random_regret_m": float(metres[random_pick] - metres.min())}


def synthetic_rows(scorers: dict, representation, tasks: int, first_seed: int = NAV_SEED
                   ) -> tuple[dict[str, list[dict]], dict[str, list[dict]]]:
    """(per goal: path statistics, per goal: the mean candidate statistics of its path's poses), by score."""
    rows, candidate_rows = {name: [] for name in scorers}, {name: [] for name in scorers}
    generator, rng = torch.Generator().manual_seed(0), np.random.default_rng(0)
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
        field, per_pose = GoalField(world, task.goal), {name: [] for name in scorers}
        for pose in path_views(task.waypoints, CANDIDATE_SPACING_M)[0][:-1]:  # the last one stands at the goal
            ends = candidate_endpoints(world, pose, generator)
            if len(ends) < 8:  # boxed in: too few to rank
                continue
            metres = np.array([field.metres_to_go(e) for e in ends])
            latents, random_pick = representation.encode(renderer.render(ends)), int(rng.integers(len(ends)))
            for name, (score, _) in scorers.items():
                per_pose[name].append(candidate_stats(score(latents, goal).numpy(), metres, random_pick))
        for name, stats in per_pose.items():
            if stats:
                candidate_rows[name].append({"seed": seed, "poses": len(stats),
                                             **{k: float(np.mean([p[k] for p in stats])) for k in stats[0]}})
    return rows, candidate_rows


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
    if report.get("candidates"):
        lines += ["", f"One pose's CEM candidates ({CANDIDATES} first-round draws every {CANDIDATE_SPACING_M} m along "
                  "each synthetic path, true endpoint views): Spearman's rho with the true metres to go from each "
                  "endpoint, and the metres the score's pick is farther than the best candidate (regret; a random "
                  "pick's beside it). Per goal, the mean over its poses.\n",
                  "| score | goals | poses | Spearman | regret (m) | random pick's regret (m) |",
                  "|---|---:|---:|---:|---:|---:|"]
        for name, d in report["candidates"].items():
            lines.append(f"| {name} | {d['goals']} | {d['poses']} | {f(d['spearman'])} | {f(d['regret_m'])} | "
                         f"{f(d['random_regret_m'])} |")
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
    summary, raw, candidates, candidate_raw = {}, {}, {}, {}
    if "synthetic" in datasets:
        raw["synthetic"], candidate_raw = synthetic_rows(scorers, representation, args.tasks, first_seed)
        candidates = {name: {"goals": len(rows), "poses": sum(r["poses"] for r in rows),
                             **summarise([{k: v for k, v in r.items() if k != "poses"} for r in rows], "seed")}
                      for name, rows in candidate_raw.items() if rows}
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
              "thresholds": {k: v[1] for k, v in scorers.items()}, "summary": summary, "candidates": candidates,
              "rows": raw, "candidate_rows": candidate_raw}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "score_eval.json").write_text(json.dumps(report, indent=1) + "\n")
    (args.out / "score_eval.md").write_text(markdown(report))
    print(markdown(report))
    return 0

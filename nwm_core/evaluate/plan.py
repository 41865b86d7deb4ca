"""`nwm plan-eval`: CEM toward a real goal frame 2 s ahead, scored by ATE/RPE against the real path.

    nwm plan-eval                                         # embedded default: held-out synthetic + go_stanford
    nwm plan-eval --checkpoint ckpt --datasets synthetic --synthetic 24 --euler-steps 4 --out runs/pe

For each start s of a held-out trajectory the history is the H frames ending at s, the goal
is the real latent at s + 8, and the truth is the real poses s+1..s+8 in the frame of pose s.
CEM is told the robot's current motion (the last history step as a unicycle twist, as the
node passes odometry), so its samples centre on it and "keep moving" is always a candidate.
Baselines: the best round-0 candidate of the same planning call (pure prior samples, so the
same noise as CEM by construction: what refinement adds), and constant velocity (the last
history step repeated 8 times: what a planner must beat to have read the goal at all).
Metrics: ATE and RPE over the 8 planned poses, and the final position error (metres between
the plan's last pose and the real one: where the robot would end up).
Two diagnostics: "unscored mean" averages the first top-k round-0 samples, CEM's update with
blindly picked elites, so what averaging alone gives (shrinking toward the prior mean) is not
credited to the model's scores; and the per-start rank correlation between round-0 goal
distance and ATE says whether the score points at the real path at all.
Held-out synthetic worlds use `nwm_core.data.splits.COUNTERFACTUAL_SEED` (920000+), a range of
their own, so no world here was trained on or used to choose a setting; `--split tuning` plans in
worlds from `PLAN_TUNING_SEED` (960000+) instead, synthetic only, for choosing settings.
Intervals are paired bootstrap 95% of per-start ATE differences, resampling starts and
(stricter: starts of one trajectory are correlated) whole trajectories.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from nwm_core.data.splits import (COUNTERFACTUAL_SEED, GO_STANFORD, GO_STANFORD_HELD_OUT, PLAN_TUNING_SEED,
                                  synth_source)
from nwm_core.data.trajectory import STEP_SECONDS, relative_pose
from nwm_core.errors import DataError
from nwm_core.evaluate.bootstrap import interval
from nwm_core.evaluate.protocol import EvalSet, load_eval_sets
from nwm_core.model.precision import CHOICES
from nwm_core.planning import KNOTS, MODES, PRIORS, PlanConfig, ate, compose_steps, plan_from_history, rpe
from nwm_core.planning.metrics import rank_correlation
from nwm_core.data.synth.generate import world_of_trajectory
from nwm_core.data.synth.render import Renderer
from nwm_core.planning.cem import GOAL_SCORES
from nwm_core.planning.learned_distance import load_goal_distance
from nwm_core.sim.follower import plan_twists
from nwm_core.planning.true_forecast import TrueForecast
from nwm_core.trained_model import describe, load_trained_model

HORIZON_STEPS = round(2.0 / STEP_SECONDS)  # 2 s ahead (8 steps): the goal and the planned path
METHODS = ("cem", "random", "constant_velocity", "unscored_mean")
DATASETS = ("synthetic", "go_stanford")
DEFAULT_GO_STANFORD = GO_STANFORD / GO_STANFORD_HELD_OUT[0]


def truth_path(poses: np.ndarray, start: int, steps: int = HORIZON_STEPS) -> np.ndarray:
    """The real poses start+1..start+steps (steps, 3) in the frame of the pose at `start`."""
    return relative_pose(poses[start], poses[start + 1 : start + steps + 1])


def constant_velocity(poses: np.ndarray, start: int, steps: int = HORIZON_STEPS) -> np.ndarray:
    """The last history step relative_pose(pose[start-1], pose[start]) repeated `steps` times (steps, 3)."""
    step = relative_pose(poses[start - 1], poses[start])
    return compose_steps(np.broadcast_to(step, (steps, 3)))


def start_indices(length: int, history: int, count: int) -> np.ndarray:
    """Up to `count` starts spread evenly over those with a full history, a previous pose and 8 steps ahead."""
    first, last = max(history - 1, 1), length - 1 - HORIZON_STEPS
    if last < first:
        return np.empty(0, dtype=int)
    return np.unique(np.linspace(first, last, min(count, last - first + 1)).round().astype(int))


@dataclass
class DatasetRun:
    """Per-start paths and metrics of one dataset, plus what is needed to draw one start."""

    name: str
    prior: str
    episodes: list[str] = field(default_factory=list)
    starts: list[int] = field(default_factory=list)
    metrics: dict[str, dict[str, list[float]]] = field(
        default_factory=lambda: {m: {"ate": [], "rpe": [], "final": [], "goal_distance": []} for m in METHODS})
    call_s: list[float] = field(default_factory=list)
    score_ate_rank_correlation: list[float] = field(default_factory=list)  # over round-0 candidates, per start
    drawings: list[dict] = field(default_factory=list)  # per start: plan, elite and true paths, predicted goal latent
    skipped: list[str] = field(default_factory=list)  # trajectories too short for one start


def evaluate_set(trained, eval_set: EvalSet, config: PlanConfig, history: int, starts_per_trajectory: int,
                 seed: int = 0, progress: bool = True, true_views: bool = False, distance=None) -> DatasetRun:
    """Plan from every chosen start of `eval_set`; start i of the dataset uses generator seed (seed, i).

    `true_views`: CEM scores the renderer's true view at each candidate's endpoint instead of the model's
    prediction (synthetic sets only: `planning.true_forecast.TrueForecast`).
    `distance`: the goal distance for goal_score "learned"."""
    prior = eval_set.name if eval_set.name in PRIORS else trained.serving["action_prior"]
    config = replace(config, prior=PRIORS[prior])
    chosen = [(k, s) for k, t in enumerate(eval_set.trajectories)
              for s in start_indices(len(t), history, starts_per_trajectory)]
    run = DatasetRun(eval_set.name, prior, skipped=[t.name for t in eval_set.trajectories
                                                    if not len(start_indices(len(t), history, 1))])
    renderers: dict[int, Renderer] = {}  # true views: one world and renderer per trajectory, for all its starts
    for i, (k, s) in enumerate(tqdm(chosen, desc=f"plan-eval {eval_set.name}", unit="start", disable=not progress)):
        trajectory = eval_set.trajectories[k]
        goal = trajectory.latents[s + HORIZON_STEPS]
        generator = torch.Generator().manual_seed(seed * 1_000_003 + i)
        twist = plan_twists(relative_pose(trajectory.poses[s - 1], trajectory.poses[s])[None])[0]  # current motion
        forecast = None
        if true_views:
            if k not in renderers:
                renderers[k] = Renderer(world_of_trajectory(trajectory.name))
            forecast = TrueForecast(renderers[k], trained.representation.encode, trajectory.poses[s])
        result = plan_from_history(trained.model, trajectory.latents[s - history + 1 : s + 1], goal, config, generator,
                                   velocity=(float(twist[0]), float(twist[1])), fov_degrees=trajectory.fov_degrees,
                                   distance=distance, forecast=forecast)
        best = int(result.scores[0].argmin())
        truth = truth_path(trajectory.poses, s)
        paths = {"cem": result.poses, "random": compose_steps(result.candidates[0][best]),
                 "constant_velocity": constant_velocity(trajectory.poses, s),
                 # knots -> steps is linear
                 "unscored_mean": compose_steps(result.candidates[0][: config.top_k].mean(0))}
        distances = {"cem": result.score, "random": float(result.scores[0][best])}
        for method, path in paths.items():
            run.metrics[method]["ate"].append(float(ate(path, truth)))
            run.metrics[method]["rpe"].append(float(rpe(path, truth)))
            run.metrics[method]["final"].append(float(np.hypot(*(path[-1, :2] - truth[-1, :2]))))
            run.metrics[method]["goal_distance"].append(distances.get(method, float("nan")))
        run.episodes.append(trajectory.name)
        run.starts.append(int(s))
        run.call_s.append(result.timings["cache_build_s"] + result.timings["total_s"])
        run.score_ate_rank_correlation.append(rank_correlation(result.scores[0],
                                                               ate(compose_steps(result.candidates[0]), truth)))
        run.drawings.append({"plan": result.poses, "elites": compose_steps(result.elites), "truth": truth,
                             "trajectory": k, "start": int(s), "predicted_goal_latent": result.predicted_goal_latent})
    return run


def summarise(run: DatasetRun) -> dict:
    """Means with intervals per method and metric, and the paired ATE differences to CEM."""
    by_start, by_trajectory = np.arange(len(run.starts)), np.array(run.episodes)
    m = {method: {k: np.array(v) for k, v in metrics.items()} for method, metrics in run.metrics.items()}
    methods = {method: {k: interval(v, by_start) for k, v in metrics.items() if np.isfinite(v).all()}
               for method, metrics in m.items()}
    gains = {f"{b}_minus_cem_ate": {"by_start": interval(m[b]["ate"] - m["cem"]["ate"], by_start),
                                    "by_trajectory": interval(m[b]["ate"] - m["cem"]["ate"], by_trajectory)}
             for b in METHODS[1:]}
    return {"trajectories": len(set(run.episodes)), "starts": len(run.starts), "prior": run.prior,
            "skipped_trajectories": {"count": len(run.skipped), "names": run.skipped},
            "methods": methods, **gains,
            "score_ate_rank_correlation": interval(np.array(run.score_ate_rank_correlation), by_start),
            "plan_call_s": {"mean": float(np.mean(run.call_s)), "median": float(np.median(run.call_s))},
            "per_start": [{"trajectory": e, "start": s, **{f"{method}_{k}": m[method][k][i] for method in METHODS
                                                           for k in ("ate", "rpe")}}
                          for i, (e, s) in enumerate(zip(run.episodes, run.starts))]}


def macro(datasets: dict) -> dict:
    """Each dataset weighs the same, whatever its number of starts."""
    return {method: {k: float(np.mean([d["methods"][method][k]["mean"] for d in datasets.values()]))
                     for k in ("ate", "rpe", "final")}
            for method in METHODS} | {"datasets": len(datasets)}


METRIC_LABELS = {"ate": "ATE", "rpe": "RPE", "final": "final position error"}
LABELS = {"cem": "CEM", "random": "random best", "constant_velocity": "const velocity",
          "unscored_mean": "unscored mean"}


def markdown(report: dict) -> str:
    def f(d):
        return f"{d['mean']:.3f} [{d['low']:.3f}, {d['high']:.3f}]"
    s, datasets, mac = report["settings"], report["datasets"], report["macro"]
    lines = [f"# nwm plan-eval\n\n{report['model']['describe']}; {s['mode']} mode, {s['candidates']} candidates, "
             f"top-{s['top_k']}, {s['iterations']} CEM update(s), {s['sampler']} sampler, "
             f"motion prior weight {s['motion_prior_weight']:g}, {'hidden' if s['hide_unseen'] else 'predicted'} "
             f"unseen columns, Euler-{s['euler_steps']}, "
             f"history {s['history']}, goal {HORIZON_STEPS} steps (2 s) ahead, "
             f"{s['split']} split, seed {s['seed']}.\n",
             "Metres, mean [95% bootstrap over starts]; lower is better. random best = best-scored of CEM's round-0 "
             "prior samples (same call, same noise); const velocity = last history step repeated; unscored mean = "
             "the first top-k round-0 samples averaged without scores (diagnostic).\n"]
    for metric in ("ate", "rpe", "final"):
        lines += [f"| {METRIC_LABELS[metric]} | starts (traj) | " + " | ".join(LABELS[m] for m in METHODS) + " |",
                  "|---|---:" + "|---:" * len(METHODS) + "|"]
        lines += [f"| {name} | {d['starts']} ({d['trajectories']}) | "
                  + " | ".join(f(d["methods"][m][metric]) for m in METHODS) + " |" for name, d in datasets.items()]
        lines += [f"| macro ({mac['datasets']} datasets) | | "
                  + " | ".join(f"{mac[m][metric]:.3f}" for m in METHODS) + " |", ""]
    others = METHODS[1:]
    lines += ["Paired ATE difference, method - CEM (positive: CEM better), 95% bootstrap resampling starts "
              "/ whole trajectories (one trajectory: the second is degenerate):", "",
              "| dataset | " + " | ".join(f"{LABELS[m]} - CEM" for m in others)
              + " | goal distance CEM / random best | rank corr. score vs ATE | plan call (s) |",
              "|---" + "|---:" * (len(others) + 3) + "|"]
    for name, d in datasets.items():
        gains = [d[f"{m}_minus_cem_ate"] for m in others]
        lines.append(f"| {name} | " + " | ".join(f"{f(g['by_start'])} / {f(g['by_trajectory'])}" for g in gains)
                     + f" | {d['methods']['cem']['goal_distance']['mean']:.4f} / "
                     f"{d['methods']['random']['goal_distance']['mean']:.4f}"
                     f" | {f(d['score_ate_rank_correlation'])} | {d['plan_call_s']['mean']:.2f} |")
    for name, reason in report["skipped_datasets"].items():
        lines.append(f"\n{name}: skipped ({reason})")
    for name, d in datasets.items():
        if d["skipped_trajectories"]["count"]:
            lines.append(f"\n{name}: {d['skipped_trajectories']['count']} trajectories too short for one start: "
                         + ", ".join(d["skipped_trajectories"]["names"]))
    return "\n".join(lines) + "\n"


def draw(trained, run: DatasetRun, eval_set: EvalSet, path: Path) -> dict:
    """The start whose CEM ATE is nearest the dataset's median: a typical case, not the best one."""
    from nwm_core.evaluate.plan_plot import plot_plan  # matplotlib only for those who draw

    errors = np.array(run.metrics["cem"]["ate"])
    i = int(np.abs(errors - np.median(errors)).argmin())
    d = run.drawings[i]
    predicted = trained.representation.decode(d["predicted_goal_latent"].unsqueeze(0))[0]
    title = f"{eval_set.trajectories[d['trajectory']].name}@{d['start']}\nCEM ATE {errors[i]:.2f} m (median)"
    plot_plan(path, d["plan"], d["elites"], d["truth"], eval_set.images[d["trajectory"]][d["start"] + HORIZON_STEPS],
              predicted, title)
    return {"file": path.name, "trajectory": eval_set.trajectories[d["trajectory"]].name, "start": d["start"]}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", help="world-model checkpoint (default: the embedded one)")
    parser.add_argument("--datasets", default=",".join(DATASETS),
                        help=f"comma-separated subset of {','.join(DATASETS)}")
    parser.add_argument("--synthetic", type=int, default=16,
                        help=f"held-out synthetic trajectories (seeds from {COUNTERFACTUAL_SEED})")
    parser.add_argument("--synthetic-steps", type=int, default=48, help="length of each synthetic trajectory")
    parser.add_argument("--go-stanford", type=Path,
                        help=f"a GNM trajectory folder (default: {DEFAULT_GO_STANFORD}, skipped if absent)")
    parser.add_argument("--starts-per-trajectory", type=int, default=4)
    parser.add_argument("--candidates", type=int, default=120)
    parser.add_argument("--top-k", type=int, default=3)
    parser.add_argument("--iterations", type=int, default=1, help="CEM updates")
    parser.add_argument("--euler-steps", type=int, help="default: the checkpoint's serving value")
    parser.add_argument("--sampler", default="curve", choices=list(KNOTS))
    parser.add_argument("--hide-unseen", action="store_true",
                        help="score predictions with the columns each turn brings into view at the latents' mean")
    parser.add_argument("--motion-prior-weight", type=float, default=PlanConfig().motion_prior_weight,
                        help="weight of the keep-the-current-motion prior in choosing elites (0: goal score alone)")
    parser.add_argument("--mode", default="direct", choices=MODES)
    parser.add_argument("--predictions", choices=("model", "truth"), default="model",
                        help="what CEM scores: the model's predictions, or the renderer's true endpoint views (the "
                             "planner's ceiling; synthetic datasets only)")
    parser.add_argument("--goal-score", choices=GOAL_SCORES, default=PlanConfig().goal_score,
                        help="pooled cosine or the learned goal distance")
    parser.add_argument("--goal-distance", help="goal-distance checkpoint (default: the embedded one)")
    parser.add_argument("--split", choices=("test", "tuning"), default="test",
                        help=f"test: held-out worlds from {COUNTERFACTUAL_SEED} and go_stanford (report these); "
                             f"tuning: synthetic worlds from {PLAN_TUNING_SEED}, for choosing settings")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--dtype", default="auto", choices=CHOICES,
                        help="model precision: auto = bfloat16 where the hardware runs it natively (as nwm_node)")
    parser.add_argument("--out", type=Path, default=Path("docs/results/plan_eval"), help="output folder")


def _sources(args) -> tuple[dict[str, str], dict[str, str]]:
    """({dataset: data source spec}, {dataset: why it was skipped})."""
    names = [n.strip() for n in args.datasets.split(",") if n.strip()]
    unknown = sorted(set(names) - set(DATASETS))
    if unknown or not names:
        raise DataError(f"--datasets: unknown {', '.join(unknown) or '(none given)'}; "
                        f"choose from {', '.join(DATASETS)}")
    if args.starts_per_trajectory < 1 or args.synthetic < 1:
        raise DataError("--starts-per-trajectory and --synthetic must be at least 1")
    specs, skipped = {}, {}
    tuning = args.split == "tuning"
    if "synthetic" in names:
        first = PLAN_TUNING_SEED if tuning else COUNTERFACTUAL_SEED
        specs["synthetic"] = synth_source(args.synthetic, first, args.synthetic_steps)
    if "go_stanford" in names and tuning:
        skipped["go_stanford"] = "its held-out trajectory is for reporting; the tuning split is synthetic only"
        print(f"plan-eval: skipping go_stanford: {skipped['go_stanford']}")
    elif "go_stanford" in names:
        folder = args.go_stanford or DEFAULT_GO_STANFORD
        if folder.is_dir():
            specs["go_stanford"] = f"gnm:{folder}"
        elif args.go_stanford:
            raise DataError(f"--go-stanford {folder}: not found")
        else:
            skipped["go_stanford"] = (f"{folder} not found: "
                                      "real data lives beside the checkout in the project's workspace")
            print(f"plan-eval: skipping go_stanford: {skipped['go_stanford']}")
    if not specs:
        raise DataError("no dataset to evaluate: " + "; ".join(f"{k}: {v}" for k, v in skipped.items()))
    return specs, skipped


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    specs, skipped = _sources(args)
    trained = load_trained_model(args.checkpoint).in_dtype(args.dtype)
    history = trained.serving["history_frames"]
    config = PlanConfig(candidates=args.candidates, top_k=args.top_k, iterations=args.iterations, sampler=args.sampler,
                        motion_prior_weight=args.motion_prior_weight, hide_unseen=args.hide_unseen, mode=args.mode,
                        euler_steps=args.euler_steps or trained.serving["euler_steps"], goal_score=args.goal_score)
    truth = args.predictions == "truth"
    if truth and set(specs) - {"synthetic"}:
        for name in set(specs) - {"synthetic"}:
            skipped[name] = "--predictions truth needs the renderer: synthetic worlds only"
            print(f"plan-eval: skipping {name}: {skipped[name]}")
        specs = {k: v for k, v in specs.items() if k == "synthetic"}
    distance = (load_goal_distance(args.goal_distance, trained.representation_name)
                if args.goal_score == "learned" else None)
    print(f"plan-eval {describe(trained)}: {config.mode}, {config.candidates} candidates, "
          f"{config.iterations} update(s), Euler-{config.euler_steps}, history {history}, {trained.model.dtype}",
          flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    datasets, plots = {}, {}
    for name, spec in specs.items():
        (eval_set,) = load_eval_sets([spec], trained.representation)
        eval_set = replace(eval_set, name=name)
        dataset_run = evaluate_set(trained, eval_set, config, history, args.starts_per_trajectory, args.seed,
                                   true_views=truth, distance=distance)
        if not dataset_run.starts:
            skipped[name] = (f"all {len(dataset_run.skipped)} trajectories shorter than "
                             f"history {history} + {HORIZON_STEPS} steps")
            continue
        datasets[name] = summarise(dataset_run)
        plots[name] = draw(trained, dataset_run, eval_set, args.out / f"{name}.png")
    if not datasets:
        raise DataError("no start to plan from: " + "; ".join(f"{k}: {v}" for k, v in skipped.items()))
    report = {
        "model": {"checkpoint": trained.source, "describe": describe(trained), "serving": trained.serving,
                  "training": {k: trained.training.get(k) for k in ("recipe", "step", "wall_seconds", "final_loss")}},
        "settings": {**{k: v for k, v in asdict(config).items() if k != "prior"}, "history": history,
                     "horizon_steps": HORIZON_STEPS, "starts_per_trajectory": args.starts_per_trajectory,
                     "seed": args.seed, "threads": args.threads, "split": args.split, "data": specs,
                     "predictions": args.predictions},
        "datasets": {name: {**d, "plot": plots[name]} for name, d in datasets.items()},
        "macro": macro(datasets),
        "skipped_datasets": skipped,
    }
    (args.out / "plan_eval.json").write_text(json.dumps(report, indent=1) + "\n")
    (args.out / "plan_eval.md").write_text(markdown(report))
    print((args.out / "plan_eval.md").read_text())
    return 0

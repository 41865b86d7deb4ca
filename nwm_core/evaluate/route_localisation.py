"""`nwm route-eval`: can a taught route's nodes localise a second pass of real trajectories?

    nwm route-eval                                   # every real trajectory with frames, both goal scores
    nwm route-eval --scores cosine --datasets go2 --out out/route

Every real trajectory with frames (`data.splits.real_sources`: go_stanford, Go2 at the model's 4 Hz; SCAND has
no frames) is taught as a route: its nodes are `route.folder.select_nodes` over its poses (a node every 1 m
driven or 30 degrees turned, the first and last frames always), the whole trajectory at phase 0. The second
pass is every frame that is not a node: the same path resampled at the other phases of the spacing, so each
view lies between two nodes and none is a copy of one. (Teaching the first half and repeating the second
would ask to localise views of a stretch the route never saw: these trajectories drive each place once.)

Each view's truth is the odometry's nearest node: the least pose distance in spacing units,
sqrt((metres / spacing_m)^2 + (turn / spacing_deg)^2), so a node 1 m away counts as one 30 degrees off. Position
alone cannot tell the nodes of a turn on the spot apart, nor a path's two passes of one place in opposite
directions. A tie goes to the node ahead: a view midway between two nodes is where the tracker's gate
(`route.tracker`, half a spacing) moves its answer on, and both goal scores rank a node as a goal to drive to,
which the node ahead is. Beside it, position-only truth (the same tie rule) for comparison.

Each view is localised by each goal score (`planning.cem.goal_scorer`: the pooled cosine, the learned goal
distance) two ways: globally (the node of least score among all of them) and by `route.tracker.RouteTracker`
(the follower's windowed, odometry-gated localiser, started at node 0, the views fed in driving order with the
odometry's path length since the previous view). Per dataset: the share of views within one node of the truth,
the share exactly on it, the mean |node index error|; mean [95 % bootstrap over trajectories].
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from tqdm import tqdm

from nwm_core.data.splits import SHARED_DATA, real_sources
from nwm_core.data.trajectory import wrap_angle
from nwm_core.errors import DataError
from nwm_core.evaluate.bootstrap import interval
from nwm_core.evaluate.protocol import load_eval_sets
from nwm_core.planning.cem import GOAL_SCORES, PlanConfig, goal_scorer
from nwm_core.checkpoint import read_checkpoint
from nwm_core.evaluate.real_eval import trained_episodes
from nwm_core.planning.learned_distance import DEFAULT_GOAL_DISTANCE, load_goal_distance
from nwm_core.route.folder import SPACING_DEG, SPACING_M, select_nodes
from nwm_core.route.tracker import RouteTracker, TrackerConfig, default_tracker
from nwm_core.trained_model import describe, load_trained_model

METHODS = ("global", "tracker", "tracker_no_lost")
NO_LOST = TrackerConfig(lost_score=math.inf)  # the tracker's localiser alone: no view is ever off the route
TARGET = 0.90  # the share of views within one node that localisation must reach, per dataset
TIE_TOLERANCE = 1e-9  # pose distances (spacing units) this close are a tie, resolved toward the node ahead


def distance_trained_on(path: str | Path) -> set[str]:
    """The real runs a goal-distance checkpoint trained on, with those of any it was fine-tuned from (`--init`)."""
    config, seen = read_checkpoint(path)[1], set()
    while config:
        training = config.get("training") or {}
        seen |= trained_episodes(training)
        config = training.get("init")
    return seen


def nearest_node(poses: np.ndarray, node_poses: np.ndarray, spacing_m: float = SPACING_M,
                 spacing_deg: float | None = SPACING_DEG) -> np.ndarray:
    """(M,) the nearest of `node_poses` (N, 3) to each of `poses` (M, 3) by the pose distance in spacing units
    (`spacing_deg` None: by position alone); a tie goes to the later node, the one ahead."""
    d2 = np.sum(np.square((poses[:, None, :2] - node_poses[None, :, :2]) / spacing_m), axis=-1)  # (M, N)
    if spacing_deg is not None:
        d2 = d2 + np.square(wrap_angle(poses[:, None, 2] - node_poses[None, :, 2]) / math.radians(spacing_deg))
    d = np.sqrt(d2)
    near = d <= d.min(axis=1, keepdims=True) + TIE_TOLERANCE
    return d.shape[1] - 1 - np.argmax(near[:, ::-1], axis=1)


@torch.inference_mode()
def score_matrix(views: torch.Tensor, nodes: torch.Tensor, score) -> np.ndarray:
    """(M, N) the goal score of each view (M, C, 16, 16) with each node (N, C, 16, 16) as the goal."""
    return np.stack([score(views, node).float().numpy() for node in nodes], axis=1)


def track(views: torch.Tensor, nodes: torch.Tensor, score, node_poses: np.ndarray, view_poses: np.ndarray,
          spacing_m: float = SPACING_M, config: TrackerConfig = TrackerConfig(), spacing_deg: float = SPACING_DEG
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """((M,) node, (M,) its score, (M,) lost) the tracker's answer for each view fed in order with its odometry
    pose `view_poses` (M, 3), started at node 0 (placed there at the first view's odometry)."""
    tracker = RouteTracker(nodes, score, config, start=0, node_poses=node_poses, spacing_m=spacing_m,
                           spacing_deg=spacing_deg)
    with torch.inference_mode():
        answers = [tracker.update(view, pose) for view, pose in zip(views, view_poses)]
    return (np.array([a.node for a in answers], dtype=np.int64), np.array([a.score for a in answers]),
            np.array([a.lost for a in answers]))


def localise_trajectory(latents: torch.Tensor, poses: np.ndarray, scorers: dict, spacing_m: float = SPACING_M,
                        spacing_deg: float = SPACING_DEG, trackers: dict[str, TrackerConfig] | None = None
                        ) -> dict | None:
    """One trajectory taught at phase 0 and every other frame localised: its nodes (frame indices), the views
    (frame indices), their truths and, per score and method, the node each view was put at and its error.
    None when every frame is a node (nothing between them to localise). `trackers`: each score's tracker settings
    (default: `TrackerConfig()`; the command passes `default_tracker`'s, the follower's)."""
    nodes = select_nodes(poses, spacing_m, spacing_deg)
    views = np.setdiff1d(np.arange(len(poses)), nodes)
    if len(views) == 0:
        return None
    node_poses = poses[nodes]
    truth = nearest_node(poses[views], node_poses, spacing_m, spacing_deg)
    truth_position = nearest_node(poses[views], node_poses, spacing_m, None)
    node_latents, view_latents = latents[nodes], latents[views]
    out = {"nodes": nodes.tolist(), "views": views.tolist(), "truth": truth.tolist(),
           "truth_position": truth_position.tolist(), "localised": {}}
    for name, score in scorers.items():
        if score is None:  # this score's distance trained on the trajectory: nothing held out to measure
            continue
        scores = score_matrix(view_latents, node_latents, score)
        found = {"global": scores.argmin(axis=1)}
        found["tracker"], best, lost = track(view_latents, node_latents, score, node_poses, poses[views],
                                             spacing_m, (trackers or {}).get(name, TrackerConfig()), spacing_deg)
        found["tracker_no_lost"] = track(view_latents, node_latents, score, node_poses, poses[views], spacing_m,
                                         NO_LOST, spacing_deg)[0]
        out["localised"][name] = {method: {"node": node.tolist(), "error": (node - truth).tolist()}
                                  for method, node in found.items()}
        out["localised"][name]["tracker"].update(score=best.tolist(), lost=lost.tolist())
    return out


def frame_rows(trajectories: dict[str, dict], score: str, method: str, truth: str = "truth") -> dict[str, np.ndarray]:
    """Per view of every trajectory: its trajectory's name and its |error| against `truth` ("truth" or
    "truth_position")."""
    names, errors = [], []
    for name, t in trajectories.items():
        if score not in t["localised"]:
            continue  # left out: the score's goal distance trained on it
        node, reference = np.array(t["localised"][score][method]["node"]), np.array(t[truth])
        names += [name] * len(node)
        errors.append(np.abs(node - reference))
    return {"episodes": np.array(names), "abs_error": np.concatenate(errors or [np.zeros(0)]).astype(np.float64)}


def summarise(trajectories: dict[str, dict], score: str, method: str, truth: str = "truth") -> dict | None:
    """None when every trajectory was left out of `score`."""
    rows = frame_rows(trajectories, score, method, truth)
    if len(rows["abs_error"]) == 0:
        return None
    episodes, error = rows["episodes"], rows["abs_error"]
    return {"views": len(error), "trajectories": len(set(episodes)),
            "within_one": interval((error <= 1).astype(np.float64), episodes),
            "exact": interval((error == 0).astype(np.float64), episodes),
            "abs_error": interval(error, episodes)}


def _f(d: dict, digits: int = 2) -> str:
    return f"{d['mean']:.{digits}f} [{d['low']:.{digits}f}, {d['high']:.{digits}f}]"


def markdown(report: dict) -> str:
    s = report["settings"]
    lines = ["# nwm route-eval: localising a second pass of every real trajectory among its own route's nodes", "",
             f"{report['model']}. Each trajectory is taught at phase 0 (`select_nodes`: a node every "
             f"{s['spacing_m']:g} m or {s['spacing_deg']:g} deg, first and last frames always); every frame between "
             "nodes is a view of the second pass. Truth: the odometry's nearest node by pose distance in spacing "
             "units (ties to the node ahead). Global: the node of least goal score among all, the view alone; "
             "tracker: `RouteTracker`'s answer, the view choosing among the node dead reckoning puts the robot at "
             "and its two neighbours (default settings, started at node 0, views in driving order): within one "
             "node is then mostly the odometry's doing, and its exact share is what the view adds. "
             f"Mean [95% bootstrap over trajectories]; target: within one node in >= {TARGET:.2f} "
             "of the views, per dataset.", "",
             "| dataset | score | method | trajectories | views | within one node | exact | mean abs node error | "
             "target |", "|---|---|---|---:|---:|---:|---:|---:|---|"]
    for dataset, by_score in report["summary"].items():
        for score, by_method in by_score.items():
            for method, d in by_method.items():
                met = "met" if d["within_one"]["mean"] >= TARGET else "missed"
                lines.append(f"| {dataset} | {score} | {method} | {d['trajectories']} | {d['views']} | "
                             f"{_f(d['within_one'])} | {_f(d['exact'])} | {_f(d['abs_error'])} | {met} |")
    lines += [""] if report.get("goal_distance") else []
    for d in report.get("goal_distance", []):
        lines.append(f"Learned goal distance {d['checkpoint']}: trained on "
                     + (f"{len(d['trained_on'])} real runs ({', '.join(d['trained_on'])})" if d["trained_on"]
                        else "no real run (synthetic worlds only)") + ".")
    if report.get("left_out"):
        lines.append(f"Left out of the learned rows, as every goal distance trained on them: "
                     f"{', '.join(report['left_out'])}.")
    lines += ["", "Against position-only truth (the nearest node by position alone, ties to the node ahead): within "
              "one node / exact. The two truths agree on "
              + ", ".join(f"{_pct(a)} of {d}'s views" for d, a in report["truth_agreement"].items()) + ".", "",
              "| dataset | score | method | within one node | exact |", "|---|---|---|---:|---:|"]
    for dataset, by_score in report["summary_position"].items():
        for score, by_method in by_score.items():
            for method, d in by_method.items():
                lines.append(f"| {dataset} | {score} | {method} | {_f(d['within_one'])} | {_f(d['exact'])} |")
    lost_rule = ", ".join(f"{k} {c['lost_score']:g}" for k, c in s["tracker"].items())
    lines += ["", f"The tracker's lost rule (every window node scoring worse than `lost_score`, {lost_rule}, for "
              f"{next(iter(s['tracker'].values()))['lost_views']} views in a row: `route.tracker.default_tracker`) and "
              "the score of the node it chose (10th, 50th, 90th percentile); while a view scores worse than "
              "`lost_score` the tracker keeps its last node (tracker_no_lost: the same tracker with the rule off).",
              "",
              "| dataset | score | views called lost | chosen node's score p10 / p50 / p90 |", "|---|---|---:|---:|"]
    for dataset, by_score in report["tracker_lost"].items():
        for score, v in by_score.items():
            lines.append(f"| {dataset} | {score} | {_pct(v['lost'])} | {v['score_p10']:.3f} / "
                         f"{v['score_median']:.3f} / {v['score_p90']:.3f} |")
    lines.append("")
    if report.get("skipped"):
        lines += ["Skipped: " + "; ".join(f"{k}: {v}" for k, v in report["skipped"].items()) + ".", ""]
    if report.get("figure"):
        lines += [f"![localisation of {report['figure_trajectories']}]({report['figure']})", ""]
    lines += [f"Command: `{report['command']}` ({report['seconds']:.0f} s)."]
    return "\n".join(lines) + "\n"


def _pct(share: float) -> str:
    return f"{100 * share:.0f} %"


ERROR_COLOURS = ListedColormap(["tab:green", "tab:orange", "tab:red"])
ERROR_NORM = BoundaryNorm([-0.5, 0.5, 1.5, 2.5], 3)


def plot_localisation(path: Path, examples: list[tuple[str, np.ndarray, dict]], scores: list[str]) -> Path:
    """A PNG: per example (title, poses (T, 3), `localise_trajectory`'s record) and score a row, per method a
    panel: the path, its nodes (numbered), and each view joined to the node it was put at, coloured by its error
    (green: the truth's node, orange: one off, red: further)."""
    rows = [(example, score) for example in examples for score in scores if score in example[2]["localised"]]
    extents = [np.ptp(poses[:, :2], axis=0) + 0.5 for (_, poses, _), _ in rows]
    heights = [float(np.clip(dy / dx, 0.35, 1.5)) for dx, dy in extents]  # each row as tall as its path
    width = 4.5
    fig = Figure(figsize=(width * len(METHODS), width * sum(heights) + 0.4 * len(rows) + 0.5), layout="constrained")
    axes = fig.subplots(len(rows), len(METHODS), squeeze=False, gridspec_kw={"height_ratios": heights})
    for row, ((title, poses, record), score) in enumerate(rows):
        nodes, views = np.array(record["nodes"]), np.array(record["views"])
        for col, method in enumerate(METHODS):
            ax, found = axes[row, col], record["localised"][score][method]
            node, error = np.array(found["node"]), np.minimum(np.abs(found["error"]), 2)
            ax.plot(poses[:, 0], poses[:, 1], color="0.75", lw=1, zorder=1)
            for v, n, e in zip(views, node, error):
                ax.plot([poses[v, 0], poses[nodes[n], 0]], [poses[v, 1], poses[nodes[n], 1]],
                        color=ERROR_COLOURS(int(e)), lw=0.6, alpha=0.6, zorder=2)
            ax.scatter(poses[views, 0], poses[views, 1], c=error, cmap=ERROR_COLOURS, norm=ERROR_NORM, s=14,
                       zorder=3)
            ax.scatter(poses[nodes, 0], poses[nodes, 1], marker="s", s=28, facecolor="white", edgecolor="black",
                       zorder=4)
            for k, i in enumerate(nodes):
                ax.annotate(str(k), poses[i, :2], fontsize=7, xytext=(3, 3), textcoords="offset points")
            ax.set(aspect="equal", xlabel="x (m)", ylabel="y (m)",
                   title=f"{title}\n{score}, {method}: {np.mean(error <= 1):.2f} within one node")
            ax.title.set_fontsize(9)
            ax.grid(alpha=0.3)
    fig.suptitle("route nodes (squares, numbered) and each second-pass view joined to the node it was localised at: "
                 "green the odometry's node, orange one off, red further", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--datasets", default="go_stanford,go2", help="comma-separated real datasets with frames")
    parser.add_argument("--scores", default=",".join(GOAL_SCORES), help="comma-separated goal scores to compare")
    parser.add_argument("--checkpoint", help="world model whose representation encodes the frames (default: the "
                                             "embedded one)")
    parser.add_argument("--goal-distance", help="goal-distance checkpoint (default: the embedded one); the real "
                                                "runs it trained on are left out of the learned rows")
    parser.add_argument("--fold-goal-distance", metavar="PATTERN",
                        help="one goal distance per fold, {fold} in the path (`nwm train-distance --real all "
                             "--hold-out-fold k`): each run is localised by the one that never trained on it")
    parser.add_argument("--folds", type=int, default=4, help="how many --fold-goal-distance checkpoints")
    parser.add_argument("--spacing-m", type=float, default=SPACING_M, help="route node spacing, metres driven")
    parser.add_argument("--spacing-deg", type=float, default=SPACING_DEG, help="route node spacing, degrees turned")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--out", type=Path, default=Path("docs/results/route_localisation"))


def _command(args: argparse.Namespace) -> str:
    parts = ["nwm route-eval"]
    defaults = {"datasets": "go_stanford,go2", "scores": ",".join(GOAL_SCORES), "checkpoint": None,
                "goal_distance": None, "fold_goal_distance": None, "folds": 4, "spacing_m": SPACING_M,
                "spacing_deg": SPACING_DEG, "threads": 1}
    parts += [f"--{k.replace('_', '-')} {getattr(args, k)}" for k, v in defaults.items() if getattr(args, k) != v]
    return " ".join(parts + [f"--out {args.out}"])


def run(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    torch.set_num_threads(args.threads)
    trained = load_trained_model(args.checkpoint)
    scores = [s.strip() for s in args.scores.split(",") if s.strip()]
    unknown = [s for s in scores if s not in GOAL_SCORES]
    if unknown or not scores:
        raise DataError(f"--scores {args.scores!r}: choose from {', '.join(GOAL_SCORES)}")
    if args.fold_goal_distance and args.goal_distance:
        raise DataError("give --goal-distance (one for every run) or --fold-goal-distance (one per fold), not both")
    if args.fold_goal_distance and "{fold}" not in args.fold_goal_distance:
        raise DataError(f"--fold-goal-distance {args.fold_goal_distance!r}: needs {{fold}} where the fold's number "
                        "goes")
    distances = []  # (checkpoint, GoalDistance, the real runs it trained on): one per fold, or one for every run
    if "learned" in scores:
        paths = ([args.fold_goal_distance.format(fold=k) for k in range(args.folds)] if args.fold_goal_distance
                 else [args.goal_distance or DEFAULT_GOAL_DISTANCE])
        distances = [(str(p), load_goal_distance(p, trained.representation_name), distance_trained_on(p))
                     for p in paths]
    fixed = {name: goal_scorer(PlanConfig(goal_score=name)) for name in scores if name != "learned"}
    trackers = {name: default_tracker(name, None, args.spacing_m) for name in fixed}

    def scorers_for(trajectory: str) -> tuple[dict, dict]:
        """Each score's scorer and tracker for `trajectory`; the learned one from the first distance that never
        trained on it (None: every one did, it is left out of the learned rows)."""
        chosen = dict(fixed)
        unseen = [d for _, d, seen in distances if trajectory not in seen]
        if "learned" in scores:
            chosen["learned"] = goal_scorer(PlanConfig(goal_score="learned"), unseen[0]) if unseen else None
        learned = {"learned": default_tracker("learned", unseen[0], args.spacing_m)} if unseen else {}
        return chosen, {**trackers, **learned}
    sources, skipped = real_sources(), {}
    wanted = [d.strip() for d in args.datasets.split(",") if d.strip()]
    for name in wanted:
        if name not in sources:
            skipped[name] = "no frames (or not a known real dataset): nothing to localise"
        elif not (SHARED_DATA / name).is_dir():
            skipped[name] = f"{SHARED_DATA / name} not found (the shared real data is not beside this checkout)"
    for name, reason in skipped.items():
        print(f"route-eval: skipping {name}: {reason}")
    specs = [sources[name] for name in wanted if name not in skipped]
    if not specs:
        raise DataError("no real dataset with frames to localise: " + "; ".join(f"{k}: {v}" for k, v in
                                                                            skipped.items()))
    sets = load_eval_sets(specs, trained.representation)
    records, poses_of, left_out = {}, {}, []
    total = sum(len(s.trajectories) for s in sets)
    with tqdm(total=total, desc="route-eval", unit="trajectory") as bar:
        for eval_set in sets:
            records[eval_set.name] = {}
            for t in eval_set.trajectories:
                scorers, tracker_settings = scorers_for(t.name)
                if "learned" in scorers and scorers["learned"] is None:
                    left_out.append(f"{eval_set.name}/{t.name}")
                record = localise_trajectory(t.latents, t.poses, scorers, args.spacing_m, args.spacing_deg,
                                             tracker_settings)
                if record is None:
                    print(f"route-eval: {eval_set.name}/{t.name}: every frame is a node, nothing to localise")
                else:
                    records[eval_set.name][t.name] = record
                    poses_of[(eval_set.name, t.name)] = t.poses
                bar.update(1)
    summary = {}
    for d, r in records.items():
        if r:
            by_score = {s: {m: summarise(r, s, m) for m in METHODS} for s in scores}
            summary[d] = {s: by_method for s, by_method in by_score.items() if by_method["global"]}
    summary_position = {d: {s: {m: summarise(records[d], s, m, "truth_position") for m in METHODS}
                            for s in by_score} for d, by_score in summary.items()}
    agreement = {d: float(np.mean(np.concatenate([np.equal(t["truth"], t["truth_position"]) for t in r.values()])))
                 for d, r in records.items() if r}
    lost = {}
    for d, by_score in summary.items():
        lost[d] = {}
        for s in by_score:
            chosen = [t["localised"][s]["tracker"] for t in records[d].values() if s in t["localised"]]
            lost[d][s] = {"lost": float(np.mean(np.concatenate([c["lost"] for c in chosen]))),
                          **dict(zip(("score_p10", "score_median", "score_p90"), np.percentile(
                              np.concatenate([c["score"] for c in chosen]), [10, 50, 90]).tolist()))}
    examples = []  # the trajectory of most nodes in each dataset
    for dataset, r in records.items():
        if r:
            name = max(r, key=lambda n: (all(k in r[n]["localised"] for k in scores), len(r[n]["nodes"]), n))
            examples.append((f"{dataset}/{name}", poses_of[(dataset, name)], r[name]))
    learned_tracker = {**trackers, **({"learned": default_tracker("learned", distances[0][1], args.spacing_m)}
                                      if distances else {})}
    args.out.mkdir(parents=True, exist_ok=True)
    figure = plot_localisation(args.out / "route_localisation.png", examples, scores) if examples else None
    report = {"model": describe(trained), "settings": {"spacing_m": args.spacing_m, "spacing_deg": args.spacing_deg,
                                                       "tracker": {k: asdict(c) for k, c in learned_tracker.items()},
                                                       "data": specs,
                                                       "target_within_one": TARGET},
              "summary": summary, "summary_position": summary_position, "truth_agreement": agreement,
              "tracker_lost": lost, "skipped": skipped, "left_out": left_out,
              "goal_distance": [{"checkpoint": p, "trained_on": sorted(seen)} for p, _, seen in distances],
              "figure": figure.name if figure else None,
              "figure_trajectories": ", ".join(e[0] for e in examples), "command": _command(args),
              "seconds": time.perf_counter() - started, "trajectories": records}
    (args.out / "route_localisation.json").write_text(json.dumps(report, indent=1) + "\n")
    (args.out / "route_localisation.md").write_text(markdown(report))
    print(markdown(report))
    return 0

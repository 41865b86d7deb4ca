"""`nwm real-eval`: judge a world model on real episodes it never saw, in episode-disjoint folds.

    nwm real-eval --folds 4                                   # the embedded default, on its never-seen episodes
    nwm real-eval --folds 4 --fold-checkpoint out/folds/fold{fold}/world_model   # one model per fold

Every real trajectory with frames in the workspace (`data.splits.real_sources`: 4 go_stanford, 13 Go2) goes
into one of K folds, whole episodes only (`data.splits.episode_folds`: largest first into the fold with the fewest
steps so far, so the split is a pure function of the episodes and K). Fold k is judged with the model trained
without it (`--fold-checkpoint`, `{fold}` in the path), or with one checkpoint for every fold (`--checkpoint`,
default the embedded one). Either way an episode that a checkpoint's training record names is dropped from
its test set, so every row is on episodes its model never trained on; a checkpoint trained on real episodes
whose record does not name them cannot be told apart, so its rows say what the record named.

Per fold, and pooled over the folds (all their starts, one episode bootstrap):
- the mirror test at 1 s and 2 s (`counterfactual.mirror_gains`: at starts that turn, does the true action's
  prediction lie nearer the real frame than its mirror's, by latent distance, and by how many dB of PSNR);
- Direct@1s / 2s against copy-last (`run.evaluate_model`): PSNR and latent cosine distance, paired gains;
- CEM toward the real frame 2 s ahead with the node's planner defaults (`plan.evaluate_set`): ATE against
  constant velocity, the paired difference bootstrapped over trajectories.
Each trajectory is warped by its dataset's camera (`--camera data`, `splits.CAMERA_FOV_DEGREES`) or by the
model's configured one (`--camera model`, as every checkpoint before the camera model was trained).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from nwm_core.data.splits import assign_folds, real_sources
from nwm_core.data.trajectory import STEP_SECONDS
from nwm_core.errors import DataError
from nwm_core.evaluate.bootstrap import interval
from nwm_core.evaluate.counterfactual import mirror_gains, model_predictor, summarise_mirror
from nwm_core.evaluate.plan import evaluate_set
from nwm_core.evaluate.protocol import EvalSet, load_eval_sets
from nwm_core.evaluate.run import evaluate_model
from nwm_core.model.precision import CHOICES
from nwm_core.planning import PlanConfig
from nwm_core.trained_model import describe, load_trained_model

HORIZONS = (1.0, 2.0)
MIRROR_KEYS = ("psnr_gain", "latent_gain", "true_wins")


def trained_episodes(training: dict) -> set[str]:
    """The real episodes a checkpoint's training record names (mirrored copies count as their original)."""
    seen = set()
    for summary in (training.get("data") or {}).values():
        names = summary.get("trajectories") if isinstance(summary, dict) else None
        if isinstance(names, list):
            seen |= {str(n).removesuffix("~mirror") for n in names}
    return seen


def subset(eval_set: EvalSet, names: set[str]) -> EvalSet:
    keep = [i for i, t in enumerate(eval_set.trajectories) if t.name in names]
    return replace(eval_set, trajectories=[eval_set.trajectories[i] for i in keep],
                   images=[eval_set.images[i] for i in keep])


@dataclass
class Pool:
    """Per-start values of one row (a fold, or several pooled), kept raw so rows pool before they are bootstrapped."""

    episodes: set[str] = field(default_factory=set)
    mirror: dict[float, dict] = field(default_factory=dict)  # seconds -> mirror_gains lists
    direct: dict[float, dict[str, list]] = field(default_factory=dict)  # seconds -> metric arrays and episodes
    plan: dict[str, list] = field(default_factory=lambda: {"cem": [], "constant_velocity": [], "episodes": []})

    def add(self, other: Pool) -> None:
        self.episodes |= other.episodes
        for h, gains in other.mirror.items():
            mine = self.mirror.setdefault(h, {**{k: [] for k in (*MIRROR_KEYS, "episodes")}, "turning_starts": 0,
                                              "min_turn_degrees": gains["min_turn_degrees"],
                                              "steps": gains["steps"]})
            for k in (*MIRROR_KEYS, "episodes"):
                mine[k] += gains[k]
            mine["turning_starts"] += gains["turning_starts"]
        for h, cell in other.direct.items():
            mine = self.direct.setdefault(h, {k: [] for k in cell})
            for k, values in cell.items():
                mine[k] += values
        for k, values in other.plan.items():
            self.plan[k] += values


def evaluate_fold(trained, sets: list[EvalSet], names: set[str], euler: int, history: int, hide: bool,
                  starts_per_trajectory: int, candidates: int, mirror_limit: int, direct_samples: int,
                  seed: int) -> Pool:
    """Every measure of one fold's test episodes `names`, over each dataset in `sets`."""
    pool, predict = Pool(episodes=set(names)), model_predictor(trained.model, euler, seed, hide)
    config = PlanConfig(candidates=candidates, top_k=min(PlanConfig().top_k, candidates), euler_steps=euler)
    for eval_set in sets:
        part = subset(eval_set, names)
        if not part.trajectories:
            continue
        one = Pool()
        one.mirror = {h: mirror_gains(part, predict, trained.representation, history, h, mirror_limit, seed)
                      for h in HORIZONS}
        run = evaluate_model(trained, [part], list(HORIZONS), direct_samples, euler, history, ("direct",), seed,
                             grid_rows=0, hide_unseen=hide, diagnostics=False)
        for h in HORIZONS:
            cell = run.cells.get((part.name, "direct", h))
            if cell is not None:
                one.direct[h] = {"episodes": list(cell.episodes),
                                 **{f"{method}_{k}": list(cell.metrics[method][k])
                                    for method in ("model", "copy_last") for k in ("psnr", "latent_cos")}}
        planned = evaluate_set(trained, part, config, history, starts_per_trajectory, seed, progress=False)
        one.plan = {"cem": planned.metrics["cem"]["ate"],
                    "constant_velocity": planned.metrics["constant_velocity"]["ate"], "episodes": planned.episodes}
        pool.add(one)
    return pool


def summarise_pool(pool: Pool) -> dict:
    """Means and episode-bootstrap 95% intervals of one row."""
    row = {"episodes": sorted(pool.episodes), "mirror": {}, "direct": {}, "plan": None}
    for h, gains in pool.mirror.items():
        row["mirror"][f"{h:g}s"] = summarise_mirror(gains)
    for h, cell in pool.direct.items():
        episodes, steps = np.array(cell["episodes"]), round(h / STEP_SECONDS)
        values = {k: np.array(v) for k, v in cell.items() if k != "episodes"}

        def spread(v):  # one episode: blocks of the anchors whose futures overlap (anchors are in time order)
            return interval(v, episodes, block=steps)

        row["direct"][f"{h:g}s"] = {
            "n": len(episodes), "episodes": len(set(episodes)), **{k: spread(v) for k, v in values.items()},
            "psnr_gain": spread(values["model_psnr"] - values["copy_last_psnr"]),
            "latent_cos_gain": spread(values["copy_last_latent_cos"] - values["model_latent_cos"])}
    if pool.plan["episodes"]:
        episodes = np.array(pool.plan["episodes"])
        cem, cv = np.array(pool.plan["cem"]), np.array(pool.plan["constant_velocity"])

        def starts(v):  # one episode: its starts (spread evenly over it) resampled one by one
            return interval(v, episodes, block=1)

        row["plan"] = {"starts": len(episodes), "episodes": len(set(episodes)), "cem_ate": starts(cem),
                       "constant_velocity_ate": starts(cv), "constant_velocity_minus_cem_ate": starts(cv - cem)}
    return row


def _f(d: dict | None, digits: int = 3) -> str:
    if not d:
        return "n/a"
    return f"{d['mean']:.{digits}f} [{d['low']:.{digits}f}, {d['high']:.{digits}f}]"


def markdown(report: dict) -> str:
    s = report["settings"]
    lines = [f"# nwm real-eval: {s['folds']} episode-disjoint folds over every real trajectory", "",
             f"{report['model']}; cameras: {s['camera']}; Euler-{s['euler_steps']}, history {s['history']}, "
             f"{'hidden' if s['hide_unseen'] else 'predicted'} unseen columns, seed {s['seed']}. "
             f"Mirror test: starts turning at least {s['min_turn_degrees']['1s']:g} deg in 1 s / "
             f"{s['min_turn_degrees']['2s']:g} deg in 2 s, the true action's prediction against its mirror's "
             "(true wins: nearer the real frame by latent distance; PSNR gain: true - mirror, dB). Direct: the model "
             "against copy-last, PSNR dB (gain: model - copy-last). CEM: the node's planner defaults "
             f"({s['candidates']} candidates, top-{s['top_k']}, 1 update) toward the real frame 2 s ahead, "
             f"{s['starts_per_trajectory']} starts per trajectory; ATE m against constant velocity "
             "(const vel - CEM: positive, CEM better). Mean [95% bootstrap over episodes; with one episode, over "
             "blocks of consecutive starts as long as the horizon (CEM: single starts), which says how stable that "
             "episode's mean is, not how another episode would come out].", "",
             f"Episodes the model trained on (its training record), left out of every row: "
             f"{', '.join(report['trained_on']) or 'none named'}.", "",
             "| row | episodes | mirror@1s true wins (n) | PSNR gain 1s | mirror@2s true wins (n) | PSNR gain 2s | "
             "Direct@1s PSNR model / copy-last | gain | Direct@2s PSNR model / copy-last | gain | "
             "CEM ATE / const vel (starts) | const vel - CEM |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, row in report["rows"].items():
        m1, m2 = row["mirror"].get("1s", {}), row["mirror"].get("2s", {})
        d1, d2, p = row["direct"].get("1s"), row["direct"].get("2s"), row["plan"]

        def direct(d):
            if not d:
                return "n/a | n/a"
            return (f"{d['model_psnr']['mean']:.2f} / {d['copy_last_psnr']['mean']:.2f} | "
                    f"{_f(d['psnr_gain'], 2)}")

        def mirror(m):
            if not m.get("n"):
                return "n/a | n/a"
            return f"{_f(m['true_wins'])} ({m['n']}) | {_f(m['psnr_gain'], 2)}"

        plan = ("n/a | n/a" if not p else
                f"{p['cem_ate']['mean']:.3f} / {p['constant_velocity_ate']['mean']:.3f} ({p['starts']}) | "
                f"{_f(p['constant_velocity_minus_cem_ate'])}")
        lines.append(f"| {name} | {len(row['episodes'])} | {mirror(m1)} | {mirror(m2)} | {direct(d1)} | "
                     f"{direct(d2)} | {plan} |")
    lines += ["", "Folds (test episodes):", ""]
    lines += [f"- fold {k}: {', '.join(f['episodes']) or '(none the model never saw)'}"
              + (f"; also in it, trained on: {', '.join(f['trained_on'])}" if f["trained_on"] else "")
              for k, f in report["folds"].items()]
    lines += ["", f"Command: `{report['command']}` ({report['seconds']:.0f} s)."]
    return "\n".join(lines) + "\n"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--folds", type=int, default=4, help="episode-disjoint folds over every real trajectory")
    parser.add_argument("--checkpoint", help="one world-model checkpoint for every fold (default: the embedded one)")
    parser.add_argument("--fold-checkpoint", metavar="PATTERN",
                        help="one checkpoint per fold, trained without it: a path with {fold} (0 .. folds-1)")
    parser.add_argument("--camera", choices=("data", "model"), default="data",
                        help="data: each dataset's measured camera (splits.CAMERA_FOV_DEGREES); model: the model's "
                             "configured one, as checkpoints before the camera model were trained")
    parser.add_argument("--starts-per-trajectory", type=int, default=4, help="CEM starts per test trajectory")
    parser.add_argument("--candidates", type=int, default=PlanConfig().candidates, help="CEM candidates")
    parser.add_argument("--mirror-limit", type=int, default=100_000, help="mirror-test starts per dataset and fold")
    parser.add_argument("--direct-samples", type=int, default=100_000, help="Direct anchors per dataset and fold")
    parser.add_argument("--euler-steps", type=int, help="default: the checkpoint's serving value")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--dtype", default="float32", choices=CHOICES, help="model precision")
    parser.add_argument("--out", type=Path, default=Path("docs/results/real_eval"), help="output folder")


def run(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    torch.set_num_threads(args.threads)
    if args.checkpoint and args.fold_checkpoint:
        raise DataError("give --checkpoint (one model for every fold) or --fold-checkpoint (one per fold), not both")
    if args.fold_checkpoint and "{fold}" not in args.fold_checkpoint:
        raise DataError(f"--fold-checkpoint {args.fold_checkpoint!r}: needs {{fold}} where the fold's number goes")
    if args.starts_per_trajectory < 1 or args.candidates < 3:
        raise DataError("--starts-per-trajectory must be at least 1 and --candidates at least 3")
    checkpoints = ([args.fold_checkpoint.format(fold=k) for k in range(args.folds)] if args.fold_checkpoint
                   else [args.checkpoint] * args.folds)
    first = load_trained_model(checkpoints[0]).in_dtype(args.dtype)
    sets = load_eval_sets(list(real_sources(cameras=args.camera == "data").values()), first.representation)
    lengths = {t.name: len(t) for s in sets for t in s.trajectories}
    fold_of = assign_folds(lengths, args.folds)
    rows, folds, pooled, trained_on = {}, {}, Pool(), set()
    for k in range(args.folds):
        trained = first if checkpoints[k] == checkpoints[0] else load_trained_model(checkpoints[k]).in_dtype(
            args.dtype)
        if trained.representation_name != first.representation_name:
            raise DataError(f"fold {k}: {checkpoints[k]} uses representation {trained.representation_name!r}, "
                            f"fold 0's {first.representation_name!r}; folds must share the frames' encoding")
        seen = trained_episodes(trained.training)
        trained_on |= seen & set(lengths)
        members = {n for n, f in fold_of.items() if f == k}
        test = members - seen
        folds[str(k)] = {"episodes": sorted(test), "trained_on": sorted(members & seen),
                         "checkpoint": trained.source}
        euler = args.euler_steps or trained.serving["euler_steps"]
        history, hide = trained.serving["history_frames"], trained.serving["hide_unseen"]
        print(f"fold {k}: {len(test)} test episodes ({len(members & seen)} trained on, left out) with "
              f"{describe(trained)}", flush=True)
        pool = evaluate_fold(trained, sets, test, euler, history, hide, args.starts_per_trajectory, args.candidates,
                             args.mirror_limit, args.direct_samples, args.seed)
        rows[f"fold {k}"] = summarise_pool(pool)
        pooled.add(pool)
    rows["pooled"] = summarise_pool(pooled)
    for dataset in sets:  # each dataset alone: the pooled per-start values of its episodes, nothing re-run
        rows[f"pooled {dataset.name}"] = summarise_pool(_filter(pooled, {t.name for t in dataset.trajectories}))
    min_turn = {f"{h:g}s": rows["pooled"]["mirror"].get(f"{h:g}s", {}).get("min_turn_degrees") for h in HORIZONS}
    report = {"model": describe(first) if not args.fold_checkpoint else f"{args.folds} fold checkpoints "
              f"{args.fold_checkpoint}", "trained_on": sorted(trained_on),
              "settings": {"folds": args.folds, "camera": args.camera, "euler_steps": args.euler_steps or
                           first.serving["euler_steps"], "history": first.serving["history_frames"],
                           "hide_unseen": first.serving["hide_unseen"], "seed": args.seed,
                           "candidates": args.candidates, "top_k": min(PlanConfig().top_k, args.candidates),
                           "starts_per_trajectory": args.starts_per_trajectory, "min_turn_degrees": min_turn,
                           "data": list(real_sources(cameras=args.camera == "data").values()),
                           "dtype": args.dtype},
              "folds": folds, "rows": rows, "command": getattr(args, "command_line", None) or _command(args),
              "seconds": time.perf_counter() - started}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "real_eval.json").write_text(json.dumps(report, indent=1) + "\n")
    (args.out / "real_eval.md").write_text(markdown(report))
    print((args.out / "real_eval.md").read_text())
    return 0


def _filter(pool: Pool, names: set[str]) -> Pool:
    """The per-start values of `pool` whose episode is in `names`."""
    part = Pool(episodes=pool.episodes & names)
    for h, gains in pool.mirror.items():
        keep = [i for i, e in enumerate(gains["episodes"]) if e in names]
        part.mirror[h] = {**{k: [gains[k][i] for i in keep] for k in (*MIRROR_KEYS, "episodes")},
                          "turning_starts": None, "min_turn_degrees": gains["min_turn_degrees"],
                          "steps": gains["steps"]}
    for h, cell in pool.direct.items():
        keep = [i for i, e in enumerate(cell["episodes"]) if e in names]
        part.direct[h] = {k: [v[i] for i in keep] for k, v in cell.items()}
    keep = [i for i, e in enumerate(pool.plan["episodes"]) if e in names]
    part.plan = {k: [v[i] for i in keep] for k, v in pool.plan.items()}
    return part


def _command(args: argparse.Namespace) -> str:
    """The command line that reproduces this run."""
    parts = ["nwm real-eval", f"--folds {args.folds}"]
    for flag in ("checkpoint", "fold_checkpoint", "euler_steps"):
        if getattr(args, flag):
            parts.append(f"--{flag.replace('_', '-')} {getattr(args, flag)}")
    defaults = {"camera": "data", "starts_per_trajectory": 4, "candidates": PlanConfig().candidates,
                "mirror_limit": 100_000, "direct_samples": 100_000, "seed": 0, "threads": 1, "dtype": "float32"}
    parts += [f"--{k.replace('_', '-')} {getattr(args, k)}" for k, v in defaults.items() if getattr(args, k) != v]
    return " ".join(parts + [f"--out {args.out}"])

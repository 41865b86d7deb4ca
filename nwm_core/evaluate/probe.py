"""`nwm probe`: the frozen linear SE(2) motion probe — does the representation encode motion at all?

    nwm probe                                   # ae on probe-seed synthetic worlds + all go_stanford + all Go2
    nwm probe --representation pixel --data synth:8@930000@32 --json probe.json --markdown probe.md

For each frame pair (t, t + gap) of a trajectory, a ridge regression maps the pair's frozen
latents (z_t, z_t+gap and their difference, flattened) to the relative pose (dx, dy, dtheta).
If a linear read-out cannot recover the motion, a world model conditioned on actions has
nothing to match them against. Folds are whole trajectories (episodes): neighbouring pairs
are near-duplicates, so a pair-level split would score memorisation. The ridge strength is
chosen per target by inner cross-validation on the training folds only, and R² is computed on
the pooled out-of-fold predictions. Latents are already per-channel standardised by the
representation, so features are only centred. The ridge is solved in its dual (kernel) form:
there are far fewer pairs (~10^3) than features (3 x C x 16 x 16).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from nwm_core.data.samples import EncodedTrajectory
from nwm_core.data.splits import episode_folds, probe_sources
from nwm_core.data.trajectory import STEP_SECONDS, relative_pose
from nwm_core.errors import DataError, NwmError
from nwm_core.representation import load_representation
from nwm_core.data.sources import DataSource, load_encoded

TARGETS = ("dx", "dy", "dtheta")
LAMBDAS = 10.0 ** np.arange(-4, 6.01, 0.5)  # ridge strengths relative to the mean kernel diagonal; the top ones
# shrink every direction to nothing, so "no linear signal" (the training mean) is always a choice
MIN_EPISODES = 3  # two outer folds, and two inner folds inside the training one


def pair_features(latents: torch.Tensor, gap: int) -> np.ndarray:
    """(T - gap, 3 D) features of the pairs (t, t + gap) of one trajectory's latents (T, C, G, G)."""
    flat = latents.reshape(len(latents), -1).double().numpy()  # (T, D)
    first, second = flat[:-gap], flat[gap:]
    return np.concatenate([first, second, second - first], axis=1)


def _centred(gram: np.ndarray, train: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kernels of the features centred on the training mean: (train x train, rows x train), from the raw Gram."""
    train_block, cross = gram[np.ix_(train, train)], gram[np.ix_(rows, train)]
    column, total = train_block.mean(axis=0), train_block.mean()
    return (train_block - column[:, None] - column[None, :] + total,
            cross - cross.mean(axis=1, keepdims=True) - column[None, :] + total)


def _ridge_predictions(gram: np.ndarray, targets: np.ndarray, train: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(L, rows, K) predictions for `rows` of a ridge fitted on `train`, one per strength in LAMBDAS."""
    kernel, cross = _centred(gram, train, rows)
    values, vectors = np.linalg.eigh(kernel)  # K = V diag(values) V^T: (K + l I)^-1 = V diag(1 / (values + l)) V^T
    values = np.clip(values, 0.0, None)
    mean = targets[train].mean(axis=0)
    projected = vectors.T @ (targets[train] - mean)  # (n, K)
    strengths = LAMBDAS * max(np.trace(kernel) / len(train), 1e-12)
    coefficients = projected[None] / (values[None, :, None] + strengths[:, None, None])  # (L, n, K)
    return np.einsum("rn,lnd->lrd", cross @ vectors, coefficients) + mean


def ridge_probe(features: np.ndarray, targets: np.ndarray, episodes: np.ndarray, folds: int = 5,
                inner_folds: int = 4) -> dict:
    """Episode-disjoint cross-validated ridge from features (N, D) to targets (N, K): R² per target.

    Returns {"r2": (K,), "floor": (K,) R² of predicting each training fold's mean (no signal; below 0 when
    episodes differ on average), "lambda": (folds, K) relative strength chosen in each outer fold,
    "predictions": (N, K) out-of-fold, "folds": (N,) outer fold of each pair}.
    """
    if folds < 2 or inner_folds < 2:
        raise NwmError(f"motion probe: need at least 2 folds and 2 inner folds, got {folds} and {inner_folds}")
    episodes = np.asarray(episodes)
    count = len(np.unique(episodes))
    if count < MIN_EPISODES:
        raise DataError(f"motion probe: {count} episode(s) with pairs; need at least {MIN_EPISODES} for nested folds")
    gram = features @ features.T  # (N, N)
    outer = episode_folds(episodes, min(folds, count))
    predictions, means, chosen = np.zeros_like(targets, dtype=np.float64), np.zeros_like(targets, dtype=np.float64), []
    for fold in range(outer.max() + 1):
        train, test = np.flatnonzero(outer != fold), np.flatnonzero(outer == fold)
        inner = episode_folds(episodes[train], min(inner_folds, len(np.unique(episodes[train]))))
        errors = np.zeros((len(LAMBDAS), targets.shape[1]))  # (L, K) validation squared error
        for inner_fold in range(inner.max() + 1):
            fit, held = train[inner != inner_fold], train[inner == inner_fold]
            errors += ((_ridge_predictions(gram, targets, fit, held) - targets[held]) ** 2).sum(axis=1)
        best = errors.argmin(axis=0)  # (K,)
        fitted = _ridge_predictions(gram, targets, train, test)  # (L, test, K)
        predictions[test] = fitted[best, :, np.arange(targets.shape[1])].T
        means[test] = targets[train].mean(axis=0)
        chosen.append(LAMBDAS[best])
    spread = ((targets - targets.mean(axis=0)) ** 2).sum(axis=0)  # (K,)
    spread[spread == 0] = np.nan  # a constant target has no R²
    r2, floor = (1 - ((targets - p) ** 2).sum(axis=0) / spread for p in (predictions, means))
    return {"r2": r2, "floor": floor, "lambda": np.array(chosen), "predictions": predictions, "folds": outer}


def motion_probe(encoded_trajectories: dict[str, list[EncodedTrajectory]], gap_steps: tuple[int, ...] = (1, 4),
                 folds: int = 5, inner_folds: int = 4) -> dict:
    """R² of (dx, dy, dtheta) per dataset and gap, with the pairs and episodes behind each number.

    A dataset with too few episodes for nested folds at a gap is reported with `skipped` and its reason.
    """
    if not gap_steps or min(gap_steps) < 1:
        raise NwmError(f"motion probe: gaps must be at least one step, got {list(gap_steps)}")
    report = {}
    for name, trajectories in encoded_trajectories.items():
        report[name] = {}
        for gap in gap_steps:
            kept = [t for t in trajectories if len(t) > gap]
            entry = {"gap_steps": gap, "gap_seconds": gap * STEP_SECONDS, "episodes": len(kept),
                     "pairs": sum(len(t) - gap for t in kept)}
            if len(kept) < MIN_EPISODES:
                report[name][str(gap)] = {**entry, "skipped": f"{len(kept)} trajectories longer than {gap} steps; "
                                                               f"need {MIN_EPISODES}"}
                continue
            features = np.concatenate([pair_features(t.latents, gap) for t in kept])  # (N, 3 D)
            targets = np.concatenate([relative_pose(t.poses[:-gap], t.poses[gap:]) for t in kept])  # (N, 3)
            episodes = np.concatenate([np.full(len(t) - gap, k) for k, t in enumerate(kept)])  # (N,)
            result = ridge_probe(features, targets, episodes, folds, inner_folds)
            report[name][str(gap)] = {
                **entry, "folds": int(result["folds"].max() + 1),
                "r2": dict(zip(TARGETS, map(float, result["r2"]))), "r2_mean": float(np.mean(result["r2"])),
                "floor": dict(zip(TARGETS, map(float, result["floor"]))), "floor_mean": float(np.mean(result["floor"])),
                "target_std": dict(zip(TARGETS, map(float, targets.std(axis=0)))),
                "lambda_median": dict(zip(TARGETS, map(float, np.median(result["lambda"], axis=0)))),
            }
    return report


def markdown(report: dict, title: str) -> str:
    lines = [f"# Frozen linear SE(2) motion probe: {title}", "",
             "Ridge from the frozen latents of frames (t, t+gap) to their relative pose; episode-disjoint folds, "
             "ridge strength by inner CV on the training folds; R² of the pooled out-of-fold predictions. "
             "Floor: the R² of predicting each training fold's mean motion (no signal; below 0 where episodes "
             "differ on average).",
             "", "| dataset | gap | episodes | pairs | R² dx | R² dy | R² dθ | R² mean | floor mean |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, gaps in report["datasets"].items():
        for entry in gaps.values():
            gap = f"{entry['gap_steps']} ({entry['gap_seconds']:g} s)"
            if "skipped" in entry:
                lines.append(f"| {name} | {gap} | {entry['episodes']} | {entry['pairs']} | skipped: {entry['skipped']} "
                             "| | | | |")
                continue
            cells = " | ".join(f"{entry['r2'][t]:.3f}" for t in TARGETS)
            lines.append(f"| {name} | {gap} | {entry['episodes']} | {entry['pairs']} | {cells} "
                         f"| {entry['r2_mean']:.3f} | {entry['floor_mean']:.3f} |")
    return "\n".join(lines) + "\n"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--representation", default="ae", help="pixel, ae, an ae checkpoint or a pretrained folder")
    parser.add_argument("--data", action="append", metavar="SPEC",
                        help=f"data source spec as for `nwm train`, repeatable (default: {' '.join(probe_sources())})")
    parser.add_argument("--gaps", type=int, nargs="+", default=[1, 4], help="pair gaps in 0.25 s steps")
    parser.add_argument("--folds", type=int, default=5, help="outer episode folds")
    parser.add_argument("--inner-folds", type=int, default=4, help="episode folds choosing the ridge strength")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (encoding)")
    parser.add_argument("--json", type=Path, help="write the report as JSON here")
    parser.add_argument("--markdown", type=Path, help="write the table as markdown here")


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    specs = list(args.data or probe_sources())
    representation = load_representation(args.representation)
    encoded = load_encoded([DataSource.parse(s) for s in specs], representation)
    report = {"representation": str(args.representation), "data": specs, "gap_steps": list(args.gaps),
              "folds": args.folds, "inner_folds": args.inner_folds, "lambdas_relative": LAMBDAS.tolist(),
              "datasets": motion_probe(encoded, tuple(args.gaps), args.folds, args.inner_folds)}
    text = markdown(report, f"representation `{args.representation}`")
    for path, content in ((args.json, json.dumps(report, indent=1) + "\n"), (args.markdown, text)):
        if path:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(content)
    print(text)
    return 0

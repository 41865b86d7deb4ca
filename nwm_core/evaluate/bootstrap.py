"""Episode-paired bootstrap: resample whole episodes (trajectories), not samples.

Samples from one trajectory are correlated (overlapping histories), so resampling them
independently would make intervals too narrow. Paired: a difference between two methods is
resampled as per-sample differences on the same samples and the same episode draws.

One episode cannot be resampled against itself; its interval is then the moving-block
bootstrap over its samples in time order (Kunsch 1989), with blocks as long as the samples
that share frames, so the dependence inside a block is kept and the blocks are near-independent.
It says how stable the episode's mean is, not how another episode would come out.
"""

from __future__ import annotations

import numpy as np


def bootstrap_mean(values: np.ndarray, episodes: np.ndarray, draws: int = 2000, seed: int = 0,
                   level: float = 0.95) -> tuple[float, float, float]:
    """(mean, low, high): the sample mean and the percentile interval of episode-resampled means."""
    values, episodes = np.asarray(values, dtype=np.float64), np.asarray(episodes)
    names, inverse = np.unique(episodes, return_inverse=True)
    sums = np.bincount(inverse, weights=values, minlength=len(names))
    counts = np.bincount(inverse, minlength=len(names)).astype(np.float64)
    picks = np.random.default_rng(seed).integers(len(names), size=(draws, len(names)))
    means = sums[picks].sum(axis=1) / counts[picks].sum(axis=1)
    tail = (1 - level) / 2 * 100
    low, high = np.percentile(means, [tail, 100 - tail])
    return float(values.mean()), float(low), float(high)


def block_bootstrap_mean(values: np.ndarray, block: int, draws: int = 2000, seed: int = 0,
                         level: float = 0.95) -> tuple[float, float, float]:
    """(mean, low, high) for samples of one episode in time order: resampled as runs of `block` consecutive ones."""
    values = np.asarray(values, dtype=np.float64)
    n = len(values)
    if not 1 <= block <= n:
        raise ValueError(f"block must be in [1, {n}] for {n} samples, got {block}")
    runs = np.lib.stride_tricks.sliding_window_view(values, block).mean(axis=1)  # (n - block + 1,) run means
    picks = np.random.default_rng(seed).integers(len(runs), size=(draws, -(-n // block)))
    means = runs[picks].mean(axis=1)
    tail = (1 - level) / 2 * 100
    low, high = np.percentile(means, [tail, 100 - tail])
    return float(values.mean()), float(low), float(high)


def interval(values: np.ndarray, episodes: np.ndarray, seed: int = 0, block: int | None = None) -> dict:
    """{"mean", "low", "high"}: `bootstrap_mean` as the reports store it; with one episode and a `block`
    (samples in time order), `block_bootstrap_mean` instead, and "method" says so."""
    if block is not None and len(np.unique(episodes)) == 1 and len(values) >= 2 * block:
        mean, low, high = block_bootstrap_mean(values, block, seed=seed)
        return {"mean": mean, "low": low, "high": high, "method": f"blocks of {block} starts, one episode"}
    mean, low, high = bootstrap_mean(values, episodes, seed=seed)
    return {"mean": mean, "low": low, "high": high}

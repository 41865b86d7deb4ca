"""Episode-paired bootstrap: resample whole episodes (trajectories), not samples.

Samples from one trajectory are correlated (overlapping histories), so resampling them
independently would make intervals too narrow. Paired: a difference between two methods is
resampled as per-sample differences on the same samples and the same episode draws.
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


def interval(values: np.ndarray, episodes: np.ndarray, seed: int = 0) -> dict:
    """{"mean", "low", "high"}: `bootstrap_mean` as the reports store it."""
    mean, low, high = bootstrap_mean(values, episodes, seed=seed)
    return {"mean": mean, "low": low, "high": high}

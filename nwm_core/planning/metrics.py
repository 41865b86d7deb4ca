"""Trajectory metrics exactly as NWM's planning evaluation computes them.

NWM hands evo the T predicted positions in the start frame (the start pose excluded) with one
fixed orientation for every pose, then takes APE (translation, no alignment, no scale
correction) and RPE (translation, delta 1 frame), both as RMSE. With a fixed orientation evo's
relative translation is just the position step in the start frame, so both reduce to the
vectorised formulas below; `tests/planning/test_metrics.py` checks them against evo.
"""

from __future__ import annotations

import numpy as np


def _positions(poses: np.ndarray) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim < 2 or poses.shape[-1] not in (2, 3):
        raise ValueError(f"poses must be (..., T, 3) or (..., T, 2), got {poses.shape}")
    return poses[..., :2]


def ate(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Absolute trajectory error (...,): RMSE over T points of the position error, metres."""
    error = _positions(predicted) - _positions(truth)  # (..., T, 2)
    return np.sqrt(np.mean(np.sum(error**2, axis=-1), axis=-1))


def rpe(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Relative pose error (...,): RMSE over the T - 1 one-step position deltas, metres."""
    error = np.diff(_positions(predicted), axis=-2) - np.diff(_positions(truth), axis=-2)  # (..., T-1, 2)
    return np.sqrt(np.mean(np.sum(error**2, axis=-1), axis=-1))


def rank_correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rho of two (N,) samples without ties (continuous scores and errors)."""
    return float(np.corrcoef(np.argsort(np.argsort(a)), np.argsort(np.argsort(b)))[0, 1])


def candidate_ranking(scores: np.ndarray, metres: np.ndarray) -> dict[str, float]:
    """How a score (N,), lower better, ranks one pose's candidates against their true metres to go (N,): Spearman's
    rho, and the regret, how many metres farther the score's pick is than the nearest candidate."""
    return {"spearman": rank_correlation(scores, metres), "regret_m": float(metres[np.argmin(scores)] - metres.min())}

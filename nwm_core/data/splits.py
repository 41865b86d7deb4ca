"""Where the workspace's datasets live and which parts are held out: the one home for splits.

Real data lives beside the checkout in `../shared/data` (see its README); a plain clone lacks
it, so every real source given here is optional (`gnm?`) and is skipped with a message there.
Synthetic worlds are split by seed: each use has its own range, so no world is both trained on
and used to choose a setting or to measure one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from nwm_core.errors import DataError, NwmError
from nwm_core.data.gnm import GNM_RATE_HZ, rate_suffix

SHARED_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"
GO_STANFORD = SHARED_DATA / "go_stanford"
GO2 = SHARED_DATA / "go2"
GO2_RATE_HZ = 10.0  # no timestamps: the recorder slept 0.1 s per frame

# Cameras: the horizontal field of view across each dataset's full frame width, in degrees. Neither dataset states
# it, so both are measured from their own turns (`data.camera.estimate_fov`, docs/cameras.md), by
#     nwm data camera-fov ../shared/data/go_stanford  -> 123.9 across 160 px; its central 120-px square 109.2
#                                                        (pair quartiles 88.5-121.6, median's 95% interval 106.0-114.2)
#     nwm data camera-fov ../shared/data/go2          -> 101.5 across 96 px, its own square
#                                                        (pair quartiles 72.3-115.3, median's 95% interval 99.4-106.3)
# go_stanford's is a fisheye: the pinhole equivalent that its turns move columns by near the centre.
GO_STANFORD_FOV_DEGREES = 123.9
GO2_FOV_DEGREES = 101.5
CAMERA_FOV_DEGREES = {"go_stanford": GO_STANFORD_FOV_DEGREES, "go2": GO2_FOV_DEGREES}

GO_STANFORD_TRAIN = ("no1vc_10_1", "no1vc_7_0")
GO_STANFORD_HELD_OUT = ("no1vc_9_1", "no1vc_10_0")
# One early, one middle and one late run of the session, all turning (yaw ranges 1.6-2.4 rad).
GO2_HELD_OUT = ("go2_20250717_174636", "go2_20250717_175423", "go2_20250717_180130")
GO2_TRAIN = ("go2_20250717_175049", "go2_20250717_175151", "go2_20250717_175257", "go2_20250717_175701",
             "go2_20250717_175819", "go2_20250717_175934", "go2_20250717_180032", "go2_20250717_180335",
             "go2_20250717_180502", "go2_20250717_180609")

# First seeds of the synthetic worlds of each use; a range is [first, first + count).
TRAIN_SEED = 0  # training (the default recipe renders 200 worlds)
SERVING_SEED = 900_000  # choosing the serving Euler steps and history length
EVAL_SEED = 910_000  # `nwm eval`
COUNTERFACTUAL_SEED = 920_000  # counterfactual evaluation and `nwm plan-eval`
PROBE_SEED = 930_000  # `nwm probe`, the frozen linear motion probe
NAV_SEED = 940_000  # `nwm nav-eval`: closed-loop navigation episodes, one world and task per seed
NAV_TUNING_SEED = 950_000  # `nwm nav-eval --split tuning`: choosing the closed-loop planner's settings
PLAN_TUNING_SEED = 960_000  # `nwm plan-eval --split tuning`: choosing the open-loop planner's settings
CONFIRM_SEED = 970_000  # confirming, on worlds no choice has seen, a setting found on the tuning worlds
ADOPTION_SEED = 980_000  # `nwm action-eval --split adoption`: a candidate default's paired test, read once each
ADOPTION_ROUND_WORLDS, ADOPTION_ROUNDS = 1_000, 20  # each candidate its own round of worlds (`adoption_seed`)
DISTANCE_VAL_SEED = 1_010_000  # `nwm train-distance`'s validation worlds (its training worlds are TRAIN_SEED's)


def adoption_seed(round_: int) -> int:
    """First seed of adoption round `round_`: worlds no earlier candidate was judged on (round 0 decided stage 2)."""
    if not 0 <= round_ < ADOPTION_ROUNDS:
        raise NwmError(f"adoption round {round_} is outside 0-{ADOPTION_ROUNDS - 1}, the rounds kept for adoption")
    return ADOPTION_SEED + round_ * ADOPTION_ROUND_WORLDS


def episode_folds(episodes: np.ndarray, folds: int) -> np.ndarray:
    """(N,) fold of each pair: whole episodes, largest first into the fold with the fewest pairs so far."""
    names, sizes = np.unique(episodes, return_counts=True)
    filled, fold_of = np.zeros(folds, dtype=np.int64), {}
    for k in np.argsort(-sizes, kind="stable"):
        fold_of[names[k]] = int(np.argmin(filled))
        filled[fold_of[names[k]]] += sizes[k]
    return np.array([fold_of[e] for e in episodes], dtype=np.int64)


def assign_folds(lengths: dict[str, int], folds: int) -> dict[str, int]:
    """{episode: fold}: whole episodes, balanced by steps (`episode_folds`), every fold non-empty."""
    if not 2 <= folds <= len(lengths):
        raise DataError(f"--folds {folds}: need between 2 and the {len(lengths)} episodes")
    names = np.repeat(np.array(sorted(lengths)), [lengths[n] for n in sorted(lengths)])
    fold_of = episode_folds(names, folds)
    return {str(name): int(fold_of[np.flatnonzero(names == name)[0]]) for name in sorted(lengths)}


def synth_source(count: int, first_seed: int, steps: int) -> str:
    """Spec of `count` synthetic worlds of `steps` steps from `first_seed`."""
    return f"synth:{count}@{first_seed}@{steps}"


def gnm_source(folder: Path, names: Sequence[str] = (), rate_hz: float = GNM_RATE_HZ, optional: bool = True,
               fov_degrees: float | None = None) -> str:
    """Spec of a GNM dataset folder (all trajectories, or `names`) recorded at `rate_hz`, by a camera of
    `fov_degrees` across its frames (None: unstated, warped by the model's configured camera)."""
    select = ":" + ",".join(names) if names else ""
    camera = "" if fov_degrees is None else f",fov={fov_degrees!r}"
    return f"gnm{'?' if optional else ''}{rate_suffix(rate_hz)}{camera}:{folder}{select}"


def real_sources(cameras: bool = True) -> dict[str, str]:
    """{dataset: spec} of every real trajectory with frames (go_stanford and Go2), with their cameras: the
    episode-disjoint folds of `nwm real-eval` split these."""
    def fov(name):
        return CAMERA_FOV_DEGREES[name] if cameras else None
    return {"go_stanford": gnm_source(GO_STANFORD, fov_degrees=fov("go_stanford")),
            "go2": gnm_source(GO2, rate_hz=GO2_RATE_HZ, fov_degrees=fov("go2"))}


def train_sources() -> tuple[str, ...]:
    """Training data: synthetic worlds from TRAIN_SEED and the training splits of go_stanford and Go2."""
    return (synth_source(200, TRAIN_SEED, 64), gnm_source(GO_STANFORD, GO_STANFORD_TRAIN),
            gnm_source(GO2, GO2_TRAIN, GO2_RATE_HZ))


def eval_sources() -> tuple[str, ...]:
    """`nwm eval`'s held-out data: unseen synthetic worlds and the held-out go_stanford and Go2 runs."""
    return (synth_source(32, EVAL_SEED, 100), gnm_source(GO_STANFORD, GO_STANFORD_HELD_OUT),
            gnm_source(GO2, GO2_HELD_OUT, GO2_RATE_HZ))


def probe_sources() -> tuple[str, ...]:
    """The motion probe's data: its own synthetic worlds and every real run (the probe trains nothing shared)."""
    return (synth_source(24, PROBE_SEED, 64), gnm_source(GO_STANFORD), gnm_source(GO2, rate_hz=GO2_RATE_HZ))

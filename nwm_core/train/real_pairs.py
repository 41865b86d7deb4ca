"""Real view/goal pairs for the learned goal distance: the frames of driven trajectories, with odometry targets.

Synthetic pairs (`train.distance`) know their world's free space; a real trajectory knows only where it drove and
what its camera saw there. A distance trained on rendered worlds alone localises real frames worse than the pooled
cosine (docs/results/route_localisation: 0.72 of go_stanford's views within one node, cosine 0.80), so
`nwm train-distance --real` mixes in every ordered pair of frames of each real trajectory within MAX_PATH_M.

The target is `sim.goal_field.with_turns` with the straight line for the path: the runs of shared/data are
indoor, and frames a few metres apart on one run see the same room or corridor, so the line is a fair stand-in
for the free path, and the turn terms are the synthetic target's (a goal behind costs the turn to face it).
Trajectories are named as their records are (`EncodedTrajectory.name`), so a checkpoint lists what it trained on
and `nwm route-eval` leaves those out.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import torch

from nwm_core.data.samples import EncodedTrajectory, encode_trajectory
from nwm_core.data.sources import DataSource, load_trajectories
from nwm_core.data.splits import GO2_TRAIN, GO_STANFORD_TRAIN, SHARED_DATA, assign_folds, real_sources
from nwm_core.data.trajectory import wrap_angle
from nwm_core.errors import DataError
from nwm_core.sim.goal_field import with_turns


def odometry_metres_to_go(views: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """(M,) metres to go from each view pose (M, 3) to its goal pose (M, 3): the straight line plus the turns."""
    offset = goals[:, :2] - views[:, :2]
    path = np.linalg.norm(offset, axis=1)
    bearing = np.arctan2(offset[:, 1], offset[:, 0])
    heading = np.where(path > 0, np.abs(wrap_angle(bearing - views[:, 2])), 0.0)
    return with_turns(path, heading, np.abs(wrap_angle(goals[:, 2] - views[:, 2])))


@dataclass
class RealPairs:
    """Pairs indexing one stack of frame latents (each frame stored once, however many pairs it is in)."""

    frames: torch.Tensor  # (F, C, 16, 16) half precision
    view: torch.Tensor  # (M,) index into frames
    goal: torch.Tensor  # (M,) index into frames, of the same trajectory
    metres: torch.Tensor  # (M,) float32
    trajectories: list[str]

    def __len__(self) -> int:
        return len(self.metres)

    @cached_property
    def _view_spans(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Per frame its first pair and its pair count, and the frames with more than one pair (drawn by `groups`
        every step, so counted once)."""
        per_view = torch.bincount(self.view, minlength=len(self.frames))
        return torch.cumsum(per_view, 0) - per_view, per_view, torch.nonzero(per_view > 1).squeeze(1)

    def groups(self, count: int, size: int, generator: torch.Generator) -> torch.Tensor:
        """(count, size) pair indices: per row one view frame and `size` of its pairs (goals of its own run, drawn
        with replacement), the nodes a localiser ranks for that view. A frame's pairs are contiguous (built
        view by view)."""
        first, per_view, frames = self._view_spans
        frame = frames[torch.randint(len(frames), (count,), generator=generator)]
        offset = (torch.rand(count, size, generator=generator) * per_view[frame, None]).long()
        return first[frame, None] + offset


def real_pairs(trajectories: list[EncodedTrajectory], max_m: float) -> RealPairs:
    """Every ordered pair (view, goal) of frames of one trajectory whose goal lies within `max_m` metres to go,
    the frame with itself included (0 m)."""
    frames, views, goals, metres, offset = [], [], [], [], 0
    for t in trajectories:
        i, j = (a.ravel() for a in np.meshgrid(np.arange(len(t)), np.arange(len(t)), indexing="ij"))
        m = odometry_metres_to_go(t.poses[i], t.poses[j])
        keep = m <= max_m
        frames.append(t.latents.half())
        views.append(torch.from_numpy(i[keep] + offset))
        goals.append(torch.from_numpy(j[keep] + offset))
        metres.append(torch.from_numpy(m[keep]).float())
        offset += len(t)
    if not frames:
        return RealPairs(torch.empty(0), torch.empty(0, dtype=torch.long), torch.empty(0, dtype=torch.long),
                         torch.empty(0), [])
    return RealPairs(torch.cat(frames), torch.cat(views), torch.cat(goals), torch.cat(metres),
                     [t.name for t in trajectories])


REAL_SETS = ("train", "all")  # `--real`: the world model's training runs (`data.splits`), or every real run


def real_trajectories(which: str, representation, folds: int = 4, hold_out: int | None = None
                      ) -> list[EncodedTrajectory]:
    """The encoded real trajectories of `which` ("train": go_stanford's and Go2's training runs, those the world
    model and the representation learnt from; "all": every run with frames, less fold `hold_out` of `folds` when
    given, the folds being `nwm real-eval`'s, so fold k is the same runs wherever it is named)."""
    if which not in REAL_SETS:
        raise DataError(f"--real {which!r}: choose from {', '.join(REAL_SETS)}")
    if hold_out is not None and (which != "all" or not 0 <= hold_out < folds):
        raise DataError(f"--hold-out-fold {hold_out}: needs --real all and a fold in 0-{folds - 1}")
    datasets = load_trajectories([DataSource.parse(s) for s in real_sources().values()])
    encoded = [encode_trajectory(t, representation) for ts in datasets.values() for t in ts if t.frames is not None]
    if not encoded:
        raise DataError(f"--real {which}: no real trajectory with frames under {SHARED_DATA} (the shared real data "
                        "is not beside this checkout)")
    if which == "train":
        chosen = [t for t in encoded if t.name in set(GO_STANFORD_TRAIN) | set(GO2_TRAIN)]
    elif hold_out is None:
        chosen = encoded
    else:
        fold_of = assign_folds({t.name: len(t) for t in encoded}, folds)
        chosen = [t for t in encoded if fold_of[t.name] != hold_out]
    if not chosen:
        raise DataError(f"--real {which}: none of the {len(encoded)} real trajectories under {SHARED_DATA} is "
                        f"{'a training run' if which == 'train' else 'outside the held-out fold'}")
    return chosen

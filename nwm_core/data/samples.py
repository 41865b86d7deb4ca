"""Training samples on pre-encoded latents: H history frames, then future targets at sampled horizons.

Frames are encoded once per trajectory (`encode_trajectory`) and samples index into those
latents, so training never runs the encoder per sample. A sample is a pure function of
(seed, index): the same seed gives the same horizons in any worker and any epoch order.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from nwm_core.data.camera import square_crop_fov
from nwm_core.data.synth.counterfactual import CounterfactualRun, horizon_weights
from nwm_core.data.trajectory import MIRROR, Trajectory, keep_long_enough, relative_pose
from nwm_core.errors import DataError
from nwm_core.representation.base import Representation


@dataclass(frozen=True)
class SampleSpec:
    """History length, targets per observation and the largest horizon (steps of 0.25 s)."""

    history: int = 4
    targets: int = 4
    max_horizon: int = 16
    focus_horizon: int = 0  # > 0: horizons up to this many steps are drawn 4x as often (`horizon_weights`)

    def __post_init__(self) -> None:
        if self.history < 1 or self.targets < 1 or self.max_horizon < self.targets:
            raise DataError(f"invalid sample spec {self}: need history >= 1 and max_horizon >= targets >= 1")
        if not 0 <= self.focus_horizon <= self.max_horizon:
            raise DataError(f"invalid sample spec {self}: need 0 <= focus_horizon <= max_horizon")

    @property
    def horizon_weights(self) -> np.ndarray:
        return horizon_weights(self.max_horizon, self.focus_horizon)

    @property
    def min_steps(self) -> int:
        """Shortest usable trajectory: a full history plus the largest horizon."""
        return self.history + self.max_horizon


@dataclass(frozen=True)
class EncodedTrajectory:
    """A trajectory's latents (T, C, 16, 16) with its poses (T, 3), and the field of view across what the latents
    see (the camera's after the representation's centre crop; None: unknown, the model's configured one)."""

    source: str
    latents: torch.Tensor
    poses: np.ndarray
    fov_degrees: float | None = None

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def name(self) -> str:
        return self.source.rstrip("/").rsplit("/", 1)[-1]


def encode_trajectory(trajectory: Trajectory, representation: Representation,
                      batch_size: int = 64) -> EncodedTrajectory:
    """Encode every frame once, in batches, keeping the poses alongside."""
    if trajectory.frames is None:
        raise DataError(f"{trajectory.source}: has no frames to encode")
    fov = None
    if trajectory.fov_degrees is not None:
        height, width = trajectory.frames.shape[1:3]
        fov = square_crop_fov(trajectory.fov_degrees, width, height)
    return EncodedTrajectory(trajectory.source, _encode_frames(trajectory.frames, representation, batch_size),
                             trajectory.poses, fov)


def with_default_fov(trajectory: EncodedTrajectory, fov_degrees: float) -> EncodedTrajectory:
    """The trajectory with `fov_degrees` where its camera is unknown: the field of view a model warps it by."""
    return trajectory if trajectory.fov_degrees is not None else replace(trajectory, fov_degrees=fov_degrees)


def mirror_trajectory(trajectory: Trajectory) -> Trajectory:
    """The trajectory of the left-right mirrored world: every frame flipped, y and yaw negated.

    Relative poses of the mirrored poses are the mirrored actions (dx, -dy, -dtheta), so every
    sample drawn from it is the exact mirror image of one drawn from the original.
    """
    frames = None if trajectory.frames is None else trajectory.frames[:, :, ::-1].copy()
    return Trajectory(trajectory.source + "~mirror", trajectory.poses * MIRROR, trajectory.timestamps, frames,
                      trajectory.fov_degrees)


@dataclass(frozen=True)
class EncodedCounterfactual:
    """A `CounterfactualRun` encoded: path latents (T, C, 16, 16) and target latents (M, C, 16, 16)."""

    name: str
    latents: torch.Tensor
    anchors: np.ndarray
    actions: np.ndarray
    horizons: np.ndarray
    targets: torch.Tensor


def _encode_frames(frames: np.ndarray, representation: Representation, batch_size: int = 64) -> torch.Tensor:
    return torch.cat([representation.encode(frames[i : i + batch_size]) for i in range(0, len(frames), batch_size)])


def encode_counterfactual(run: CounterfactualRun, representation: Representation) -> EncodedCounterfactual:
    return EncodedCounterfactual(run.name, _encode_frames(run.frames, representation), run.anchors, run.actions,
                                 run.horizons, _encode_frames(run.targets, representation))


class CounterfactualSamples(Dataset):
    """One item per counterfactual target, in `TrajectorySamples`' item layout with K = 1; `fov_degrees` is the
    field of view across the rendered latents (the renderer's camera after the centre crop)."""

    def __init__(self, runs: Sequence[EncodedCounterfactual], history: int, fov_degrees: float | None = None):
        self.runs, self.history, self.fov_degrees = list(runs), history, fov_degrees
        self.index = [(k, j) for k, run in enumerate(self.runs) for j in range(len(run.anchors))
                      if run.anchors[j] >= history - 1]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, item: int) -> dict[str, torch.Tensor]:
        k, j = self.index[item]
        run, now = self.runs[k], int(self.runs[k].anchors[j])
        item = {
            "history": run.latents[now - self.history + 1 : now + 1],
            "targets": run.targets[j : j + 1],
            "actions": torch.from_numpy(run.actions[j : j + 1].astype(np.float32)),
            "horizons": torch.from_numpy(run.horizons[j : j + 1].astype(np.int64)),
        }
        return item if self.fov_degrees is None else item | {"fov_degrees": torch.tensor(float(self.fov_degrees))}


class TrajectorySamples(Dataset):
    """Samples of one dataset: every step with a full history and room for the largest horizon.

    Item: `history` (H, C, 16, 16), `targets` (K, C, 16, 16), `actions` (K, 3) float32 —
    each target's pose in the frame of the last history pose — `horizons` (K,) int64
    steps, K distinct horizons drawn from 1..max_horizon and sorted, and, given `default_fov_degrees`,
    `fov_degrees` () float32: the field of view across the latents, the trajectory's own camera's where it is
    known, else the default (the model's configured camera). Without a default, items carry a field of view when
    every trajectory has one and none when none has (a known camera is never dropped silently).
    """

    def __init__(self, trajectories: Sequence[EncodedTrajectory], spec: SampleSpec = SampleSpec(), seed: int = 0,
                 default_fov_degrees: float | None = None, turn_weight: int = 1, turn_degrees: float = 15.0):
        """`turn_weight` > 1 lists every step whose next 2 s turn by at least `turn_degrees` that many times: on
        real runs, where most steps go straight, the turns are the few samples that teach which way content
        moves."""
        self.trajectories = keep_long_enough(trajectories, spec.min_steps,
                                             f"history {spec.history} + horizon {spec.max_horizon}")
        self.spec, self.seed = spec, seed
        unknown = [t.name for t in self.trajectories if t.fov_degrees is None]
        if default_fov_degrees is not None:
            self.trajectories = [with_default_fov(t, default_fov_degrees) for t in self.trajectories]
        elif unknown and len(unknown) < len(self.trajectories):
            raise DataError(f"{', '.join(unknown)}: no camera field of view beside trajectories with one; pass "
                            "default_fov_degrees (the model's configured camera)")
        self.carries_fov = default_fov_degrees is not None or not unknown
        if turn_weight < 1:
            raise DataError(f"turn weight must be at least 1, got {turn_weight}")
        self.index = [
            (k, t)
            for k, trajectory in enumerate(self.trajectories)
            for t in range(spec.history - 1, len(trajectory) - spec.max_horizon)
            for _ in range(turn_weight if _turns(trajectory.poses, t, turn_degrees) else 1)
        ]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, item: int) -> dict[str, torch.Tensor]:
        k, now = self.index[item]
        trajectory, spec = self.trajectories[k], self.spec
        rng = np.random.default_rng((self.seed, item))
        horizons = np.sort(rng.choice(np.arange(1, spec.max_horizon + 1), spec.targets, replace=False,
                                      p=spec.horizon_weights))
        future = now + horizons
        item = {
            "history": trajectory.latents[now - spec.history + 1 : now + 1],
            "targets": trajectory.latents[future],
            "actions": torch.from_numpy(
                relative_pose(trajectory.poses[now], trajectory.poses[future]).astype(np.float32)),
            "horizons": torch.from_numpy(horizons.astype(np.int64)),
        }
        if self.carries_fov:
            item["fov_degrees"] = torch.tensor(trajectory.fov_degrees, dtype=torch.float32)
        return item


TURN_STEPS = 8  # 2 s: the horizon the mirror test and the planner read


def _turns(poses: np.ndarray, now: int, degrees: float) -> bool:
    """Whether the robot turns by at least `degrees` over the 2 s after step `now` (less at a trajectory's end)."""
    later = min(now + TURN_STEPS, len(poses) - 1)
    return abs(np.degrees(relative_pose(poses[now], poses[later])[2])) >= degrees


class InterleavedSamples(Dataset):
    """Several datasets with equal weight whatever their sizes.

    Item i comes from dataset i mod D; each dataset walks through its own seeded
    permutation, smaller ones wrapping around, so one pass shows every sample of the
    largest dataset once and the same number from each other dataset.
    """

    def __init__(self, datasets: Sequence[Dataset], seed: int = 0):
        self.datasets = [d for d in datasets if len(d)]
        if not self.datasets:
            raise DataError("no dataset has any usable sample")
        rng = np.random.default_rng(seed)
        self.orders = [rng.permutation(len(d)) for d in self.datasets]
        self.per_dataset = max(len(d) for d in self.datasets)

    def __len__(self) -> int:
        return self.per_dataset * len(self.datasets)

    def __getitem__(self, item: int):
        if not 0 <= item < len(self):
            raise IndexError(item)
        which, position = item % len(self.datasets), item // len(self.datasets)
        order = self.orders[which]
        return self.datasets[which][int(order[position % len(order)])]

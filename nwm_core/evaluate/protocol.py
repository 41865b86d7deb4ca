"""The evaluation protocol: which (trajectory, step) anchors each horizon uses, and the two prediction modes.

Direct@h predicts the frame h seconds ahead from real history in one flow sample; Rollout@h
takes h / 0.25 s steps of 0.25 s, feeding each predicted latent back into the history cache
(no decode / re-encode). Anchors are drawn in one seeded priority order per dataset and each
horizon takes the first `limit` anchors it fits, so horizons share most anchors. A trajectory too short for a
horizon (history + horizon steps) is skipped for that horizon and counted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from nwm_core.data.samples import EncodedTrajectory, encode_trajectory
from nwm_core.data.trajectory import STEP_SECONDS, relative_pose
from nwm_core.flow import rollout as flow_rollout, sample
from nwm_core.representation.base import centre_square
from nwm_core.data.sources import DataSource, load_trajectories
from nwm_core.errors import DataError


@dataclass
class EvalSet:
    """One dataset: encoded trajectories and their frames prepared as the representation sees them."""

    name: str
    trajectories: list[EncodedTrajectory]
    images: list[np.ndarray]  # per trajectory, uint8 (T, S, S, 3)


def load_eval_sets(specs: list[str], representation) -> list[EvalSet]:
    sets = []
    for name, trajectories in load_trajectories([DataSource.parse(s) for s in specs]).items():
        encoded = [encode_trajectory(t, representation) for t in trajectories]
        images = [centre_square(t.frames, representation.image_size) for t in trajectories]
        sets.append(EvalSet(name, encoded, images))
    return sets


@dataclass
class Anchors:
    """Per horizon (in steps): the chosen (trajectory, now) anchors, and how many trajectories were too short."""

    chosen: dict[int, list[tuple[int, int]]]
    skipped: dict[int, list[str]]


def choose_anchors(eval_set: EvalSet, history: int, horizons: list[int], limit: int, seed: int = 0) -> Anchors:
    lengths = [len(t) for t in eval_set.trajectories]
    every = [(k, now) for k, n in enumerate(lengths) for now in range(history - 1, n - 1)]
    order = [every[i] for i in np.random.default_rng(seed).permutation(len(every))]
    chosen = {h: [(k, now) for k, now in order if now + h < lengths[k]][:limit] for h in horizons}
    skipped = {h: [t.name for t, n in zip(eval_set.trajectories, lengths) if n < history + h] for h in horizons}
    return Anchors({h: sorted(a) for h, a in chosen.items()}, skipped)


@dataclass
class Batch:
    """Inputs and truths of a set of anchors at one horizon of `steps`."""

    episodes: np.ndarray  # trajectory name per sample, for the episode bootstrap
    history: torch.Tensor  # (N, H, C, G, G)
    step_actions: torch.Tensor  # (N, steps, 3): each 0.25 s step in the frame of the pose before it
    endpoint: torch.Tensor  # (N, 3): the target pose in the frame of the last history pose
    truth: torch.Tensor  # (N, C, G, G)
    truth_images: np.ndarray  # (N, S, S, 3)
    last: torch.Tensor  # (N, C, G, G): the last history latent (copy-last-frame)
    fov_degrees: torch.Tensor | None = None  # (N,) each history's camera across the latents; None: the model's


def trajectory_fovs(trajectories) -> torch.Tensor | None:
    """(N,) the cameras of `trajectories` (EncodedTrajectory), or None when none states one; a mix is refused,
    since the unknown ones' camera is not the known ones'."""
    fovs = [t.fov_degrees for t in trajectories]
    if all(f is None for f in fovs):
        return None
    if any(f is None for f in fovs):
        missing = sorted({t.name for t in trajectories if t.fov_degrees is None})
        raise DataError(f"{', '.join(missing)}: no camera field of view beside trajectories with one")
    return torch.tensor(fovs, dtype=torch.float32)


def make_batch(eval_set: EvalSet, anchors: list[tuple[int, int]], history: int, steps: int) -> Batch:
    rows = []
    for k, now in anchors:
        t, poses = eval_set.trajectories[k], eval_set.trajectories[k].poses
        path = np.arange(now, now + steps + 1)
        rows.append((t.name, t.latents[now - history + 1 : now + 1], relative_pose(poses[path[:-1]], poses[path[1:]]),
                     relative_pose(poses[now], poses[now + steps]), t.latents[now + steps],
                     eval_set.images[k][now + steps]))
    names, hist, step_actions, endpoint, truth, images = zip(*rows)
    def as_f32(a):
        return torch.as_tensor(np.stack(a), dtype=torch.float32)

    history_t = torch.stack(hist)
    fovs = trajectory_fovs([eval_set.trajectories[k] for k, _ in anchors])
    return Batch(np.array(names), history_t, as_f32(step_actions), as_f32(endpoint), torch.stack(truth),
                 np.stack(images), history_t[:, -1], fovs)


@torch.inference_mode()
def direct(model, history, endpoint, horizon_seconds, euler_steps: int, seed: int,
           hide_unseen: bool = False, fov_degrees: torch.Tensor | None = None) -> torch.Tensor:
    """One flow sample per row; the same seed gives the same noise, so conditions compare paired. `fov_degrees`
    (N,): each row's camera (`Batch.fov_degrees`); None: the model's configured one."""
    cache = model.build_cache(history, fov_degrees)
    horizon = torch.as_tensor(horizon_seconds, dtype=torch.float32).expand(len(endpoint)).contiguous()
    return sample(model, cache, endpoint, horizon, euler_steps, torch.Generator().manual_seed(seed),
                  hide_unseen=hide_unseen)


@torch.inference_mode()
def rollout(model, history, step_actions, euler_steps: int, seed: int, hide_unseen: bool = False,
            fov_degrees: torch.Tensor | None = None) -> torch.Tensor:
    """Latents after all steps of `step_actions` (N, S, 3), each row rolling its own history forward."""
    generator = torch.Generator().manual_seed(seed)
    return flow_rollout(model, model.build_cache(history, fov_degrees), step_actions, STEP_SECONDS, euler_steps,
                        generator, hide_unseen=hide_unseen)

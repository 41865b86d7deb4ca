"""`nwm train-distance`: train the learned goal distance on view/goal pairs of synthetic training worlds.

    nwm train-distance                                   # the embedded default (nwm_core/weights/goal_distance)
    nwm train-distance --worlds 40 --minutes 2 --out out/distance/goal_distance

Each training world (seeds from `splits.TRAIN_SEED`) gets `--goals` goal poses; each goal gets
`--views` views: along the way to it (heading down the path, give or take), near it (within 1.5 m,
yaw near the goal's) and anywhere within 8 m of path (any yaw). A pair's target is
`GoalField.metres_to_go`, the free-space path plus the turns still to make; a tenth of each batch pairs a
goal with itself (0 m), and pairs near their goal weigh more, since arrival is decided there. Views and goals are
rendered by the synthetic camera and encoded by the representation once; the pairs are cached as
latents in `--state-dir`, so a second run with the same data arguments trains at once (and one with more
worlds renders only the new ones). Validation worlds (`splits.DISTANCE_VAL_SEED` on) are never trained on;
their Spearman correlation and mean error are logged every 250 steps, the weights of the best one are kept
(the pairs of a few hundred worlds are memorised within a few thousand steps), and its figures are stored in
the checkpoint's config.

    nwm train-distance --init nwm_core/weights/goal_distance --real train --steps 800 --lr 1e-3   # + real frames

`--real` mixes in pairs of real trajectories' frames with odometry targets (`train.real_pairs`), a share of
each batch; `--real all --hold-out-fold k` leaves out `nwm real-eval`'s fold k, so `nwm route-eval
--fold-goal-distance` localises every run with a distance that never saw it.
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from contextlib import nullcontext
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from nwm_core.data.splits import DISTANCE_VAL_SEED, NAV_TUNING_SEED, TRAIN_SEED
from nwm_core.data.synth.paths import free_points, is_free, random_free_point
from nwm_core.data.synth.render import Camera, Renderer
from nwm_core.data.synth.world import random_world
from nwm_core.data.trajectory import arc_action, compose_pose
from nwm_core.errors import DataError
from nwm_core.model.precision import native_bfloat16
from nwm_core.planning.metrics import candidate_ranking, rank_correlation
from nwm_core.checkpoint import read_checkpoint
from nwm_core.planning.learned_distance import DEFAULT_GOAL_DISTANCE, DistanceConfig, GoalDistance, load_goal_distance
from nwm_core.representation import load_representation
from nwm_core.sim.goal_field import GoalField
from nwm_core.sim.robot import ROBOT_RADIUS
from nwm_core.sim.tasks import PATH_CLEARANCE, navigation_task, pose_error
from nwm_core.train.real_pairs import REAL_SETS, RealPairs, real_pairs, real_trajectories
from nwm_core.train.schedule import budget_progress, warmup_cosine_lr

MAX_PATH_M = 8.0  # views farther than this from their goal are not drawn
NEAR_M = 1.5
SHARES = {"toward": 0.45, "near": 0.25, "anywhere": 0.30}  # of each goal's views
IDENTITY_SHARE = 0.1  # of each batch: the goal view itself, 0 m to go (a draw never lands exactly on the goal)
NEAR_WEIGHT, NEAR_M_SCALE = 2.0, 0.5  # loss weight 1 + NEAR_WEIGHT * exp(-metres / NEAR_M_SCALE): arrival is near
ARRIVAL_PRECISION = 0.9  # of the views the calibrated threshold calls arrived, at least this share are
GROUP_SIZE, GROUP_SECONDS = 16, 2.0  # a candidate group: endpoints of 2 s arcs from one pose, as CEM scores them
GROUP_NEAR_SHARE = 0.3  # of the groups: starting near the goal (the last metre), the rest on the way to it
RANK_TEMPERATURE, RANK_MARGIN_M = 0.05, 0.05  # the ranking loss: log-metre logits, pairs at least this far apart


def _view(world, field: GoalField, kind: str, rng: np.random.Generator) -> np.ndarray | None:
    """One view pose of `kind` for the goal of `field`, or None when the draw missed."""
    goal = field.goal
    if kind == "near":
        radius, angle = NEAR_M * np.sqrt(rng.uniform()), rng.uniform(-np.pi, np.pi)
        position = goal[:2] + radius * np.array([np.cos(angle), np.sin(angle)])
    else:
        position = random_free_point(world, rng)
    if not is_free(world, position, ROBOT_RADIUS) or not field.path_m(position) <= MAX_PATH_M:
        return None
    if kind == "near":
        yaw = goal[2] + rng.normal(0, 0.8)
    elif kind == "toward":
        yaw = field.first_leg_bearing(position) + rng.normal(0, 0.5)
    else:
        yaw = rng.uniform(-np.pi, np.pi)
    return np.array([*position, yaw])


def _candidate_group(world, field: GoalField, rng: np.random.Generator) -> np.ndarray | None:
    """(GROUP_SIZE, 3) endpoints of 2 s arcs from one view pose (on the way, or near the goal), or None."""
    for _ in range(20):
        start = _view(world, field, "near" if rng.uniform() < GROUP_NEAR_SHARE else "toward", rng)
        if start is None:
            continue
        arcs = arc_action(rng.uniform(0.0, 0.6, 3 * GROUP_SIZE), rng.normal(0.0, 0.5, 3 * GROUP_SIZE), GROUP_SECONDS)
        ends = [e for e in compose_pose(start, arcs)
                if is_free(world, e[:2], ROBOT_RADIUS) and field.path_m(e[:2]) <= MAX_PATH_M]
        if len(ends) >= GROUP_SIZE:
            return np.array(ends[:GROUP_SIZE])
    return None


def world_pairs(seed: int, goals: int, views: int, groups: int = 0,
                camera: Camera = Camera()) -> tuple[np.ndarray, ...]:
    """(goal frames (G, H, W, 3), view frames (M, H, W, 3), goal index (M,), metres to go (M,), group (M,)).

    Each goal has `views` single views, then `groups` candidate groups of GROUP_SIZE (`group` numbers them
    within the world; -1 for single views)."""
    world = random_world(seed)
    rng = np.random.default_rng((seed, 21))
    renderer = Renderer(world, camera)
    goal_poses, view_poses, owners, targets, group_of = [], [], [], [], []
    kinds = list(SHARES)
    for g in range(goals):
        position = random_free_point(world, rng)
        while not free_points(world, position, PATH_CLEARANCE + 0.2)[0]:
            position = random_free_point(world, rng)
        field = GoalField(world, np.array([*position, rng.uniform(-np.pi, np.pi)]))
        goal_poses.append(field.goal)
        drawn = 0
        for _ in range(views * 20):
            if drawn == views:
                break
            pose = _view(world, field, kinds[rng.choice(len(kinds), p=list(SHARES.values()))], rng)
            if pose is None:
                continue
            view_poses.append(pose)
            owners.append(g)
            targets.append(field.metres_to_go(pose))
            group_of.append(-1)
            drawn += 1
        for _ in range(groups):
            ends = _candidate_group(world, field, rng)
            if ends is None:
                continue
            group = max(group_of, default=-1) + 1
            view_poses += list(ends)
            owners += [g] * len(ends)
            targets += [field.metres_to_go(e) for e in ends]
            group_of += [group] * len(ends)
    return (renderer.render(np.array(goal_poses)), renderer.render(np.array(view_poses)),
            np.array(owners), np.array(targets, dtype=np.float32), np.array(group_of))


def _world_pairs(job: tuple[int, int, int, int]) -> tuple[np.ndarray, ...]:
    return world_pairs(*job)


def encode_pairs(representation, first_seed: int, worlds: int, goals: int, views: int,
                 desc: str, workers: int = 1, groups: int = 0) -> dict[str, torch.Tensor]:
    """Latents of every pair of `worlds` worlds from `first_seed`: views (M, C, 16, 16) half precision,
    goals (W * G, C, 16, 16), goal_index (M,), metres (M,), world (M,), group (M,): candidate groups numbered
    across the worlds, -1 for single views.

    `workers` > 1 renders the worlds in that many processes (the paths and ray casting are numpy, one core
    each); encoding stays here, in world order, so the pairs do not depend on `workers`."""
    parts = {"views": [], "goals": [], "goal_index": [], "metres": [], "world": [], "group": []}
    offset = group_offset = 0
    jobs = [(first_seed + w, goals, views, groups) for w in range(worlds)]
    with ProcessPoolExecutor(workers) if workers > 1 else nullcontext() as pool:
        rendered = pool.map(_world_pairs, jobs) if pool else map(_world_pairs, jobs)
        for w, (goal_frames, view_frames, owners, metres, group) in enumerate(tqdm(rendered, total=worlds, desc=desc,
                                                                                   unit="world")):
            parts["goals"].append(representation.encode(goal_frames).half())
            parts["views"].append(torch.cat([representation.encode(view_frames[i:i + 64]).half()
                                             for i in range(0, len(view_frames), 64)]))
            parts["goal_index"].append(torch.from_numpy(owners + offset))
            parts["metres"].append(torch.from_numpy(metres))
            parts["world"].append(torch.full((len(metres),), w))
            parts["group"].append(torch.from_numpy(np.where(group >= 0, group + group_offset, -1)))
            offset += len(goal_frames)
            group_offset += int(group.max(initial=-1)) + 1
    return {k: torch.cat(v) for k, v in parts.items()}


def cached_pairs(path: Path, representation, first_seed: int, worlds: int, goals: int, views: int,
                 desc: str, workers: int = 1, groups: int = 0) -> dict[str, torch.Tensor]:
    """`encode_pairs`, read from `path` when it was made with the same arguments (safetensors, no pickle).

    A cache of fewer worlds beside it, made with the same other arguments, is its prefix: only the worlds after
    it are rendered (`world_pairs` is a pure function of the seed), so growing `--worlds` costs the new ones."""
    from safetensors.torch import load_file, save_file

    def key(count: int) -> str:
        return json.dumps({"seed": first_seed, "worlds": count, "goals": goals, "views": views, "groups": groups,
                           "representation": representation.name})

    meta = path.with_suffix(".json")
    if path.is_file() and meta.is_file() and meta.read_text() == key(worlds):
        return load_file(str(path))
    prefixes = []
    for other in path.parent.glob("*.json"):
        try:
            count = json.loads(other.read_text())["worlds"]
        except (ValueError, KeyError, TypeError):
            continue  # not a pair cache (the checkpoint's own sidecar may live here too)
        if isinstance(count, int) and count < worlds and other.read_text() == key(count) \
                and other.with_suffix(".safetensors").is_file():
            prefixes.append((count, other))
    done, prefix = max(prefixes, default=(0, None))
    pairs = encode_pairs(representation, first_seed + done, worlds - done, goals, views, desc, workers, groups)
    if prefix is not None:
        old = load_file(str(prefix.with_suffix(".safetensors")))
        pairs["goal_index"] += len(old["goals"])
        pairs["world"] += done
        pairs["group"] = torch.where(pairs["group"] >= 0, pairs["group"] + int(old["group"].max()) + 1, -1)
        pairs = {k: torch.cat([old[k], pairs[k]]) for k in pairs}
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in pairs.items()}, str(path))
    meta.write_text(key(worlds))
    return pairs


@torch.no_grad()
def calibrate_arrival(model: GoalDistance, representation, first_seed: int = NAV_TUNING_SEED, tasks: int = 40,
                      views: int = 48, precision: float = ARRIVAL_PRECISION) -> dict:
    """The arrival threshold (metres of predicted distance) on the navigation tuning split's goals.

    Around each task's goal, views within 2 m and about 45 degrees of its yaw are labelled "arrived" when
    within nav-eval's success region (0.5 m and 30 degrees). The threshold is the largest at which at least
    `precision` of the views predicted within it are arrived: stopping early fails an episode, and a robot
    that has not stopped yet can still arrive.
    """
    predicted, inside = [], []
    for seed in range(first_seed, first_seed + tasks):
        world, task = navigation_task(seed)
        rng = np.random.default_rng((seed, 22))
        radius, angle = 2.0 * np.sqrt(rng.uniform(size=views)), rng.uniform(-np.pi, np.pi, views)
        poses = np.stack([task.goal[0] + radius * np.cos(angle), task.goal[1] + radius * np.sin(angle),
                          task.goal[2] + rng.normal(0, np.radians(45), views)], axis=-1)
        poses = poses[[is_free(world, p[:2], ROBOT_RADIUS) for p in poses]]
        renderer = Renderer(world, Camera())
        goal = representation.encode(renderer.render(task.goal[None]))[0]
        predicted.append(model(representation.encode(renderer.render(poses)), goal).numpy())
        errors = np.array([pose_error(p, task.goal) for p in poses])
        inside.append((errors[:, 0] <= 0.5) & (errors[:, 1] <= 30.0))
    predicted, inside = np.concatenate(predicted), np.concatenate(inside)
    order = np.argsort(predicted)
    running = np.cumsum(inside[order]) / np.arange(1, len(order) + 1)
    ok = np.flatnonzero(running >= precision)
    threshold = float(predicted[order][ok[-1]]) if len(ok) else float(predicted.min())
    within = predicted <= threshold
    return {"arrival_m": threshold, "precision": float(inside[within].mean()) if within.any() else float("nan"),
            "recall": float(within[inside].mean()) if inside.any() else float("nan"), "views": len(predicted),
            "tasks": tasks, "first_seed": first_seed}


@torch.no_grad()
def validate(model: GoalDistance, pairs: dict[str, torch.Tensor]) -> dict[str, float]:
    """Mean absolute error (m) and the mean per-goal Spearman correlation of the prediction with the target."""
    predicted = torch.cat([model(pairs["views"][i:i + 512].float(), pairs["goals"][pairs["goal_index"][i:i + 512]]
                                 .float()) for i in range(0, len(pairs["views"]), 512)])
    truth = pairs["metres"]
    per_goal = [rank_correlation(predicted[pairs["goal_index"] == g].numpy(), truth[pairs["goal_index"] == g].numpy())
                for g in pairs["goal_index"].unique()]
    metrics = {"mae_m": float((predicted - truth).abs().mean()), "spearman": float(np.nanmean(per_goal)),
               "pairs": len(truth)}
    members = group_members(pairs["group"])
    if len(members):  # how CEM would rank each group's candidates: Spearman, and the metres lost by the pick
        ranked = [candidate_ranking(a, b) for a, b in zip(predicted[members].numpy(), truth[members].numpy())]
        metrics["group_spearman"] = float(np.nanmean([r["spearman"] for r in ranked]))
        metrics["group_regret_m"] = float(np.mean([r["regret_m"] for r in ranked]))
    return metrics


def group_members(group: torch.Tensor) -> torch.Tensor:
    """(groups, GROUP_SIZE) the view indices of each candidate group (`group` (M,), -1 for single views)."""
    index = torch.nonzero(group >= 0).squeeze(1)
    return index[torch.argsort(group[index], stable=True)].view(-1, GROUP_SIZE)


def ranking_loss(log_metres: torch.Tensor, metres: torch.Tensor) -> torch.Tensor:
    """Pairwise logistic loss within candidate groups (G, S): of two candidates at least RANK_MARGIN_M apart in
    true metres, the nearer should be predicted nearer; predicted log(1 + metres) differences over
    RANK_TEMPERATURE are the logits."""
    nearer = metres[:, :, None] + RANK_MARGIN_M < metres[:, None, :]  # (G, S, S): i nearer than j
    logits = (log_metres[:, None, :] - log_metres[:, :, None]) / RANK_TEMPERATURE  # [g, i, j]: p_j - p_i
    return F.softplus(-logits)[nearer].mean() if nearer.any() else log_metres.sum() * 0


def draw_batch(train: dict[str, torch.Tensor], members: torch.Tensor, real: RealPairs | None,
               args: argparse.Namespace, generator: torch.Generator) -> tuple[torch.Tensor, ...]:
    """(views, goals, metres, singles): `singles` single pairs first (a `--real-share` of them real, a tenth of
    them a goal with itself), then whole groups of GROUP_SIZE to rank: half the batch of synthetic candidate
    groups when there are any, then `--real-groups` real node groups (a view and goals of its own run)."""
    singles = args.batch_size - (args.batch_size // 2 // GROUP_SIZE) * GROUP_SIZE if len(members) else \
        args.batch_size
    chosen = members[torch.randint(len(members), ((args.batch_size - singles) // GROUP_SIZE,),
                                   generator=generator)] if len(members) else members
    index = torch.cat([torch.randint(len(train["metres"]), (singles,), generator=generator), chosen.reshape(-1)])
    views, goals = train["views"][index].float(), train["goals"][train["goal_index"][index]].float()
    metres = train["metres"][index].clone()
    if real is not None:
        pick = torch.randint(len(real), (int(args.real_share * singles),), generator=generator)
        views[:len(pick)], goals[:len(pick)] = real.frames[real.view[pick]], real.frames[real.goal[pick]]
        metres[:len(pick)] = real.metres[pick]
        if args.real_groups:
            pick = real.groups(args.real_groups, GROUP_SIZE, generator).reshape(-1)
            views = torch.cat([views, real.frames[real.view[pick]].float()])
            goals = torch.cat([goals, real.frames[real.goal[pick]].float()])
            metres = torch.cat([metres, real.metres[pick]])
    flip = torch.rand(len(metres), generator=generator) < 0.5  # a mirrored pair is as far apart
    views[flip], goals[flip] = views[flip].flip(-1), goals[flip].flip(-1)
    same = (torch.rand(len(metres), generator=generator) < IDENTITY_SHARE) & (torch.arange(len(metres)) < singles)
    views[same], metres[same] = goals[same], 0.0
    return views, goals, metres, singles


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=DEFAULT_GOAL_DISTANCE.with_suffix(""),
                        help="checkpoint path without suffix (default: the embedded goal distance)")
    parser.add_argument("--representation", default="ae", help="the world model's representation")
    parser.add_argument("--worlds", type=int, default=400, help=f"training worlds, seeds {TRAIN_SEED} on")
    parser.add_argument("--val-worlds", type=int, default=24, help=f"validation worlds, seeds {DISTANCE_VAL_SEED} on")
    parser.add_argument("--goals", type=int, default=3, help="goal poses per world")
    parser.add_argument("--views", type=int, default=32, help="views per goal")
    parser.add_argument("--groups", type=int, default=0,
                        help=f"candidate groups per goal: {GROUP_SIZE} endpoints of {GROUP_SECONDS:g} s arcs from one "
                             "pose, trained to rank as CEM ranks them (0: none)")
    parser.add_argument("--rank-weight", type=float, default=1.0, help="weight of the ranking loss within groups")
    parser.add_argument("--width", type=int, default=DistanceConfig().width)
    parser.add_argument("--steps", type=int, default=6000, help="optimiser steps")
    parser.add_argument("--minutes", type=float, default=15.0, help="wall-clock budget for the optimisation")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    parser.add_argument("--workers", type=int, default=1, help="processes rendering the pairs' worlds")
    parser.add_argument("--precision", choices=("auto", "bf16", "fp32"), default="auto",
                        help="the optimisation's matmuls and convolutions: bfloat16 autocast (AMX/AVX512-BF16 CPUs "
                             "run it 1.6x faster; a CPU without them about 7x slower) or float32; auto: bfloat16 "
                             "where it is native; the weights stay float32 either way")
    parser.add_argument("--state-dir", type=Path, default=Path("out/distance"), help="cached pair latents")
    parser.add_argument("--real", choices=("none",) + REAL_SETS, default="none",
                        help="mix in pairs of real trajectories' frames (`train.real_pairs`): train, the world "
                             "model's training runs; all, every run with frames (less --hold-out-fold); none: "
                             "synthetic pairs only. With real pairs the last step's weights are kept: the synthetic "
                             "validation worlds cannot tell whether real frames are placed better")
    parser.add_argument("--real-share", type=float, default=0.5, help="of each batch's single pairs: real ones")
    parser.add_argument("--real-groups", type=int, default=0,
                        help=f"real node groups per batch: a frame and {GROUP_SIZE} goal frames of its run, trained "
                             "to rank as route localisation ranks nodes (the --rank-weight loss; 0: none)")
    parser.add_argument("--folds", type=int, default=4, help="episode-disjoint folds of `nwm real-eval` over every "
                                                             "real run, for --hold-out-fold")
    parser.add_argument("--hold-out-fold", type=int, help="with --real all: leave this fold's runs out (a fold "
                                                          "model for `nwm route-eval --fold-goal-distance`)")
    parser.add_argument("--init", type=Path, metavar="CHECKPOINT",
                        help="start from this goal distance's weights (fine-tuning) instead of at random")
    parser.add_argument("--calibration-tasks", type=int, default=40,
                        help=f"navigation tuning tasks (seeds {NAV_TUNING_SEED} on) the arrival threshold is set on")
    parser.add_argument("--calibrate-only", type=Path, metavar="CHECKPOINT",
                        help="re-calibrate the arrival threshold of this goal distance and rewrite it to --out")


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    if args.calibrate_only:
        model = load_goal_distance(args.calibrate_only)
        training = read_checkpoint(args.calibrate_only)[1].get("training", {})
        return _calibrate_and_save(model, load_representation(model.cfg.representation), training, args)
    if min(args.worlds, args.val_worlds, args.goals, args.views, args.steps, args.batch_size, args.workers) < 1:
        raise DataError("--worlds, --val-worlds, --goals, --views, --steps, --batch-size and --workers must be at "
                        "least 1")
    started = time.perf_counter()
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    representation = load_representation(args.representation)
    data = (args.goals, args.views)
    layout = f"_groups{args.groups}" if args.groups else ""  # in the cache names: a cache per data layout
    train = cached_pairs(args.state_dir / f"train_{args.worlds}{layout}.safetensors", representation, TRAIN_SEED,
                         args.worlds, *data, "pairs (train)", args.workers, args.groups)
    val = cached_pairs(args.state_dir / f"val_{args.val_worlds}{layout}.safetensors", representation, DISTANCE_VAL_SEED,
                       args.val_worlds, *data, "pairs (val)", args.workers, args.groups)
    real = None
    if args.real != "none":
        if not 0 < args.real_share <= 1:
            raise DataError(f"--real-share {args.real_share}: must be in (0, 1]")
        real = real_pairs(real_trajectories(args.real, representation, args.folds, args.hold_out_fold), MAX_PATH_M)
        print(f"train-distance: {len(real)} real pairs of {len(real.trajectories)} trajectories")
    members = group_members(train["group"])  # (groups, GROUP_SIZE) view indices
    bf16 = args.precision == "bf16" or (args.precision == "auto" and native_bfloat16())
    criterion = "group_spearman" if args.groups else "spearman"  # what early stopping keeps the best of
    data_s = time.perf_counter() - started
    cfg = DistanceConfig(channels=representation.channels, width=args.width, representation=args.representation)
    model, init_config = GoalDistance(cfg), None
    if args.init:
        start = load_goal_distance(args.init, args.representation)
        init_config = read_checkpoint(args.init)[1]
        if start.cfg.width != cfg.width:
            raise DataError(f"--init {args.init}: width {start.cfg.width}, but --width {cfg.width}")
        model.load_state_dict(start.state_dict())
    model = model.train().requires_grad_(True).to(memory_format=torch.channels_last)  # oneDNN's layout
    optimiser = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    generator = torch.Generator().manual_seed(args.seed)
    log_path = args.out.with_name(args.out.name + ".train.jsonl")
    log_path.parent.mkdir(parents=True, exist_ok=True)
    optimising_since, budget, step, progress = time.perf_counter(), args.minutes * 60, 0, 0.0
    best = {criterion: -np.inf, "step": 0, "state": {k: v.clone() for k, v in model.state_dict().items()}}
    with open(log_path, "w") as log, tqdm(total=args.steps, desc="train-distance", unit="step") as bar:
        while progress < 1.0:
            lr = warmup_cosine_lr(progress, args.lr)
            for group in optimiser.param_groups:
                group["lr"] = lr
            views, goals, metres, singles = draw_batch(train, members, real, args, generator)
            weight = 1 + NEAR_WEIGHT * torch.exp(-metres / NEAR_M_SCALE)
            with torch.autocast("cpu", torch.bfloat16, enabled=bf16):
                log_metres = model.log_metres(views.contiguous(memory_format=torch.channels_last),
                                              goals.contiguous(memory_format=torch.channels_last))
            error = F.smooth_l1_loss(F.softplus(log_metres), torch.log1p(metres), beta=0.1, reduction="none")
            loss = (weight * error).sum() / weight.sum()
            if len(metres) > singles:  # whole groups after the singles
                loss = loss + args.rank_weight * ranking_loss(F.softplus(log_metres[singles:]).view(-1, GROUP_SIZE),
                                                              metres[singles:].view(-1, GROUP_SIZE))
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            step += 1
            progress = budget_progress(step, args.steps, optimising_since, budget)
            bar.update()
            if step % 250 == 0 or progress >= 1.0:
                record = {"step": step, "loss": loss.item(), "lr": lr,
                          "seconds": round(time.perf_counter() - started, 1), **validate(model.eval(), val)}
                model.train()
                if record[criterion] > best[criterion]:  # early stopping on the validation worlds
                    best = {criterion: record[criterion], "step": step,
                            "state": {k: v.detach().clone() for k, v in model.state_dict().items()}}
                bar.set_postfix(loss=f"{record['loss']:.4f}", val_spearman=f"{record['spearman']:.3f}")
                log.write(json.dumps(record) + "\n")
                log.flush()
    kept = step if real is not None else best["step"]  # with real pairs, the last step's (see --real)
    if real is None:
        model.load_state_dict(best["state"])
    metrics = validate(model.eval(), val)
    training = {"args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items() if k != "_run"},
                "steps": step, "data_s": round(data_s, 1), "wall_s": round(time.perf_counter() - started, 1),
                "train_pairs": len(train["metres"]), "best_step": kept,
                "bfloat16_autocast": bf16,
                "data": {"real": {"trajectories": real.trajectories, "pairs": len(real)}} if real else {},
                "init": init_config,
                "validation": metrics}
    groups = (f", within candidate groups {metrics['group_spearman']:.3f} (regret {metrics['group_regret_m']:.2f} m)"
              if args.groups else "")
    print(f"train-distance: {step} steps, kept step {kept}'s weights: validation Spearman "
          f"{metrics['spearman']:.3f}{groups}, mean error {metrics['mae_m']:.2f} m on {metrics['pairs']} pairs")
    return _calibrate_and_save(model, representation, training, args)


def _calibrate_and_save(model: GoalDistance, representation, training: dict, args: argparse.Namespace) -> int:
    arrival = calibrate_arrival(model, representation, tasks=args.calibration_tasks)
    model.cfg = replace(model.cfg, arrival_m=arrival["arrival_m"])
    path = model.save(args.out, {**training, "arrival": arrival})
    print(f"train-distance: arrival at {arrival['arrival_m']:.3f} m (precision {arrival['precision']:.2f}, recall "
          f"{arrival['recall']:.2f} on {arrival['views']} views of {arrival['tasks']} tuning goals); wrote {path}")
    return 0

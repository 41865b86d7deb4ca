"""The flow-matching training loop on pre-encoded latents.

Every frame is encoded once (`build_datasets`); a step draws its batch and its noise from
(seed, step) alone, so a resumed run sees exactly the batches and noise an uninterrupted run
would. AdamW (0.9, 0.999), clip 1.0, a linear LR over `progress` (the larger of the step
fraction and the wall-clock fraction when a time budget is set), EMA weights saved as the
checkpoint's weights. Under torchrun the loss module is wrapped in DDP and the global batch
is split across ranks.
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from nwm_core.checkpoint import checkpoint_paths
from nwm_core.data.samples import (CounterfactualSamples, InterleavedSamples, SampleSpec, TrajectorySamples,
                                   encode_counterfactual, encode_trajectory, mirror_trajectory)
from nwm_core.data.synth.counterfactual import ActionPrior, counterfactual_run
from nwm_core.data.trajectory import STEP_SECONDS
from nwm_core.errors import NwmError
from nwm_core.flow import flow_matching_loss
from nwm_core.model import ModelConfig, WorldModel
from nwm_core.model.precision import native_bfloat16
from nwm_core.representation import load_representation
from nwm_core.representation.autoencoder import BUILTIN_WEIGHTS
from nwm_core.trained_model import SERVING_DEFAULTS, TrainedModel, load_trained_model
from nwm_core.train.distributed import World, close_world, init_world
from nwm_core.train.schedule import EMA, linear_lr
from nwm_core.data.sources import DataSource, load_trajectories
from nwm_core.train.state import load_state, resume_path, save_state


@dataclass
class TrainConfig:
    out: Path
    data: tuple[str, ...]
    preset: str = "tiny"
    mixer: str = "cached_linear"
    representation: str = "ae"
    history: int = 4
    max_horizon: int = 16  # steps of 0.25 s
    focus_horizon: int = 0  # > 0: horizons up to this many steps drawn 4x as often
    mirror: bool = False  # add every trajectory's left-right mirror image (frames flipped, dy and dtheta negated)
    counterfactual_worlds: int = 0  # synthetic worlds whose targets are views after actions drawn from a broad prior
    counterfactual_first_seed: int = 1000
    counterfactual_steps: int = 48  # path steps per counterfactual world
    counterfactual_per_anchor: int = 2  # targets drawn at each path step
    counterfactual_weight: int = 1  # the counterfactual worlds weigh this many datasets in a batch
    counterfactual_max_yaw_rate: float = 0.6  # rad/s, the action prior's widest turn (0.6: +-69 degrees in 2 s)
    counterfactual_sharp: float = 0.0  # share of the prior's draws that are hard-turning forward arcs
    bf16: bool = False  # bfloat16 autocast on the CPU too, where it is native (always on CUDA that has it)
    batch_size: int = 16  # global: split across DDP ranks
    steps: int = 1000
    minutes: float | None = None  # optimisation wall-clock budget; the LR schedule completes within it
    stop_at: int | None = None  # stop (with a resumable state) after this step; the schedule still spans `steps`
    lr: float = 2e-4
    final_lr: float = 2e-6
    weight_decay: float = 0.0
    ema_decay: float = 0.9999
    seed: int = 42
    overrides: dict = field(default_factory=dict)  # ModelConfig fields over the preset (e.g. small test shapes)
    repa: bool = False  # iREPA: align the middle target block to the clean target latent
    repa_weight: float = 0.5
    unseen_weight: float = 1.0  # loss weight of the columns an action's turn brings into view (`flow_matching_loss`)
    balance_turns: bool = False  # normalise that weight per sample, so a large turn's seen columns count fully
    t1_share: float = 0.0  # chance a sample is taken at t = 1, where one Euler step queries the model
    real_turn_weight: int = 1  # real datasets' steps that turn >= 15 deg in the next 2 s are drawn this many times
    checkpoint_every: int = 100
    log_every: int = 10
    threads: int = 2
    device: str = "cpu"
    resume: bool = False
    init: Path | None = None  # start from this finished checkpoint's weights (fresh optimiser, schedule and EMA)
    state_dir: Path | None = None  # where the resume state and JSONL log go (default: beside `out`)
    recipe: str = ""
    note: str = ""  # why a recipe departs from the defaults, kept in the training record

    @property
    def state_base(self) -> Path:
        return Path(self.state_dir or self.out.parent) / self.out.name

    def record(self) -> dict:
        return {k: (str(v) if isinstance(v, Path) else list(v) if isinstance(v, tuple) else v)
                for k, v in asdict(self).items()}


class FlowLoss(nn.Module):
    """The loss as a module, so DDP can wrap it: WorldModel is driven through build_cache/velocity, not forward."""

    def __init__(self, model: WorldModel, repa_weight: float, unseen_weight: float = 1.0, balance_turns: bool = False,
                 t1_share: float = 0.0):
        super().__init__()
        self.model, self.repa_weight, self.unseen_weight, self.balance_turns = (model, repa_weight, unseen_weight,
                                                                                balance_turns)
        self.t1_share = t1_share

    def forward(self, batch: dict, generator: torch.Generator) -> torch.Tensor:
        z0 = batch["targets"][:, 0]
        horizon = batch["horizons"][:, 0].float() * STEP_SECONDS
        target = z0 if self.model.repa is not None else None
        return flow_matching_loss(self.model, z0, batch["history"], batch["actions"][:, 0], horizon, generator,
                                  repa_target=target, repa_weight=self.repa_weight,
                                  unseen_weight=self.unseen_weight, balance_turns=self.balance_turns,
                                  t1_share=self.t1_share, fov_degrees=batch.get("fov_degrees"))


def batch_at(samples, step: int, cfg: TrainConfig, world: World) -> dict[str, torch.Tensor]:
    """This rank's share of the global batch of `step`: a pure function of (seed, step)."""
    picks = (np.random.default_rng((cfg.seed, step)).integers(len(samples), size=cfg.batch_size)
             [world.rank :: world.size])
    items = [samples[int(i)] for i in picks]
    return {key: torch.stack([item[key] for item in items]).to(world.device) for key in items[0]}


def noise_generator(cfg: TrainConfig, step: int, world: World) -> torch.Generator:
    return torch.Generator(world.device).manual_seed(cfg.seed * 1_000_003 + step * 1_009 + world.rank)


def build_datasets(cfg: TrainConfig, representation,
                   default_fov_degrees: float = ModelConfig.fov_degrees) -> tuple[InterleavedSamples, dict]:
    """One dataset per data source, plus the counterfactual worlds; each weighs the same in a batch, but the
    counterfactual worlds weigh `counterfactual_weight` datasets.

    Every sample carries its camera's field of view across the latents: its dataset's where the source states
    one, `default_fov_degrees` (the model's configured camera, the synthetic renderer's crop) where it does not.
    The summary records each dataset's, so the checkpoint says which cameras it was trained on."""
    if cfg.counterfactual_weight < 1 or not cfg.counterfactual_max_yaw_rate > 0:
        raise NwmError(f"counterfactual weight must be >= 1 and max yaw rate > 0, got {cfg.counterfactual_weight} "
                       f"and {cfg.counterfactual_max_yaw_rate}")
    if not 0 <= cfg.counterfactual_sharp <= 1:
        raise NwmError(f"counterfactual sharp share must lie in [0, 1], got {cfg.counterfactual_sharp}")
    spec = SampleSpec(history=cfg.history, targets=1, max_horizon=cfg.max_horizon, focus_horizon=cfg.focus_horizon)
    loaded = load_trajectories([DataSource.parse(s) for s in cfg.data])
    per_dataset, summary = {}, {}
    for name, trajectories in loaded.items():
        trajectories = trajectories + ([mirror_trajectory(t) for t in trajectories] if cfg.mirror else [])
        samples = TrajectorySamples([encode_trajectory(t, representation) for t in trajectories], spec, seed=cfg.seed,
                                    default_fov_degrees=default_fov_degrees,
                                    turn_weight=1 if name == "synthetic" else cfg.real_turn_weight)
        per_dataset[name] = samples
        summary[name] = {"trajectories": ([t.name for t in samples.trajectories] if name != "synthetic"
                                          else len(samples.trajectories)),
                         "samples": len(samples), "frames": sum(len(t) for t in samples.trajectories),
                         "fov_degrees": sorted({round(t.fov_degrees, 4) for t in samples.trajectories})}
    if cfg.counterfactual_worlds:
        runs = []
        seeds = range(cfg.counterfactual_first_seed, cfg.counterfactual_first_seed + cfg.counterfactual_worlds)
        prior = ActionPrior(max_yaw_rate=cfg.counterfactual_max_yaw_rate, sharp=cfg.counterfactual_sharp)
        for seed in tqdm(seeds, desc="counterfactual worlds", unit="world"):
            run = counterfactual_run(seed, cfg.counterfactual_steps, cfg.counterfactual_per_anchor, cfg.history - 1,
                                     spec.horizon_weights, prior)
            runs += [encode_counterfactual(r, representation) for r in ([run, run.mirrored()] if cfg.mirror else [run])]
        per_dataset["counterfactual"] = CounterfactualSamples(runs, cfg.history, default_fov_degrees)
        summary["counterfactual"] = {"worlds": cfg.counterfactual_worlds, "runs": len(runs),
                                     "samples": len(per_dataset["counterfactual"]),
                                     "seeds": [seeds.start, seeds.stop - 1], "weight": cfg.counterfactual_weight,
                                     "max_yaw_rate": cfg.counterfactual_max_yaw_rate,
                                     "sharp": cfg.counterfactual_sharp,
                                     "fov_degrees": [round(default_fov_degrees, 4)]}
    slots = [d for name, d in per_dataset.items()
             for _ in range(cfg.counterfactual_weight if name == "counterfactual" else 1)]
    return InterleavedSamples(slots, seed=cfg.seed), summary


def train(cfg: TrainConfig) -> TrainedModel | None:
    """Train (or resume) to `cfg.out`; returns the EMA model on rank 0, None on other ranks."""
    started = time.perf_counter()
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    world = init_world(cfg.device)
    try:
        trained = _train(cfg, world, started)
        world.barrier()  # on success only: a rank that raised must not leave the others waiting here
        return trained
    finally:
        close_world(world)


def _train(cfg: TrainConfig, world: World, started: float) -> TrainedModel | None:
    if not 0.0 <= cfg.unseen_weight <= 1.0:
        raise NwmError(f"unseen weight must be in [0, 1], got {cfg.unseen_weight}")
    if not 0.0 <= cfg.t1_share <= 1.0:
        raise NwmError(f"--t1-share is a probability: it must be in [0, 1], got {cfg.t1_share}")
    if cfg.balance_turns and cfg.unseen_weight == 1.0:
        raise NwmError("--balance-turns balances the unseen columns' weight across samples: it needs --unseen-weight "
                       "below 1 (with every column at weight 1 it would change nothing)")
    representation = load_representation(cfg.representation)
    model_cfg = ModelConfig.preset(cfg.preset, mixer=cfg.mixer, latent_channels=representation.channels,
                                   repa_dim=representation.channels if cfg.repa else 0, **cfg.overrides)
    samples, data_summary = build_datasets(cfg, representation, model_cfg.fov_degrees)
    model = WorldModel(model_cfg).to(world.device)
    started_from = initialise_from(cfg.init, model, cfg.representation) if cfg.init else None
    optimiser = torch.optim.AdamW(model.parameters(), lr=cfg.lr, betas=(0.9, 0.999), weight_decay=cfg.weight_decay)
    ema = EMA(model, cfg.ema_decay)
    progress = {"step": 0, "optimisation_seconds": 0.0, "wall_seconds": 0.0}
    if cfg.resume:
        if not resume_path(cfg.state_base).with_name(resume_path(cfg.state_base).name + ".json").is_file():
            raise NwmError(f"--resume: no training state at {resume_path(cfg.state_base)}.json")
        progress = load_state(cfg.state_base, model, ema, optimiser)
    loss_module = FlowLoss(model, cfg.repa_weight, cfg.unseen_weight, cfg.balance_turns, cfg.t1_share)
    if world.size > 1:
        loss_module = DistributedDataParallel(loss_module)
    bf16 = bfloat16_autocast(cfg.bf16, world)
    autocast = torch.autocast(world.device.type, dtype=torch.bfloat16, enabled=bf16)
    log_path = cfg.state_base.with_name(cfg.out.name + ".train.jsonl")
    if world.main:
        log_path.parent.mkdir(parents=True, exist_ok=True)
    log = open(log_path, "a" if cfg.resume else "w") if world.main else None
    step, seconds = int(progress["step"]), float(progress["optimisation_seconds"])
    budget = cfg.minutes * 60 if cfg.minutes else None
    def fraction():
        return max(step / cfg.steps, seconds / budget if budget else 0.0)
    window: list[float] = []
    logged_loss, trained = None, None
    bar = tqdm(total=cfg.steps, initial=step, desc=f"train {cfg.mixer}", unit="step", disable=not world.main)
    resumed_wall, run_started = float(progress["wall_seconds"]), started
    while fraction() < 1.0 and step != cfg.stop_at:
        tick = time.perf_counter()
        lr = linear_lr(fraction(), cfg.lr, cfg.final_lr)
        for group in optimiser.param_groups:
            group["lr"] = lr
        batch = batch_at(samples, step, cfg, world)
        with autocast:
            loss = loss_module(batch, noise_generator(cfg, step, world))
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = float(torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0))
        optimiser.step()
        ema.update(model)
        step += 1
        seconds = world.max(seconds + time.perf_counter() - tick)
        window.append(loss.item())
        bar.update()
        last = fraction() >= 1.0 or step == cfg.stop_at
        if step % cfg.log_every == 0 or last:
            logged_loss = world.mean(float(np.mean(window)))
            bar.set_postfix(loss=f"{logged_loss:.4f}", lr=f"{lr:.2e}")
            if log:
                log.write(json.dumps({"step": step, "loss": round(logged_loss, 6), "lr": lr,
                                      "grad_norm": round(grad_norm, 4), "seconds": round(seconds, 2)}) + "\n")
                log.flush()
            window = []
        if world.main and (step % cfg.checkpoint_every == 0 or last):
            progress = {"step": step, "optimisation_seconds": round(seconds, 2),
                        "wall_seconds": round(resumed_wall + time.perf_counter() - run_started, 2)}
            trained = _save(cfg, model, ema, optimiser, representation, data_summary, progress, logged_loss, world.size,
                            started_from, bf16)
    bar.close()
    if log:
        log.close()
    if not world.main:
        return None
    if trained is None:  # resumed at (or past) the end: nothing ran
        raise NwmError(f"--resume: {cfg.out} already finished {step} steps (raise --steps or --minutes to continue)")
    return trained


def representation_sha256(name: str) -> str | None:
    """The sha256 of a checkpoint-backed representation: a world model is only valid with the exact encoder it saw."""
    return None if name == "pixel" else checkpoint_sha256(BUILTIN_WEIGHTS if name == "ae" else Path(name))


def bfloat16_autocast(asked: bool, world: World) -> bool:
    """Autocast where bfloat16 is native (always on CUDA that has it). A CPU without AMX or AVX512-BF16
    emulates it: a tiny-preset step took 13 s instead of 0.85 s in float32 on such a 2-core CPU, so an
    asking run says so and stays float32."""
    native = native_bfloat16(world.device)
    if asked and not native and world.main:
        tqdm.write("nwm train: bfloat16 is emulated on this CPU (no AMX or AVX512-BF16) and many times slower than "
                   "float32: training in float32")
    return native and (asked or world.device.type == "cuda")


def checkpoint_sha256(path: Path) -> str | None:
    """The tensor file's sha256 as its sidecar records it (None without a sidecar)."""
    _, sidecar = checkpoint_paths(path)
    return json.loads(sidecar.read_text()).get("sha256") if sidecar.is_file() else None


# ModelConfig fields that add a zero-initialised pathway -> its module: a start without it may grow it
GROWABLE = {"anchor_ranges": "range_anchors"}


def _grows_depth(theirs: ModelConfig, ours: ModelConfig) -> bool:
    """True if `ours` is `theirs` with target blocks appended: each new block is adaLN-Zero, so the identity at
    its start, and the grown model computes exactly what the start did. The start's blocks must keep their kinds
    (balanced_gdn's schedule changes with depth, cached_linear's and global_softmax's do not)."""
    return ours.depth > theirs.depth and ours.schedule()[:theirs.depth] == theirs.schedule()


def initialise_from(path: Path, model: WorldModel, representation: str) -> dict:
    """Load a finished checkpoint's weights into `model`; refuses one of another shape or representation,
    except that the run may add a `GROWABLE` pathway the start lacks or append target blocks (`_grows_depth`):
    both begin as the identity, so the grown model begins as the start.

    Returns the lineage the new checkpoint records: what the starting weights had already seen."""
    start = load_trained_model(path)
    theirs, ours = start.model.cfg.to_dict(), model.cfg.to_dict()
    differ = sorted(k for k, v in ours.items() if theirs.get(k) != v)
    grown = [k for k in differ if k in GROWABLE and not theirs[k]]
    grown += ["depth"] if "depth" in differ and _grows_depth(start.model.cfg, model.cfg) else []
    if sorted(grown) != differ:
        raise NwmError(f"--init {path}: its model differs from this run's in {sorted(set(differ) - set(grown))}")
    if start.representation_name != representation:
        raise NwmError(f"--init {path}: trained on representation {start.representation_name!r}, "
                       f"this run uses {representation!r}")
    new = model.load_state_dict(start.model.state_dict(), strict=not grown).missing_keys
    fresh = (*GROWABLE.values(), *(f"blocks.{i}" for i in range(start.model.cfg.depth, model.cfg.depth)))
    assert all(k.startswith(tuple(f"{part}." for part in fresh)) for k in new), new  # only grown parts start fresh
    seen = start.training
    return {"path": str(path), "sha256": checkpoint_sha256(Path(path)),
            **{k: seen.get(k) for k in ("recipe", "step", "samples_seen", "optimisation_seconds", "wall_seconds")},
            "init": seen.get("init")}


def _save(cfg, model, ema, optimiser, representation, data_summary, progress, loss, world_size,
          started_from=None, bf16=False) -> TrainedModel:
    save_state(cfg.state_base, model, ema, optimiser, progress)
    averaged = ema.copy_to(copy.deepcopy(model)).eval().requires_grad_(False)
    training = {
        "recipe": cfg.recipe, "arguments": cfg.record(), "data": data_summary, **progress,
        "representation_sha256": representation_sha256(cfg.representation),
        "samples_seen": progress["step"] * cfg.batch_size, "final_loss": loss,
        "ema": {"decay": cfg.ema_decay, "updates": ema.updates}, "world_size": world_size, "torch": torch.__version__,
        "bfloat16_autocast": bf16,  # what ran: `arguments.bf16` asks, the hardware decides (`bfloat16_autocast`)
        **({"init": started_from} if started_from else {}),
    }
    cameras = {name: d["fov_degrees"] for name, d in data_summary.items()}  # what each dataset was warped by
    trained = TrainedModel(averaged, representation, cfg.representation, dict(SERVING_DEFAULTS), training,
                           cameras=cameras)
    trained.save(cfg.out)
    return trained

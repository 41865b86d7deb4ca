"""`nwm train-ae`: train the built-in `ae` on synthetic frames plus real GNM trajectories.

Real and synthetic frames get equal weight in every batch, so neither domain dominates.
Held-out real trajectories and unseen synthetic worlds measure reconstruction PSNR, which is
recorded in the checkpoint's config together with the exact arguments and wall time.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from nwm_core.checkpoint import save_checkpoint
from nwm_core.data.gnm import read_gnm_trajectory
from nwm_core.data.splits import GO_STANFORD_HELD_OUT, GO_STANFORD_TRAIN, SERVING_SEED
from nwm_core.data.synth.generate import synthetic_trajectory
from nwm_core.errors import DataError
from nwm_core.representation.autoencoder import BUILTIN_WEIGHTS, AutoencoderRepresentation, ConvAutoencoder
from nwm_core.representation.base import Representation, centre_square, to_unit_tensor
from nwm_core.train.schedule import budget_progress, warmup_cosine_lr


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=BUILTIN_WEIGHTS, help="checkpoint path without suffix")
    parser.add_argument("--real", type=Path,
                        help="GNM dataset folder with the real trajectories (e.g. shared/data/go_stanford)")
    parser.add_argument("--real-train", nargs="*", default=list(GO_STANFORD_TRAIN),
                        help="real trajectories to train on")
    parser.add_argument("--real-eval", nargs="*", default=list(GO_STANFORD_HELD_OUT),
                        help="real trajectories held out for PSNR")
    parser.add_argument("--synthetic", type=int, default=30, help="synthetic training trajectories (100 steps each)")
    parser.add_argument("--channels", type=int, default=12, help="latent channels C")
    parser.add_argument("--width", type=int, default=32, help="base convolution width")
    parser.add_argument("--steps", type=int, default=3000, help="optimiser steps")
    parser.add_argument("--minutes", type=float, default=10.0,
                        help="wall-clock budget for the optimisation; the schedule ends early to fit it")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    parser.add_argument("--log", type=Path, help="JSONL log (default: <out>.train.jsonl)")


def reconstruction_psnr(representation: Representation, images: np.ndarray) -> float:
    """Mean per-frame PSNR (dB) of encode-decode against the representation's prepared input."""
    reference = centre_square(images, representation.image_size).astype(np.float64)
    decoded = np.concatenate(
        [representation.decode(representation.encode(images[i : i + 64])) for i in range(0, len(images), 64)]
    ).astype(np.float64)
    mse = np.maximum(((decoded - reference) ** 2).mean(axis=(1, 2, 3)), 1e-10)
    return float(np.mean(10 * np.log10(255.0**2 / mse)))


@torch.no_grad()
def latent_statistics(model: ConvAutoencoder, pools: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-channel mean and std of the raw latents, each pool weighted equally (as in training)."""
    moments = []
    for pool in pools:
        latents = torch.cat([model.encoder(pool[i : i + 256]) for i in range(0, len(pool), 256)]).double()
        moments.append((latents.mean(dim=(0, 2, 3)), (latents**2).mean(dim=(0, 2, 3))))
    mean = torch.stack([m for m, _ in moments]).mean(0)
    second = torch.stack([s for _, s in moments]).mean(0)
    return mean.float(), (second - mean**2).clamp_min(1e-12).sqrt().float()


def _real_frames(root: Path, names: list[str]) -> np.ndarray:
    frames = [read_gnm_trajectory(root / name).frames for name in names]
    if any(f is None for f in frames):
        raise DataError(f"{root}: real trajectories {names} must have frames")
    return np.concatenate(frames)


def _synthetic_frames(first_seed: int, count: int, steps: int = 100) -> np.ndarray:
    return np.concatenate([synthetic_trajectory(first_seed + i, steps).frames for i in range(count)])


def _batch(pools: list[torch.Tensor], size: int, generator: torch.Generator) -> torch.Tensor:
    """Equal share from each pool, random horizontal flips."""
    shares = [size // len(pools) + (i < size % len(pools)) for i in range(len(pools))]
    batch = torch.cat([pool[torch.randint(len(pool), (n,), generator=generator)] for pool, n in zip(pools, shares)])
    flip = torch.rand(len(batch), generator=generator) < 0.5
    batch[flip] = batch[flip].flip(-1)
    return batch


def run(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    generator = torch.Generator().manual_seed(args.seed)
    size = AutoencoderRepresentation.image_size
    synthetic = _synthetic_frames(args.seed * 10_000, args.synthetic)
    pools = [to_unit_tensor(centre_square(synthetic, size))]
    if args.real:
        pools.append(to_unit_tensor(centre_square(_real_frames(args.real, args.real_train), size)))
    model = ConvAutoencoder(args.channels, args.width)
    optimiser = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    # Progress is the larger of the step and the time fraction, so a slow (or shared) CPU
    # still gets a complete warmup + cosine schedule within --minutes.
    optimising_since, budget = time.perf_counter(), args.minutes * 60
    warmup = 0.05
    log_path = args.log or args.out.with_name(args.out.name + ".train.jsonl")
    log_path.parent.mkdir(parents=True, exist_ok=True)
    step, progress = 0, 0.0
    with open(log_path, "w") as log, tqdm(total=args.steps, desc="train-ae", unit="step") as bar:
        while progress < 1.0:
            lr = warmup_cosine_lr(progress, args.lr, warmup)
            for group in optimiser.param_groups:
                group["lr"] = lr
            images = _batch(pools, args.batch_size, generator)
            loss = torch.nn.functional.mse_loss(model(images), images)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            step += 1
            progress = budget_progress(step, args.steps, optimising_since, budget)
            bar.update()
            if step % 50 == 1 or progress >= 1.0:
                bar.set_postfix(mse=f"{loss.item():.5f}")
                record = {"step": step, "mse": loss.item(), "lr": lr,
                          "seconds": round(time.perf_counter() - started, 2)}
                log.write(json.dumps(record) + "\n")

    mean, std = latent_statistics(model.eval(), pools)
    representation = AutoencoderRepresentation(model, mean, std)
    metrics = {"psnr_synthetic_heldout": reconstruction_psnr(representation, _synthetic_frames(SERVING_SEED, 5))}
    if args.real and args.real_eval:
        metrics["psnr_real_heldout"] = reconstruction_psnr(representation, _real_frames(args.real, args.real_eval))
    wall = time.perf_counter() - started
    config = {
        "representation": "ae",
        "channels": args.channels,
        "width": args.width,
        "image_size": size,
        "latent_mean": mean.tolist(),
        "latent_std": std.tolist(),
        "training": {
            "arguments": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()
                          if not k.startswith("_") and k != "command"},
            "steps_done": step,
            "wall_seconds": round(wall, 1),
            "metrics": metrics,
        },
    }
    path = save_checkpoint(args.out, model, config)
    print(f"saved {path} ({path.stat().st_size / 1e6:.2f} MB) in {wall:.0f} s; "
          + ", ".join(f"{k} {v:.2f} dB" for k, v in metrics.items()))
    return 0

"""DDP under `torchrun`: gloo on CPU, nccl on GPU; a plain run is world size 1 and touches nothing."""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class World:
    rank: int = 0
    size: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def main(self) -> bool:
        return self.rank == 0

    def max(self, value: float) -> float:
        """The largest `value` over all ranks, so every rank takes the same stop decision."""
        if self.size == 1:
            return value
        tensor = torch.tensor([value], dtype=torch.float64, device=self.device)
        dist.all_reduce(tensor, op=dist.ReduceOp.MAX)
        return float(tensor.item())

    def barrier(self) -> None:
        """Wait for every rank: rank 0 saves the checkpoint after the last step while the others are done, and a
        rank that tore gloo down meanwhile aborted at exit now and then ("terminate called without an active
        exception", seen in CI)."""
        if self.size > 1:
            dist.barrier()

    def mean(self, value: float) -> float:
        if self.size == 1:
            return value
        tensor = torch.tensor([value], dtype=torch.float64, device=self.device)
        dist.all_reduce(tensor)
        return float(tensor.item()) / self.size


def init_world(device: str) -> World:
    """Join the torchrun process group if WORLD_SIZE > 1; each rank gets its own GPU when on CUDA."""
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size == 1:
        return World(device=torch.device(device))
    cuda = device.startswith("cuda")
    rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    if cuda:
        torch.cuda.set_device(local)
    dist.init_process_group("nccl" if cuda else "gloo")
    return World(rank, size, torch.device(f"cuda:{local}" if cuda else "cpu"))


def close_world(world: World) -> None:
    if world.size > 1:
        dist.destroy_process_group()

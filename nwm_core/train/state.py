"""Resume state: raw weights, EMA shadow and AdamW moments in one safetensors checkpoint.

The trained checkpoint (`TrainedModel.save`) holds only the EMA weights, which is what every
consumer loads; this file beside it (`<out>.resume`) holds what `--resume` needs to continue
exactly where training stopped.
"""

from __future__ import annotations

from pathlib import Path

import torch

from nwm_core.checkpoint import read_checkpoint, save_checkpoint
from nwm_core.errors import CheckpointError
from nwm_core.train.schedule import EMA

KIND = "nwm-train-state"


def resume_path(out: Path) -> Path:
    return out.with_name(out.name + ".resume")


def save_state(out: Path, model: torch.nn.Module, ema: EMA, optimiser: torch.optim.Optimizer, progress: dict) -> Path:
    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
    tensors |= {f"ema.{k}": v for k, v in ema.shadow.items()}
    for index, moments in optimiser.state_dict()["state"].items():
        tensors |= {f"adam.{index}.{k}": torch.as_tensor(v) for k, v in moments.items()}
    return save_checkpoint(resume_path(out), tensors, {"kind": KIND, "ema_updates": ema.updates, **progress})


def load_state(out: Path, model: torch.nn.Module, ema: EMA, optimiser: torch.optim.Optimizer) -> dict:
    """Restore model, EMA and optimiser in place; returns the progress dict (step, seconds, ...)."""
    tensors, config = read_checkpoint(resume_path(out))
    if config.get("kind") != KIND:
        raise CheckpointError(f"{resume_path(out)}: not a training state (kind={config.get('kind')!r})")
    def part(prefix):
        return {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
    try:
        model.load_state_dict(part("model."), strict=True)
    except RuntimeError as error:
        raise CheckpointError(f"{resume_path(out)}: does not fit this model: {str(error)[:300]}") from None
    ema.shadow, ema.updates = {k: v.float() for k, v in part("ema.").items()}, int(config["ema_updates"])
    moments: dict[int, dict] = {}
    for key, value in part("adam.").items():
        index, name = key.split(".", 1)
        moments.setdefault(int(index), {})[name] = value
    optimiser.load_state_dict({"state": moments, "param_groups": optimiser.state_dict()["param_groups"]})
    return {k: v for k, v in config.items() if k not in ("kind", "ema_updates")}

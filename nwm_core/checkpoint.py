"""The one way nwm saves and loads weights: `<name>.safetensors` + `<name>.json`.

Safetensors holds only tensors, so loading cannot run code (never `torch.load`). The JSON
sidecar carries the config needed to rebuild the module and the sha256 of the tensor file,
verified on every load, so a swapped or damaged file is caught before it is used. Loading
into a module checks every tensor name and shape against the freshly built module first,
so a config/weights mismatch is one clear error instead of a silent partial load.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from nwm_core.errors import CheckpointError

FORMAT = "nwm-checkpoint/1"


def checkpoint_paths(path: str | Path) -> tuple[Path, Path]:
    """(tensors, config) paths of a checkpoint given as `<name>`, `<name>.safetensors` or `<name>.json`."""
    path = Path(path)
    base = path.with_suffix("") if path.suffix in (".safetensors", ".json") else path
    return base.with_name(base.name + ".safetensors"), base.with_name(base.name + ".json")


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as file:
        for block in iter(lambda: file.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def save_checkpoint(path: str | Path, weights: torch.nn.Module | dict[str, torch.Tensor], config: dict) -> Path:
    """Write the tensors and the sidecar (config, sha256, tensor shapes); returns the tensor path.

    Both are written beside their targets first and renamed over them only once complete, so a run
    killed while saving keeps the checkpoint (or resume state) it had before.
    """
    state = weights.state_dict() if isinstance(weights, torch.nn.Module) else weights
    state = {name: tensor.detach().cpu().contiguous() for name, tensor in state.items()}
    tensors_path, config_path = checkpoint_paths(path)
    tensors_path.parent.mkdir(parents=True, exist_ok=True)
    partial_tensors, partial_config = (p.with_name(p.name + ".partial") for p in (tensors_path, config_path))
    try:
        save_file(state, str(partial_tensors))
        sidecar = {
            "format": FORMAT,
            "sha256": _sha256(partial_tensors),
            "tensors": {name: list(tensor.shape) for name, tensor in sorted(state.items())},
            "config": config,
        }
        partial_config.write_text(json.dumps(sidecar, indent=2) + "\n")
        partial_tensors.replace(tensors_path)
        partial_config.replace(config_path)
    finally:
        partial_tensors.unlink(missing_ok=True)
        partial_config.unlink(missing_ok=True)
    return tensors_path


def read_checkpoint(path: str | Path) -> tuple[dict[str, torch.Tensor], dict]:
    """(state_dict, config) after checking the sidecar, the sha256 and the safetensors format."""
    tensors_path, config_path = checkpoint_paths(path)
    for required in (tensors_path, config_path):
        if not required.is_file():
            raise CheckpointError(f"{required}: checkpoint file not found "
                                  "(a checkpoint is <name>.safetensors + <name>.json)")
    try:
        sidecar = json.loads(config_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise CheckpointError(f"{config_path}: not valid JSON: {error}") from None
    if not isinstance(sidecar, dict) or sidecar.get("format") != FORMAT or "sha256" not in sidecar:
        raise CheckpointError(f"{config_path}: not an nwm checkpoint sidecar (expected format '{FORMAT}' and a sha256)")
    actual = _sha256(tensors_path)
    if actual != sidecar["sha256"]:
        raise CheckpointError(f"{tensors_path}: sha256 {actual[:12]}... does not match {config_path.name} "
                              f"({sidecar['sha256'][:12]}...); the file was changed or damaged")
    try:
        state = load_file(str(tensors_path))
    except (SafetensorError, OSError, ValueError) as error:
        raise CheckpointError(f"{tensors_path}: not a safetensors file ({error}); "
                              "nwm never loads pickled weights") from None
    return state, sidecar.get("config", {})


def load_into(module: torch.nn.Module, path: str | Path) -> dict:
    """Load a checkpoint into `module` after matching every tensor name and shape; returns its config."""
    state, config = read_checkpoint(path)
    expected = {name: tuple(tensor.shape) for name, tensor in module.state_dict().items()}
    found = {name: tuple(tensor.shape) for name, tensor in state.items()}
    problems = [f"missing {name} {shape}" for name, shape in expected.items() if name not in found]
    problems += [f"unexpected {name} {shape}" for name, shape in found.items() if name not in expected]
    problems += [
        f"{name} has shape {found[name]}, module expects {shape}"
        for name, shape in expected.items()
        if name in found and found[name] != shape
    ]
    if problems:
        shown = "; ".join(problems[:5]) + (f"; and {len(problems) - 5} more" if len(problems) > 5 else "")
        raise CheckpointError(f"{checkpoint_paths(path)[0]}: does not fit {type(module).__name__}: {shown}")
    module.load_state_dict(state, strict=True)
    return config

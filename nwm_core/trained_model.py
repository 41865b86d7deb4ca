"""A trained world model as one unit: weights, ModelConfig, representation and serving defaults.

Training writes it, and the node, the demo, evaluation and planning read it, so they agree
on what a checkpoint holds. On disk it is an ordinary nwm checkpoint (safetensors + JSON
sidecar, sha256-verified); the sidecar's config is

    {"kind": "nwm-world-model", "model": ModelConfig.to_dict(), "representation": "ae",
     "serving": {"history_frames": 8, "euler_steps": 8, "action_prior": "go_stanford", "hide_unseen": false},
     "training": {...recipe, data, wall time...},
     "cameras": {"synthetic": [73.7398], "go2": [101.5], ...}}

`cameras` records, per training dataset, the fields of view across the latents its samples were warped by
(the camera model, `HistoryCache.fov_degrees`); checkpoints from before it have none, and were trained with
`ModelConfig.fov_degrees` for every dataset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path


from nwm_core.checkpoint import checkpoint_paths, load_into, read_checkpoint, save_checkpoint
from nwm_core.errors import CheckpointError, NwmError
from nwm_core.model import ModelConfig, WorldModel
from nwm_core.model.precision import inference_copy, resolve_dtype
from nwm_core.representation import Representation, load_representation

KIND = "nwm-world-model"
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_CHECKPOINT = WEIGHTS_DIR / "world_model.safetensors"
# hide_unseen: predictions show the latents' mean where the action's turn brings new view in (`flow`);
# checkpoints from before it existed predicted those columns
SERVING_DEFAULTS = {"history_frames": 8, "euler_steps": 8, "action_prior": "go_stanford", "hide_unseen": False}


@dataclass
class TrainedModel:
    model: WorldModel
    representation: Representation
    representation_name: str
    serving: dict = field(default_factory=lambda: dict(SERVING_DEFAULTS))
    training: dict = field(default_factory=dict)
    source: str = ""
    cameras: dict[str, list[float]] = field(default_factory=dict)  # dataset -> fields of view trained on (degrees)

    def __post_init__(self) -> None:
        self.serving = {**SERVING_DEFAULTS, **self.serving}  # a setting the checkpoint predates keeps its default
        self.cameras = check_cameras(self.cameras)

    def in_dtype(self, dtype: str) -> TrainedModel:
        """This model for inference in 'float32', 'bfloat16' or 'auto' (`model.precision.resolve_dtype`);
        itself when nothing changes. Evaluation and benchmarks use it to measure what the node serves."""
        cast = inference_copy(self.model, resolve_dtype(dtype, self.model.embed.weight.device))
        return self if cast is self.model else replace(self, model=cast)

    def save(self, path: str | Path) -> Path:
        config = {"kind": KIND, "model": self.model.cfg.to_dict(), "representation": self.representation_name,
                  "serving": self.serving, "training": self.training, "cameras": self.cameras}
        return save_checkpoint(path, self.model, config)


def check_cameras(cameras: object) -> dict[str, list[float]]:
    """`cameras` as {dataset: [degrees, ...]}, each in (0, 180); a CheckpointError names what is wrong."""
    if not isinstance(cameras, dict):
        raise CheckpointError(f"cameras must map datasets to fields of view, got {type(cameras).__name__}")
    checked = {}
    for name, values in cameras.items():
        if not isinstance(values, list) or not values or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and 0 < v < 180
                for v in values):
            raise CheckpointError(f"cameras[{name!r}] = {values!r}: need a list of degrees in (0, 180)")
        checked[str(name)] = [float(v) for v in values]
    return checked


def _resolve_representation(name: str, checkpoint: Path) -> str:
    """A representation path stored relative to the checkpoint resolves beside it; names stay names."""
    beside = checkpoint.parent / name
    return str(beside) if not name.isidentifier() and checkpoint_paths(beside)[1].is_file() else name


def load_trained_model(path: str | Path | None = None, device: str = "cpu") -> TrainedModel:
    """The checkpoint at `path`, or the embedded default; every tensor is checked against the config."""
    path = Path(path) if path else DEFAULT_CHECKPOINT
    _, config = read_checkpoint(path)
    if config.get("kind") != KIND:
        raise CheckpointError(f"{path}: not a world-model checkpoint (kind={config.get('kind')!r}, expected {KIND!r})")
    try:
        cfg = ModelConfig.from_dict(config["model"])
        representation = load_representation(_resolve_representation(config["representation"], path))
    except KeyError as missing:
        raise CheckpointError(f"{path}: config lacks {missing}") from None
    except NwmError as error:
        raise CheckpointError(f"{path}: {error}") from None
    if representation.channels != cfg.latent_channels:
        raise CheckpointError(f"{path}: representation {config['representation']!r} has {representation.channels} "
                              f"channels, the model expects {cfg.latent_channels}")
    try:
        cameras = check_cameras(config.get("cameras", {}))
    except CheckpointError as error:
        raise CheckpointError(f"{path}: {error}") from None
    model = WorldModel(cfg)
    load_into(model, path)
    model.to(device).eval().requires_grad_(False)
    return TrainedModel(model, representation, config["representation"], config.get("serving", {}),
                        config.get("training", {}), str(path), cameras)


def describe(trained: TrainedModel) -> str:
    cfg = trained.model.cfg
    params = sum(p.numel() for p in trained.model.parameters())
    return (f"{cfg.mixer} {cfg.depth}x{cfg.width} ({params / 1e6:.2f}M params) on '{trained.representation_name}' "
            f"({cfg.latent_channels}x{cfg.grid}x{cfg.grid} latents) from {trained.source or 'memory'}")


__all__ = ["DEFAULT_CHECKPOINT", "TrainedModel", "describe", "load_trained_model"]

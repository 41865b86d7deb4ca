"""ModelConfig: every size and schedule choice, as a plain JSON-able dataclass.

Checkpoints store `to_dict()` as JSON; `from_dict` refuses unknown keys so a checkpoint
from a different model family fails loudly instead of loading half its weights.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from nwm_core.errors import NwmError

MIXERS = ("global_softmax", "cached_linear", "balanced_gdn")
ANCHORS = ("last", "yaw_warp")
PREDICTIONS = ("latent", "warp_residual")

# name -> sizes; the paper preset is CDiT-B/2 plus RAE's wide DDT head.
PRESETS: dict[str, dict] = {
    "paper": dict(width=768, depth=12, heads=12, context_depth=4, head_width=2048, head_depth=2, head_heads=16,
                  fourier_features=256),
    "small": dict(width=256, depth=8, heads=8, context_depth=2, head_width=512, head_depth=2, head_heads=8),
    "tiny": dict(width=128, depth=4, heads=4, context_depth=1, head_width=192, head_depth=1, head_heads=4),
}


@dataclass(frozen=True)
class ModelConfig:
    latent_channels: int = 48
    mixer: str = "cached_linear"
    width: int = 128
    depth: int = 4
    heads: int = 4
    context_depth: int = 1  # condition-free per-frame blocks over each history frame
    head_width: int = 192  # DDT head
    head_depth: int = 1
    head_heads: int = 4
    mlp_ratio: float = 4.0
    grid: int = 16  # tokens per side of a latent
    window: int = 8  # W / SWA tile size
    fourier_features: int = 64  # Gaussian Fourier frequencies per scalar condition
    fourier_scale: float = 1.0
    anchor: str = "last"  # "last": the last frame's embedding; "yaw_warp": it turned by the action's dtheta
    prediction: str = "latent"  # what the flow generates: the latent, or its residual from the turned last frame
    fov_degrees: float = 73.74  # horizontal field of view of a latent (the synthetic camera's 96-px crop)
    anchor_ranges: tuple[float, ...] = ()  # metres: the anchor also warped by the whole action, points this far
    repa_dim: int = 0  # iREPA projection width; 0 = no iREPA branch
    repa_block: int | None = None  # target block whose output iREPA aligns; None = depth // 2

    def __post_init__(self):
        if self.mixer not in MIXERS:
            raise NwmError(f"ModelConfig.mixer must be one of {MIXERS}, got {self.mixer!r}")
        if self.anchor not in ANCHORS:
            raise NwmError(f"ModelConfig.anchor must be one of {ANCHORS}, got {self.anchor!r}")
        if self.prediction not in PREDICTIONS:
            raise NwmError(f"ModelConfig.prediction must be one of {PREDICTIONS}, got {self.prediction!r}")
        object.__setattr__(self, "anchor_ranges", tuple(float(r) for r in self.anchor_ranges))  # JSON gives a list
        if self.anchor_ranges and (self.anchor != "yaw_warp" or min(self.anchor_ranges) <= 0):
            raise NwmError(f"ModelConfig.anchor_ranges must be positive metres over anchor='yaw_warp', got "
                           f"{self.anchor_ranges} with anchor={self.anchor!r}")
        if not 0 < self.fov_degrees < 180:
            raise NwmError(f"ModelConfig.fov_degrees must be in (0, 180), got {self.fov_degrees}")
        if self.mixer == "balanced_gdn" and self.depth % 4:
            raise NwmError(f"balanced_gdn needs depth in groups of 4, got depth={self.depth}")
        for name, width, heads in (("width", self.width, self.heads), ("head_width", self.head_width, self.head_heads)):
            if width % heads or (width // heads) % 4:
                raise NwmError(f"ModelConfig.{name}={width} must split into {heads} heads of a multiple of 4")
        if self.grid % self.window:
            raise NwmError(f"ModelConfig.grid={self.grid} must be a multiple of window={self.window}")

    @property
    def tokens(self) -> int:
        return self.grid * self.grid

    def schedule(self) -> list[tuple[str, str | None]]:
        """(self-mixer, cross-mixer) per target block; cross None = history joins the self-attention."""
        if self.mixer == "global_softmax":
            return [("joint", None)] * self.depth
        if self.mixer == "cached_linear":
            return [("W" if i % 2 == 0 else "SWA", "L") for i in range(self.depth)]
        groups = self.depth // 4
        return [
            pair
            for j in range(groups)
            for pair in zip(("GDN", "W", "W", "full" if j == groups - 1 else "SWA"), ("L", "L", "L", "SWA"))
        ]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> ModelConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise NwmError(f"unknown ModelConfig keys {unknown}; known keys are {sorted(known)}")
        return cls(**data)

    @classmethod
    def preset(cls, name: str, mixer: str = "cached_linear", latent_channels: int = 48, **overrides) -> ModelConfig:
        if name not in PRESETS:
            raise NwmError(f"unknown model preset {name!r}; choose one of {sorted(PRESETS)}")
        return cls(mixer=mixer, latent_channels=latent_channels, **{**PRESETS[name], **overrides})

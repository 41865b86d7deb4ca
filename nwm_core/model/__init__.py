"""The CDiT world model: `WorldModel(cfg)` with one of three history mixers."""

from nwm_core.model.config import MIXERS, PRESETS, ModelConfig
from nwm_core.model.world import WorldModel

__all__ = ["MIXERS", "PRESETS", "ModelConfig", "WorldModel"]

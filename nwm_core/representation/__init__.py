"""Frozen visual representations: camera frames <-> normalised C x 16 x 16 latents."""

from nwm_core.representation.base import Representation
from nwm_core.representation.registry import load_representation

__all__ = ["Representation", "load_representation"]

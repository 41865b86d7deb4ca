"""Representations by name or path: `pixel`, `ae`, an `ae` checkpoint, or a local pretrained-encoder folder."""

from __future__ import annotations

from pathlib import Path

from nwm_core.errors import CheckpointError
from nwm_core.representation.autoencoder import load_autoencoder
from nwm_core.representation.base import Representation
from nwm_core.representation.pixel import PixelRepresentation

BUILTIN = {"pixel": PixelRepresentation, "ae": load_autoencoder}


def load_representation(name_or_path: str | Path) -> Representation:
    """A built-in name, an `ae` checkpoint (`<name>[.safetensors|.json]`) or a DINOv2 / V-JEPA 2 folder."""
    if str(name_or_path) in BUILTIN:
        return BUILTIN[str(name_or_path)]()
    path = Path(name_or_path)
    if path.is_dir():
        from nwm_core.representation.pretrained import load_pretrained  # needs the optional `transformers`

        return load_pretrained(path)
    if path.suffix in (".safetensors", ".json") or path.with_name(path.name + ".json").is_file():
        return load_autoencoder(path)
    raise CheckpointError(
        f"unknown representation '{name_or_path}': use {', '.join(BUILTIN)}, an ae checkpoint path, "
        "or a local DINOv2 / V-JEPA 2 folder"
    )

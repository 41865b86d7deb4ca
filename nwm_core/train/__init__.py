"""`nwm train`: flow-matching training of the world model on pre-encoded latents (single process or DDP)."""

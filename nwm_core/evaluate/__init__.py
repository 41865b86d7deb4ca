"""`nwm eval`: Direct@h / Rollout@h image and latent metrics, baselines, conditioning diagnostics, reports."""

"""The evaluation application: `nwm eval` (Direct@h / Rollout@h metrics, baselines, diagnostics, reports),
`nwm plan-eval` (`plan.py`), `nwm action-eval`, `nwm probe`, `nwm nav-eval`, and the serving tuning
that `nwm train` ends with (`serving.py`)."""

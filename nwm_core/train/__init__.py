"""The training application: `nwm train` (flow matching on pre-encoded latents, single process or DDP),
`nwm train-ae` (the built-in `ae`, `ae.py`) and `nwm data synth` (synthetic datasets, `data_cli.py`)."""

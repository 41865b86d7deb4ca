"""`nwm bench`: cost measurements of the model's serving paths (one module per benchmark)."""

"""`nwm sim` and `nwm nav-eval`'s robot: a unicycle in a synthetic world, navigation tasks, plan following."""

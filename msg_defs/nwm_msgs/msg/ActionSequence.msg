# One candidate: consecutive relative steps, each in the frame reached by the step before it.
PlanarAction[] steps
float32 step_dt  # seconds per step (0.25 s at the model's 4 Hz)

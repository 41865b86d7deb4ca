# A relative planar motion in the robot frame of the last history frame (REP 103: x forward, y left).
float32 dx      # metres
float32 dy      # metres
float32 dtheta  # radians, counter-clockwise

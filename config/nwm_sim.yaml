# Example parameters for nwm_sim (installed to share/nwm/config/nwm_sim.yaml).
#   nwm_sim --ros-args --params-file config/nwm_sim.yaml
# Every value here is the default (start_pose and goal_pose are unset: the task drawn for world_seed;
# set them as [x, y, yaw]). Keyed `/**/nwm_sim`, so it applies in any namespace.
/**/nwm_sim:
  ros__parameters:
    world_seed: 940000        # synthetic world and task; nav-eval's held-out worlds start at 940000
    min_goal_m: 2.0
    max_goal_m: 6.0
    camera_width: 128
    camera_height: 96
    camera_rate_hz: 10.0
    odom_rate_hz: 20.0
    scan_rate_hz: 10.0
    scan_beams: 360           # over the full turn from -pi (behind), counter-clockwise
    scan_range_min: 0.05
    scan_range_max: 8.0
    scan_frame_id: "base_scan"  # the sensor sits at base_link's origin
    physics_rate_hz: 50.0     # at least the other rates
    max_linear_speed: 1.0
    max_angular_speed: 1.5
    robot_radius: 0.3
    cmd_vel_timeout_s: 0.5    # stop when no cmd_vel came for this long; 0 = hold the last one
    publish_clock: false

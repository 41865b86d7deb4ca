# Example parameters for nwm_node (installed to share/nwm/config/nwm_node.yaml).
#   nwm_node --ros-args --params-file config/nwm_node.yaml
#   ros2 run nwm nwm_node --ros-args --params-file $(ros2 pkg prefix nwm)/share/nwm/config/nwm_node.yaml
# Every value here is the default; ranges and meanings are in docs/parameters.md
# (or `ros2 param describe /nwm_node <name>`). Keyed `/**/nwm_node`, so it applies in any namespace
# (`-r __ns:=/robot2`); a key without the wildcard matches only the root namespace.
/**/nwm_node:
  ros__parameters:
    # read-only: fixed for the life of the process
    checkpoint: ""            # .safetensors with its .json; empty = the embedded default model
    device: "cpu"             # torch device, e.g. cpu or cuda:0
    image_topic_type: "both"  # raw (image), compressed (image/compressed) or both
    autostart: true           # false: stay unconfigured until a lifecycle manager (Nav2) configures it
    plan_action_name: "~/plan_trajectory"  # the action's name (rclpy applies no -r remap to actions)
    route_action_name: "~/follow_route"    # the FollowRoute action's name
    # read at configure: may be set only while the node is unconfigured
    history_frames: 0         # 0 = the checkpoint's serving default
    dtype: "auto"             # auto (bfloat16 on AMX / AVX512-BF16 CPUs and bf16 GPUs, else float32), float32, bfloat16
    compile_candidates: [120]  # counts compiled in the background (the planner's first); [0] = never
    scan_topic: ""            # sensor_msgs/LaserScan whose returns plans keep clear of (e.g. scan); empty = off
    # apply at once when set at run time (ros2 param set /nwm_node <name> <value>)
    sample_rate_hz: 4.0       # rate at which camera frames enter the history (the model's 4 Hz)
    unseen_columns: "serving" # new view a turn brings in: predicted, hidden (grey) or serving (the checkpoint's choice)
    euler_steps: 0            # default for requests that give 0; 0 = the checkpoint's serving default
    compile_wait_s: 180.0     # activation waits this long for the planner's 120 to compile; 0 = serve eagerly at once
    max_candidates: 256
    max_steps: 16
    max_iterations: 100
    plan_motion_prior_weight: 0.0  # CEM's prior on keeping the current motion (0 = goal score alone)
    goal_score: "cosine"      # what CEM ranks candidates by: cosine (pooled latent cosine) or learned (goal distance)
    robot_radius: 0.3         # footprint radius swept along each candidate, checked against the scan (m)
    safety_margin: 0.1        # extra distance kept from every scan return (m)
    scan_timeout_s: 0.5       # a scan further than this from the newest frame is not used (the plan says so)
    camera_info_topic: ""     # sensor_msgs/CameraInfo whose K sets the field of view; empty = camera_info beside image
    camera_fov_degrees: 0.0   # field of view across the image width until a CameraInfo arrives; 0 = the model's camera
    route_replan_period_s: 1.0  # a followed route re-plans toward its subgoal this often
    route_window_back: 0      # route nodes behind / ahead of the last one a view is compared with (see docs)
    route_window_ahead: 3
    route_lookahead: 1        # the subgoal: this many nodes past the nearest one
    route_lost_score: 0.0     # a view scoring worse than this against every window node is lost; 0 = the score's default
    route_lost_views: 8       # this many such views in a row and the route stops as lost
    route_arrival_score: 0.0  # the goal node is reached at this score; 0 = the goal score's calibrated threshold
    route_scan_arrival_m: 0.25   # a route with scans (scan_topic set) arrives this close to the goal node by scan matching
    route_scan_arrival_deg: 15.0 # and within this of its heading
    route_scan_fitness: 0.7      # the share of live returns a scan match must pair to hold (arrival, docking)
    route_scan_relocalise: true  # match each scan to the nearest node's to hold dead reckoning to the route
    route_rejoin_m: 0.75         # held this far off the taught path by those matches, plan back by metres; 0 = off
    route_rejoin_deg: 90.0       # or held facing this far from the route's heading (degrees); 180 = never
    max_image_bytes: 8388608
    base_frame: "base_link"   # odometry child_frame_id must match; frame of plans made without odometry
    predicted_frame_id: ""    # frame id of predicted images and their CameraInfo; empty = the camera's frame id
    hardware_id: "nwm"        # hardware_id of the /diagnostics status "<node's full name>: world model"
    zero_stamp: "reject"      # inputs stamped 0: reject (counted) or receive_time
    time_jump_threshold_s: 1.0
    diagnostics_period_s: 1.0
    rate_window_s: 5.0
    stale_warn_s: 1.0
    stale_error_s: 5.0

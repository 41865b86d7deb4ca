# Example parameters for nwm_follower (installed to share/nwm/config/nwm_follower.yaml).
#   nwm_follower --ros-args --params-file config/nwm_follower.yaml
# Every value here is the default. Keyed `/**/nwm_follower`, so it applies in any namespace; the relative
# names below then resolve in that namespace too (/robot2/nwm_node/plan_trajectory).
/**/nwm_follower:
  ros__parameters:
    goal_topic: "nwm_sim/goal_image"       # latched goal view
    plan_action: "nwm_node/plan_trajectory"
    image_topic: "image"
    checkpoint: ""            # nwm_node's checkpoint: its encoder decides arrival
    replan_period_s: 1.0
    execute_steps: 4
    control_rate_hz: 20.0
    num_candidates: 0         # 0 = nwm_node's default
    top_k: 0
    iterations: 0
    euler_steps: 0
    goal_score: "cosine"      # nwm_node's goal_score: cosine or learned
    stop_threshold: 0.0       # 0 = the score's calibrated threshold; negative never arrives
    route_folder: ""          # a taught route to repeat via route_action; empty = drive to goal_topic's image
    route_action: "nwm_node/follow_route"
    route_start_node: -1      # -1 = localise among all nodes
    route_goal_node: -1       # -1 = the route's last node

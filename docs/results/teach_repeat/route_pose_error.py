"""Probe (issue 38): how far from the robot is the tracker's route pose, by dead reckoning alone and held by scans?

Replays the 4 Hz poses of logged route repeats (an `episodes.jsonl` of `nwm nav-eval --task route`) through two
`RouteTracker`s started at node 0: one with the route's taught scans and the simulated scan at each pose (each
scan matched to the nearest node's, `TrackerConfig.relocalise`), one without. The view does not move the route
pose, so the views are blank. Printed: the position and heading error of `route_pose` against the true pose
over all frames. The repeats used for docs/results.md were the 20 tuning routes with true views:

    nwm nav-eval --task route --split tuning --episodes 20 --methods cem --predictions truth --scan --out /tmp/tuning
    .venv/bin/python docs/results/teach_repeat/route_pose_error.py /tmp/tuning/episodes.jsonl
"""

import json
import sys

import numpy as np
import torch

from nwm_core.data.trajectory import relative_pose
from nwm_core.evaluate.navigation import NavSettings
from nwm_core.planning.scoring import goal_distance
from nwm_core.route.teach import simulated_scan_points, teach_route
from nwm_core.route.tracker import RouteTracker, TrackerConfig
from nwm_core.sim.tasks import route_task

records = [json.loads(line) for line in open(sys.argv[1])]
errors = {"held by scans": [], "dead reckoning alone": []}
for record in records:
    world, task = route_task(record["seed"])
    route = teach_route(world, task, NavSettings().camera, "none")
    poses = np.array(record["poses"])[1:len(record["localised"]) + 1]  # the frames the tracker saw
    views = torch.zeros(len(route), 4, 16, 16)
    for name, scans in (("held by scans", route.scans), ("dead reckoning alone", None)):
        tracker = RouteTracker(views, goal_distance, TrackerConfig(relocalise=scans is not None), start=0,
                               node_poses=route.poses, node_scans=scans)
        for pose in poses:
            tracker.update(views[0], pose, None if scans is None else simulated_scan_points(world, pose))
            error = relative_pose(tracker.route_pose, pose)
            errors[name].append((np.hypot(*error[:2]), np.degrees(abs(error[2]))))
for name, rows in errors.items():
    rows = np.array(rows)
    print(f"{name}: {len(rows)} frames of {len(records)} repeats; position error median {np.median(rows[:, 0]):.3f} m, "
          f"90th percentile {np.percentile(rows[:, 0], 90):.3f} m, max {rows[:, 0].max():.2f} m; heading median "
          f"{np.median(rows[:, 1]):.1f} deg, 90th percentile {np.percentile(rows[:, 1], 90):.1f} deg")

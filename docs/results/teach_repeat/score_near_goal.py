"""Probe (issue 38): can the view score tell the final node's success region from the poses around it?

For each of the first N tuning routes (seeds 950000+, `route_task`, taught by the oracle), true views are
rendered at offsets from the final node's pose: lateral 0-1 m either side, 0-1 m behind, yaw 0-30 degrees
either way (the success region is 0.5 m and 30 degrees). Each is scored against the node's frame by the pooled
1 - cos at several poolings and, for comparison, by 1 - the normalised correlation of grey pixels. Printed: the
probability that a pose inside the region scores lower than one outside (AUC, mean over routes), also with the
yaw limited to 0 and 10 degrees, and the share of poses that meet the cosine's 0.04 arrival threshold.

    .venv/bin/python docs/results/teach_repeat/score_near_goal.py 20
"""

import sys

import numpy as np
import torch
import torch.nn.functional as F

from nwm_core.data.synth.render import Camera
from nwm_core.data.trajectory import compose_pose
from nwm_core.planning.cem import pooled_goal_distance
from nwm_core.route.teach import teach_route
from nwm_core.sim.robot import SimRobot
from nwm_core.sim.tasks import route_task
from nwm_core.trained_model import load_trained_model

torch.set_num_threads(1)
trained, camera = load_trained_model(), Camera(width=128, height=96)
offsets = np.array([(lon, side * lat, turn * np.radians(yaw))
                    for lat in (0, 0.25, 0.5, 0.75, 1.0) for lon in (0, -0.25, -0.5, -1.0) for yaw in (0, 10, 20, 30)
                    for side in ((1,) if lat == 0 else (1, -1)) for turn in ((1,) if yaw == 0 else (1, -1))])
metres, degrees = np.hypot(offsets[:, 0], offsets[:, 1]), np.degrees(np.abs(offsets[:, 2]))
POOLS = {"token-wise": (1,), "2x2": (2,), "4x4": (4,), "8x8": (8,), "whole grid": (16,), "4x4 + 8x8 (CEM's)": (4, 8)}


def pixels(images: np.ndarray, size=(12, 16)) -> torch.Tensor:
    grey = F.adaptive_avg_pool2d(torch.tensor(images).float().mean(-1)[:, None], size).flatten(1)
    grey = grey - grey.mean(1, keepdim=True)
    return grey / grey.norm(dim=1, keepdim=True)


scores = {name: [] for name in [*POOLS, "grey pixels 12x16"]}
for seed in range(950_000, 950_000 + int(sys.argv[1])):
    world, task = route_task(seed)
    route = teach_route(world, task, camera, trained.representation_name)
    robot = SimRobot(world, route.poses[-1], camera=camera)
    images = robot.renderer.render(compose_pose(route.poses[-1], offsets))
    with torch.inference_mode():
        latents = torch.cat([trained.representation.encode(images[i:i + 64]) for i in range(0, len(images), 64)])
        goal = trained.representation.encode(route.frames[-1][None])[0]
        for name, pools in POOLS.items():
            scores[name].append(pooled_goal_distance(latents, goal, pools).numpy())
    scores["grey pixels 12x16"].append((1 - pixels(images) @ pixels(route.frames[-1][None]).T)[:, 0].numpy())


def auc(values: np.ndarray, yaw_limit: float) -> float:
    keep = degrees <= yaw_limit + 1e-6
    inside = keep & (metres <= 0.5) & (degrees <= 30)
    return float(np.mean([(v[inside][:, None] < v[keep & ~inside][None]).mean() for v in values]))


print("| score | AUC, yaw up to 30 deg | up to 10 deg | 0 deg |\n|---|---:|---:|---:|")
for name, values in scores.items():
    values = np.array(values)
    print(f"| {name} | {auc(values, 30):.2f} | {auc(values, 10):.2f} | {auc(values, 0):.2f} |")
cem = np.array(scores["4x4 + 8x8 (CEM's)"])
near, side = (metres <= 0.5) & (degrees <= 10), (np.abs(offsets[:, 1]) >= 0.75) & (offsets[:, 0] == 0) & (degrees == 0)
print(f"\nat the 0.04 threshold: {(cem[:, near] <= 0.04).mean():.2f} of the poses within 0.5 m and 10 deg arrive, "
      f"{(cem[:, side] <= 0.04).mean():.2f} of those 0.75-1 m to the side with the node's heading")

"""Probe (issue 37): 1 and 2 m before each tuning goal on its shortest path, with the grid's headings aligned to the
goal's (its own and 15 and 30 degrees either side: a best case no robot has), does the best true view of a 0.35 m
position grid find the goal? The pooled cosine against the raw pixels', the decoded latents' and the latents' squared
errors.

    cd docs/results/goal_score/probes && ../../../../.venv/bin/python view_search_aligned.py 20 >view_search_aligned.log
"""
import sys, json
import numpy as np, torch
from nwm_core.data.splits import NAV_TUNING_SEED
from nwm_core.data.synth.paths import free_points
from nwm_core.data.synth.render import Camera, Renderer
from nwm_core.data.trajectory import wrap_angle
from nwm_core.evaluate.goal_score import path_views
from nwm_core.planning.cem import PlanConfig, goal_scorer
from nwm_core.representation import load_representation
from nwm_core.sim.robot import ROBOT_RADIUS
from nwm_core.sim.tasks import navigation_task
torch.set_num_threads(1)
rep = load_representation("ae")
cos = goal_scorer(PlanConfig(goal_score="cosine"))
STEP, HEAD = 0.35, 12
out = []
for seed in range(NAV_TUNING_SEED, NAV_TUNING_SEED + int(sys.argv[1])):
    world, task = navigation_task(seed)
    r = Renderer(world, Camera())
    gi = r.render(task.goal[None])
    g = rep.encode(gi)[0]
    gd = rep.decode(g[None]).astype(np.float32)
    poses_along, remaining = path_views(task.waypoints, 0.25)
    for before in (1.0, 2.0):
        if remaining[0] < before: continue
        here = poses_along[np.argmin(np.abs(remaining - before))]
        reach = before + 1.0
        xs = np.arange(-reach, reach + 1e-9, STEP)
        P = np.stack(np.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2) + here[:2]
        P = P[np.linalg.norm(P - here[:2], axis=1) <= reach]
        P = P[free_points(world, P, ROBOT_RADIUS)]
        yaws = task.goal[2] + np.radians([-30, -15, 0, 15, 30])  # best case: headings aligned with the goal
        poses = np.array([[p[0], p[1], y] for p in P for y in yaws])
        imgs = np.concatenate([r.render(poses[i:i + 256]) for i in range(0, len(poses), 256)])
        lat = torch.cat([rep.encode(imgs[i:i + 256]) for i in range(0, len(imgs), 256)])
        dec = np.concatenate([rep.decode(lat[i:i + 256]) for i in range(0, len(lat), 256)]).astype(np.float32)
        s = {"cosine": cos(lat, g).float().numpy(),
             "pixel": ((imgs.astype(np.float32) - gi.astype(np.float32)) ** 2).mean((1, 2, 3)),
             "decoded": ((dec - gd) ** 2).mean((1, 2, 3)),
             "latent_mse": ((lat - g[None]) ** 2).mean((1, 2, 3)).numpy()}
        row = {"seed": seed, "before": before, "here_err": round(float(np.linalg.norm(here[:2] - task.goal[:2])), 2)}
        for name, v in s.items():
            i = int(np.argmin(v))
            row[name] = (round(float(np.linalg.norm(poses[i, :2] - task.goal[:2])), 2),
                         round(float(np.degrees(abs(wrap_angle(poses[i, 2] - task.goal[2]))))))
        print(json.dumps(row), flush=True)
        out.append(row)
for before in (1.0, 2.0):
    rows = [o for o in out if o["before"] == before]
    for name in ("cosine", "pixel", "decoded", "latent_mse"):
        e = np.array([o[name][0] for o in rows]); y = np.array([o[name][1] for o in rows])
        print(before, name, len(rows), "median err", np.median(e),
              "within 0.5 m & 30 deg", np.mean((e <= 0.5) & (y <= 30)))

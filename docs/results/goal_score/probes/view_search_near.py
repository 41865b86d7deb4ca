"""Probe (issue 37): 1, 2 and 3 m before each tuning goal on its shortest path, does the best true view of a pose grid
(free positions within 1 m more than that, 0.35 m apart, 12 headings 30 degrees apart) find the goal? `floor`: the
grid position nearest the goal.

    cd docs/results/goal_score/probes && ../../../../.venv/bin/python view_search_near.py 20 > view_search_near.log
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
def tokencos(lat, goal):
    a = torch.nn.functional.normalize(lat.flatten(2), dim=1); b = torch.nn.functional.normalize(goal.flatten(1), dim=0)
    return 1 - (a * b[None]).sum(1).mean(1)
scores = {"cosine": goal_scorer(PlanConfig(goal_score="cosine")), "token": tokencos}
STEP, HEAD = 0.35, 12
out = []
for seed in range(NAV_TUNING_SEED, NAV_TUNING_SEED + int(sys.argv[1])):
    world, task = navigation_task(seed)
    r = Renderer(world, Camera())
    g = rep.encode(r.render(task.goal[None]))[0]
    poses_along, remaining = path_views(task.waypoints, 0.25)
    for before in (1.0, 2.0, 3.0):
        if remaining[0] < before: continue
        here = poses_along[np.argmin(np.abs(remaining - before))]
        reach = before + 1.0
        xs = np.arange(-reach, reach + 1e-9, STEP)
        P = np.stack(np.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2) + here[:2]
        P = P[np.linalg.norm(P - here[:2], axis=1) <= reach]
        P = P[free_points(world, P, ROBOT_RADIUS)]
        yaws = np.arange(HEAD) * 2 * np.pi / HEAD
        poses = np.array([[p[0], p[1], y] for p in P for y in yaws])
        lat = torch.cat([rep.encode(r.render(poses[i:i + 256])) for i in range(0, len(poses), 256)])
        # the floor: the grid pose nearest the goal
        floor = float(np.min(np.linalg.norm(poses[:, :2] - task.goal[:2], axis=1)))
        row = {"seed": seed, "before": before, "floor": round(floor, 2)}
        for name, f in scores.items():
            with torch.inference_mode():
                s = f(lat, g).float().numpy()
            i = int(np.argmin(s))
            row[name] = (round(float(np.linalg.norm(poses[i, :2] - task.goal[:2])), 2),
                         round(float(np.degrees(abs(wrap_angle(poses[i, 2] - task.goal[2]))))))
        print(json.dumps(row), flush=True)
        out.append(row)
for before in (1.0, 2.0, 3.0):
    rows = [o for o in out if o["before"] == before]
    for name in scores:
        e = np.array([o[name][0] for o in rows]); y = np.array([o[name][1] for o in rows])
        print(before, name, len(rows), "median err", np.median(e), "within 0.5 m & 30 deg",
              np.mean((e <= 0.5) & (y <= 30)), "within 1 m", np.mean(e <= 1.0))

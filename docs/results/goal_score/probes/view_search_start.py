"""Probe (issue 37): from the start of each tuning goal, does the best true view of a pose grid find the goal? Every
free position within 7 m of the start on a 0.5 m grid, 12 headings 30 degrees apart; by the pooled cosine, the learned
distance and the token-wise cosine.

    cd docs/results/goal_score/probes && ../../../../.venv/bin/python view_search_start.py 20 > view_search_start.log
"""
import sys, time, json
import numpy as np, torch
from nwm_core.data.splits import NAV_TUNING_SEED
from nwm_core.data.synth.paths import free_points
from nwm_core.data.synth.render import Camera, Renderer
from nwm_core.data.trajectory import wrap_angle
from nwm_core.planning.cem import PlanConfig, goal_scorer
from nwm_core.planning.learned_distance import load_goal_distance
from nwm_core.representation import load_representation
from nwm_core.sim.robot import ROBOT_RADIUS
from nwm_core.sim.tasks import navigation_task
torch.set_num_threads(2)
rep = load_representation("ae")
dist = load_goal_distance(None, "ae")
scores = {"cosine": goal_scorer(PlanConfig(goal_score="cosine")),
          "learned": goal_scorer(PlanConfig(goal_score="learned"), dist)}
def tokencos(lat, goal):
    a = torch.nn.functional.normalize(lat.flatten(2), dim=1); b = torch.nn.functional.normalize(goal.flatten(1), dim=0)
    return 1 - (a * b[None]).sum(1).mean(1)
scores["token"] = tokencos
STEP, HEAD, REACH = float(sys.argv[2]) if len(sys.argv) > 2 else 0.5, 12, 7.0
out = []
for seed in range(NAV_TUNING_SEED, NAV_TUNING_SEED + int(sys.argv[1])):
    t0 = time.time()
    world, task = navigation_task(seed)
    r = Renderer(world, Camera())
    g = rep.encode(r.render(task.goal[None]))[0]
    xs = np.arange(-REACH, REACH + 1e-9, STEP)
    P = np.stack(np.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2) + task.start[:2]
    P = P[np.linalg.norm(P - task.start[:2], axis=1) <= REACH]
    P = P[free_points(world, P, ROBOT_RADIUS)]
    # always include the goal's own neighbourhood exactly? no: grid only, error floor = STEP/2
    yaws = np.arange(HEAD) * 2 * np.pi / HEAD
    poses = np.array([[p[0], p[1], y] for p in P for y in yaws])
    lat = torch.cat([rep.encode(r.render(poses[i:i + 256])) for i in range(0, len(poses), 256)])
    row = {"seed": seed, "in_view": bool(task.in_view), "poses": len(poses), "shortest": task.shortest_m}
    for name, f in scores.items():
        with torch.inference_mode():
            s = f(lat, g).float().numpy()
        i = int(np.argmin(s))
        err = float(np.linalg.norm(poses[i, :2] - task.goal[:2]))
        yerr = float(abs(wrap_angle(poses[i, 2] - task.goal[2])))
        top = np.argsort(s)[:5]
        row[name] = {"err_m": round(err, 2), "yaw_err_deg": round(np.degrees(yerr)),
                     "top5_err": [round(float(np.linalg.norm(poses[j, :2] - task.goal[:2])), 2) for j in top]}
    print(json.dumps(row), f"{time.time()-t0:.0f}s", flush=True)
    out.append(row)
for name in scores:
    e = np.array([o[name]["err_m"] for o in out]); y = np.array([o[name]["yaw_err_deg"] for o in out])
    iv = np.array([o["in_view"] for o in out])
    found = (e <= 0.75) & (y <= 30)
    print(name, "median err", np.median(e), "within 0.75m & 30deg:", np.mean(found), "in-view:", np.mean(found[iv]))

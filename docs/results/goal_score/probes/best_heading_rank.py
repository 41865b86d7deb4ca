"""Probe (issue 37): rank one pose's CEM candidates by the pooled cosine at each endpoint's best heading (the least
over 9 true views, its own heading and 15-60 degrees either side) against its own heading's, on the first 12 tuning
goals' paths (score-eval's candidate poses and draws). `_pos`: against the straight-line distance to the goal's place.

    cd docs/results/goal_score/probes && ../../../../.venv/bin/python best_heading_rank.py 12 > best_heading_rank.log
"""
import sys
import numpy as np, torch
from nwm_core.data.splits import NAV_TUNING_SEED
from nwm_core.data.synth.render import Camera, Renderer
from nwm_core.evaluate.goal_score import CANDIDATE_SPACING_M, candidate_endpoints, path_views
from nwm_core.planning.cem import PlanConfig, goal_scorer
from nwm_core.planning.metrics import candidate_ranking
from nwm_core.representation import load_representation
from nwm_core.sim.goal_field import GoalField
from nwm_core.sim.tasks import navigation_task
torch.set_num_threads(1)
rep = load_representation("ae")
cos = goal_scorer(PlanConfig(goal_score="cosine"))
DELTAS = np.radians(np.arange(-60, 61, 15))
gen = torch.Generator().manual_seed(0)
res = {k: [] for k in ("plain", "yawmin", "plain_pos", "yawmin_pos")}
for seed in range(NAV_TUNING_SEED, NAV_TUNING_SEED + int(sys.argv[1])):
    world, task = navigation_task(seed)
    r = Renderer(world, Camera())
    g = rep.encode(r.render(task.goal[None]))[0]
    field = GoalField(world, task.goal)
    per = {k: [] for k in res}
    for pose in path_views(task.waypoints, CANDIDATE_SPACING_M)[0][:-1]:
        ends = candidate_endpoints(world, pose, gen)
        if len(ends) < 8: continue
        metres = np.array([field.metres_to_go(e) for e in ends])
        euclid = np.linalg.norm(ends[:, :2] - task.goal[:2], axis=1)
        variants = np.repeat(ends, len(DELTAS), 0); variants[:, 2] += np.tile(DELTAS, len(ends))
        with torch.inference_mode():
            plain = cos(rep.encode(r.render(ends)), g).numpy()
            vs = cos(rep.encode(r.render(variants)), g).numpy().reshape(len(ends), len(DELTAS)).min(1)
        per["plain"].append(candidate_ranking(plain, metres)); per["yawmin"].append(candidate_ranking(vs, metres))
        per["plain_pos"].append(candidate_ranking(plain, euclid))
        per["yawmin_pos"].append(candidate_ranking(vs, euclid))
    for k in res:
        res[k].append({m: np.mean([p[m] for p in per[k]]) for m in per[k][0]})
    print(seed, {k: {m: round(v, 2) for m, v in res[k][-1].items()} for k in res}, flush=True)
for k in res:
    print(k, {m: round(float(np.mean([x[m] for x in res[k]])), 3) for m in res[k][0]})

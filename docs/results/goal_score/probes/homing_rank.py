"""Probe (issue 37): rank one pose's CEM candidates by visual homing instead of a latent similarity. For each
candidate's true view, the zoom s (about the image centre) and column shift d that best align it with the goal view
by normalised cross-correlation over a central window above the horizon; score a|log s| + b|d|/(W/4) + c(1 - ncc):
a goal straight ahead and near needs little zoom, one in line little shift. Weights chosen on the first 12 tuning
goals' paths (score-eval's candidate poses and draws), then read on the next 8; the pooled cosine beside them.

`confirm`: the one setting that beat the cosine's regret on both tuning sets, a=1 b=0.5 c=4, seen only after
reading the second, on 20 confirmation worlds (CONFIRM_SEED) no choice has seen, against the pooled cosine.
Rule set before the run: a lead only if its mean regret is lower and the paired bootstrap interval (over goals)
of the difference lies below zero.

    cd docs/results/goal_score/probes && ../../../../.venv/bin/python homing_rank.py > homing_rank.log
    cd docs/results/goal_score/probes && ../../../../.venv/bin/python homing_rank.py confirm > homing_confirm.log
"""
import itertools
import sys
import numpy as np, torch
from nwm_core.data.splits import CONFIRM_SEED, NAV_TUNING_SEED
from nwm_core.data.synth.render import Camera, Renderer
from nwm_core.evaluate.goal_score import CANDIDATE_SPACING_M, candidate_endpoints, path_views
from nwm_core.planning.cem import PlanConfig, goal_scorer
from nwm_core.planning.metrics import candidate_ranking
from nwm_core.representation import load_representation
from nwm_core.sim.goal_field import GoalField
from nwm_core.sim.tasks import navigation_task

torch.set_num_threads(1)

CAM = Camera()
H, W = CAM.height, CAM.width
ROWS, COLS = slice(H // 8, H // 2), slice(W // 4, 3 * W // 4)  # the goal's window: above the horizon, central half
ZOOMS = np.exp(np.linspace(-0.4, 0.4, 9))
SHIFTS = np.arange(-W // 4, W // 4 + 1, 2)
WEIGHTS = list(itertools.product((0, 1, 4), (0, 0.5, 2), (1, 4)))  # (a, b, c)
rep = load_representation("ae")
cos = goal_scorer(PlanConfig(goal_score="cosine"))


def grey(images):
    return images.astype(np.float32).mean(-1)


def zoomed(view, s):  # view (H, W) magnified by s about the centre, nearest neighbour
    ys = np.clip(np.round(H / 2 + (np.arange(H) - H / 2) / s).astype(int), 0, H - 1)
    xs = np.clip(np.round(W / 2 + (np.arange(W) - W / 2) / s).astype(int), 0, W - 1)
    return view[ys][:, xs]


def homing(view, goal):
    """(|log s|, |d| / (W/4), 1 - ncc) of the best alignment of `view` to `goal`'s window."""
    g = goal[ROWS, COLS]
    g = (g - g.mean()) / (g.std() + 1e-6)
    best = (0.0, 0.0, 2.0)
    for s in ZOOMS:
        z = zoomed(view, s)[ROWS]
        for d in SHIFTS:
            w = z[:, COLS.start + d:COLS.stop + d]
            ncc = float(((w - w.mean()) / (w.std() + 1e-6) * g).mean())
            if 1 - ncc < best[2]:
                best = (abs(np.log(s)), abs(d) / (W / 4), 1 - ncc)
    return best


def goals(first, count, base=NAV_TUNING_SEED):
    gen = torch.Generator().manual_seed(0)
    for seed in range(base + first, base + first + count):
        world, task = navigation_task(seed)
        r = Renderer(world, CAM)
        goal_rgb = r.render(task.goal[None])
        goal_latent, field = rep.encode(goal_rgb)[0], GoalField(world, task.goal)
        for pose in path_views(task.waypoints, CANDIDATE_SPACING_M)[0][:-1]:
            ends = candidate_endpoints(world, pose, gen)
            if len(ends) < 8:
                continue
            views = r.render(ends)
            with torch.inference_mode():
                cosine = cos(rep.encode(views), goal_latent).numpy()
            parts = np.array([homing(v, grey(goal_rgb)[0]) for v in grey(views)])
            yield seed, cosine, parts, np.array([field.metres_to_go(e) for e in ends])


def table(poses, label):
    rows = {"pooled cosine": [candidate_ranking(c, m) for _, c, _, m in poses]}
    for a, b, c in WEIGHTS:
        rows[f"homing a={a} b={b} c={c}"] = [candidate_ranking(p @ np.array([a, b, c]), m) for _, _, p, m in poses]
    out = {k: {m: float(np.mean([x[m] for x in v])) for m in v[0]} for k, v in rows.items()}
    print(f"\n{label}: {len(poses)} poses")
    for k, v in out.items():
        print(f"  {k}: spearman {v['spearman']:.3f}, regret {v['regret_m']:.3f} m")
    return out


def confirm(weights=(1, 0.5, 4), worlds=20, draws=10_000):
    per_goal = {}  # seed -> [(cosine regret, homing regret)] over its poses
    for seed, cosine, parts, metres in goals(0, worlds, CONFIRM_SEED):
        per_goal.setdefault(seed, []).append((candidate_ranking(cosine, metres)["regret_m"],
                                              candidate_ranking(parts @ np.array(weights), metres)["regret_m"]))
    means = np.array([np.mean(v, 0) for v in per_goal.values()])  # (goals, 2)
    difference = means[:, 1] - means[:, 0]
    rng = np.random.default_rng(0)
    boots = difference[rng.integers(0, len(difference), (draws, len(difference)))].mean(1)
    low, high = np.percentile(boots, [2.5, 97.5])
    print(f"{len(per_goal)} confirmation goals, {sum(map(len, per_goal.values()))} poses; regret (mean over goals): "
          f"pooled cosine {means[:, 0].mean():.3f} m, homing a,b,c={weights} {means[:, 1].mean():.3f} m; "
          f"difference {difference.mean():+.3f} m [{low:+.3f}, {high:+.3f}]: "
          f"{'a lead' if high < 0 else 'not a lead'} by the rule")


if sys.argv[1:] == ["confirm"]:
    confirm()
    sys.exit()
choose = table(list(goals(0, 12)), "first 12 tuning goals (weights chosen here)")
best = min((k for k in choose if k.startswith("homing")), key=lambda k: choose[k]["regret_m"])
check = table(list(goals(12, 8)), "next 8 tuning goals")
print(f"\nchosen by regret on the first 12: {best}; on the next 8: spearman {check[best]['spearman']:.3f}, regret "
      f"{check[best]['regret_m']:.3f} m against the pooled cosine's {check['pooled cosine']['spearman']:.3f}, "
      f"{check['pooled cosine']['regret_m']:.3f} m")

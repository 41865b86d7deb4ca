"""`nwm nav-eval`: closed-loop navigation to a goal image in held-out synthetic worlds.

    nwm nav-eval --episodes 50                              # embedded default, all four methods
    nwm nav-eval --episodes 4 --methods cem,oracle --out out/nav

Each episode is one world from `splits.NAV_SEED` on (`--split test`, held out: never tune on
it) or from `splits.NAV_TUNING_SEED` on (`--split tuning`, for choosing settings), a start and a goal pose 2-6 m away
(`--goal-range`; in view or around a corner, `nwm_core.sim.tasks`); the goal image is the rendered view at
the goal pose. The robot (`SimRobot`) runs at 20 Hz of simulated time, the camera enters the
model's history at 4 Hz, and the planner re-plans every `--replan-period` s while the
`PlanFollower` executes the first `--execute-steps` steps of the latest plan: the same
Predictor, CEM and follower logic as `nwm navigate` through nwm_node, but in-process with the
clock paused while the model computes, so results are deterministic and fast. CEM's samples are
centred on the robot's odometry twist (half; half on the prior), and keeping it and standing still are always among its
candidates. The planner stops the episode (arrives) when the camera's current view is within
`--stop-threshold` of the goal image by CEM's goal score (`planning.arrival.ViewArrival`, nwm_follower's rule
too), or, when `--stop-margin` is given (its default, inf, is off), when standing still scores that much
better (lower) than its plan. The threshold is the rule that works: the model's prediction of
standing still is a sharp copy of the view while its predictions of motion are smoother, so by the
pooled score standing still loses near the goal and can win far from it. Both defaults were chosen
on the tuning split (`--split tuning`, 20 episodes per setting).

Methods, all through the same loop: cem; cem_truth (the same CEM, scoring and stop rule with the model's
predictions replaced by the renderer's true view at each candidate's endpoint, `planning.true_forecast`:
the planner's own ceiling; `--predictions` picks which of the two CEM rows run); cem_true_distance (CEM's own
samples ranked by the true metres to go from each endpoint and arriving inside the success region: the ceiling of
the search itself, with a perfect model and a perfect goal distance); random (CEM's own
samples with random scores, and a stop candidate among them: what the model's scores add); constant_velocity (keeps the
current twist: the robot starts at 0.5 m/s along its heading where that is free); oracle
(steers along the shortest path to the known goal pose: an upper bound).
Success = ending within 0.5 m and 30 degrees of the goal pose; "reached" = within them at
any time; SPL = success x shortest / max(driven, shortest). Intervals are 95% bootstrap
over episodes; episodes already in --out/episodes.jsonl are skipped (resumable).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from nwm_core.checkpoint import checkpoint_paths
from nwm_core.data.splits import NAV_SEED, NAV_TUNING_SEED
from nwm_core.data.synth.paths import arc_is_free
from nwm_core.data.synth.render import Camera
from nwm_core.data.synth.world import World
from nwm_core.data.trajectory import STEP_SECONDS, compose_pose
from nwm_core.errors import DataError
from nwm_core.evaluate.bootstrap import interval
from nwm_core.planning import PRIORS, PlanConfig
from nwm_core.planning.cem import CLEARANCE_M, GOAL_SCORES, goal_scorer
from nwm_core.planning.learned_distance import DEFAULT_GOAL_DISTANCE, load_goal_distance
from nwm_core.planning.poses import compose_steps
from nwm_core.planning.safety import safe_candidates
from nwm_core.planning.samplers import (
    first_round_knots, fixed_knots, initial_knots, knots_to_steps, sample_knots, velocity_step,
)
from nwm_core.serving import Predictor
from nwm_core.planning.arrival import ViewArrival, default_threshold
from nwm_core.sim.follower import OracleSteering, PlanFollower
from nwm_core.sim.goal_field import GoalField
from nwm_core.sim.robot import Limits, SimRobot
from nwm_core.route.folder import Route
from nwm_core.route.tracker import TrackerConfig, default_tracker
from nwm_core.sim.tasks import NavigationTask, RouteTask, navigation_task, pose_error, route_task
from nwm_core.route.teach import simulated_scan_points, teach_route
from nwm_core.planning.true_forecast import TrueForecast
from nwm_core.trained_model import describe, load_trained_model

METHODS = ("cem", "cem_truth", "cem_true_distance", "random", "constant_velocity", "oracle")
PREDICTIONS = {"model": ("cem",), "truth": ("cem_truth",), "both": ("cem", "cem_truth")}  # --predictions
SPLITS = {"test": NAV_SEED, "tuning": NAV_TUNING_SEED}  # first seed of each split's episodes
GOAL_RANGE_M = (2.0, 6.0)  # straight-line start-to-goal distance of the tasks (`--goal-range`)
ROUTE_RANGE_M = (6.0, 20.0)  # --task route: the shortest-path length of the taught routes
TASKS = ("goal", "route")
DEFAULT_METHODS = {"goal": "cem,random,constant_velocity,oracle", "route": "cem,oracle"}  # --methods by --task
START_SPEED = 0.5  # m/s along the start heading: what constant velocity keeps


@dataclass(frozen=True)
class NavSettings:
    """One evaluation's loop, planner and success criteria; saved beside the results to guard resuming."""

    time_limit_s: float = 30.0
    control_dt: float = 0.05
    replan_period_s: float = 1.0
    execute_steps: int = 4
    candidates: int = 120
    top_k: int = 3
    iterations: int = 1
    motion_prior_weight: float = PlanConfig().motion_prior_weight  # CEM only: the random baseline's scores are random
    euler_steps: int = 0  # 0 = the checkpoint's serving default
    stop_margin: float = float("inf")  # off: on the tuning split it only ever stopped short (in any score's units)
    stop_threshold: float | None = None  # goal score of the current view; None: the score's calibrated default
    goal_score: str = PlanConfig().goal_score  # see planning.cem.GOAL_SCORES
    scan: bool = False  # CEM drops candidates whose swept footprint reaches a simulated scan return
    clearance_m: float = CLEARANCE_M  # with scan: robot radius + safety margin
    success_m: float = 0.5
    success_deg: float = 30.0
    camera_width: int = 128
    camera_height: int = 96

    @property
    def camera(self) -> Camera:
        return Camera(width=self.camera_width, height=self.camera_height)


class Replanning:
    """Re-plans every `replan_period_s` of simulated time and follows the latest plan."""

    uses_camera = False

    def __init__(self, settings: NavSettings):
        self.settings = settings
        self.follower = PlanFollower(settings.execute_steps)
        self.ticks_per_plan = max(1, round(settings.replan_period_s / settings.control_dt))
        self.arrived, self.plan_calls, self.plan_s = False, 0, 0.0
        self.stop_reason = None  # why it arrived: "view" (ViewArrival) or "stop_candidate"

    def act(self, tick: int, robot: SimRobot, frame: np.ndarray | None) -> tuple[float, float, bool]:
        now = tick * self.settings.control_dt
        if frame is not None:
            self.observe(now, robot, frame)
        if tick % self.ticks_per_plan == 0:
            self.plan_calls += 1
            actions = self.replan(robot)
            if actions is None:
                self.arrived = True
                self.follower.stop()
            else:
                self.follower.accept(actions, now)
        return (*self.follower.command(now), self.arrived)

    def observe(self, now: float, robot: SimRobot, frame: np.ndarray) -> None:
        """A camera frame, 4 times per simulated second; planners without a model ignore it."""

    def replan(self, robot: SimRobot) -> np.ndarray | None:
        """Per-step actions (S, 3), or None to stop here (arrived); `robot.twist` is what odometry reports."""
        raise NotImplementedError


def view_arrival(encode, goal_rgb: np.ndarray, settings: NavSettings, distance=None) -> ViewArrival:
    """The arrival rule of every method that reads the camera: the settings' goal score under `stop_threshold`
    (None: that score's calibrated threshold, `planning.arrival.default_threshold`)."""
    threshold = (default_threshold(settings.goal_score, distance) if settings.stop_threshold is None
                 else settings.stop_threshold)
    return ViewArrival(encode, goal_rgb, threshold, goal_scorer(PlanConfig(goal_score=settings.goal_score), distance))


def robot_scan(robot: SimRobot) -> np.ndarray:
    """(P, 2) the simulated scan's returns in the robot's frame, as nwm_node reads `scan`."""
    return simulated_scan_points(robot.world, robot.pose)


class CemPolicy(Replanning):
    """CEM toward the goal image through the Predictor, exactly as nwm_node's plan_trajectory runs it; arrives by
    `ViewArrival` (nwm_follower's rule) or when CEM's stop candidate beats its plan by `stop_margin`.
    `truth`: the renderer's true views stand in for the model's predictions (`planning.true_forecast.TrueForecast`)."""

    uses_camera = True

    def __init__(self, predictor: Predictor, goal_rgb: np.ndarray, settings: NavSettings, truth: bool = False):
        super().__init__(settings)
        self.predictor, self.goal_rgb, self.truth = predictor, goal_rgb, truth
        distance = predictor.goal_distance if settings.goal_score == "learned" else None
        self.view = view_arrival(predictor.representation.encode, goal_rgb, settings, distance)
        self.unsafe = 0  # candidates the scan filter dropped, over the episode

    def observe(self, now: float, robot: SimRobot, frame: np.ndarray) -> None:
        self.predictor.add_frame(frame, int(round(now * 1e9)), robot.pose)
        self.view.observe(frame)

    def replan(self, robot: SimRobot) -> np.ndarray | None:
        s = self.settings
        if self.view.arrived:
            self.stop_reason = "view"
            return None
        forecast = TrueForecast(robot.renderer, self.predictor.representation.encode, robot.pose) if self.truth \
            else None
        obstacles = robot_scan(robot) if s.scan else None
        plan = self.predictor.plan(self.goal_rgb, num_candidates=s.candidates, top_k=s.top_k, iterations=s.iterations,
                                   euler_steps=s.euler_steps or None, velocity=tuple(robot.twist),
                                   motion_prior_weight=s.motion_prior_weight, goal_score=s.goal_score,
                                   obstacles=obstacles, clearance_m=s.clearance_m, forecast=forecast)
        self.plan_s += plan.compute_ms / 1e3
        self.unsafe += plan.unsafe
        if plan.stop_score <= plan.score - s.stop_margin:
            self.stop_reason = "stop_candidate"
            return None
        return plan.actions


class RankedSamples(Replanning):
    """CEM's candidates (the Predictor's generator seed, so the very same samples, and the same keep and stop
    candidates), ranked by a score other than the model's (`rank`); the elites refit the Gaussian as in `plan`."""

    def __init__(self, config: PlanConfig, settings: NavSettings, generator_seed: int = 0):  # Predictor's seed
        super().__init__(settings)
        self.config, self.generator_seed = config, generator_seed

    def rank(self, robot: SimRobot, actions: torch.Tensor) -> np.ndarray:
        """(N,) scores of the candidates (N, steps, 3), lower is better."""
        raise NotImplementedError

    def has_arrived(self, robot: SimRobot) -> bool:
        return False

    def replan(self, robot: SimRobot) -> np.ndarray | None:
        c, velocity = self.config, tuple(robot.twist)
        if self.has_arrived(robot):
            self.stop_reason = "view"
            return None
        generator = torch.Generator().manual_seed(self.generator_seed)
        fixed = fixed_knots(velocity_step(velocity, c.step_seconds), c.sampler)  # keep, stop: CEM's last two rows
        fixed = fixed if c.candidates > 2 else fixed[:0]  # as `plan`: too few candidates for them
        mean, std = initial_knots(c.prior, c.sampler)  # refit after every round, as in `plan`
        for iteration in range(c.iterations):
            n = c.candidates - len(fixed)
            samples = (first_round_knots(c.prior, c.sampler, n, generator, velocity, c.step_seconds) if iteration == 0
                       else sample_knots(mean, std, n, generator))
            knots = torch.cat([samples, fixed])
            order = torch.from_numpy(np.argsort(self.rank(robot, knots_to_steps(knots, c.steps)), kind="stable"))
            if len(fixed) and order[0] == c.candidates - 1:  # the stop candidate ranked first
                self.stop_reason = "stop_candidate"
                return None
            elite = order[: c.top_k]
            mean, std = knots[elite].mean(0), knots[elite].std(0, correction=0)
        return knots_to_steps(mean[None], c.steps)[0].double().numpy()


class RandomPolicy(RankedSamples):
    """CEM's candidates ranked by random scores; it arrives when the stop candidate is ranked first, or by CEM's view
    threshold when given the encoder and goal (so CEM and this baseline differ only in the model's scores)."""

    def __init__(self, config: PlanConfig, seed: int, settings: NavSettings, generator_seed: int = 0,
                 encode=None, goal_rgb: np.ndarray | None = None, distance=None):
        super().__init__(config, settings, generator_seed)
        self.rng = np.random.default_rng((seed, 1))
        self.uses_camera = encode is not None
        self.view = view_arrival(encode, goal_rgb, settings, distance) if self.uses_camera else None

    def observe(self, now: float, robot: SimRobot, frame: np.ndarray) -> None:
        self.view.observe(frame)

    def has_arrived(self, robot: SimRobot) -> bool:
        return self.view is not None and self.view.arrived

    def rank(self, robot: SimRobot, actions: torch.Tensor) -> np.ndarray:
        return np.argsort(self.rng.permutation(len(actions)))  # ranks: candidate order[0] of the permutation first


class TrueDistancePolicy(RankedSamples):
    """CEM's candidates ranked by the true metres still to go from each one's endpoint (`GoalField.metres_to_go`,
    the learned distance's own target), arriving inside the success region: a perfect world model *and* a perfect
    goal distance, so what fails here is the search itself (samples, horizon, re-planning, the scan filter)."""

    def __init__(self, config: PlanConfig, world: World, task: NavigationTask, settings: NavSettings):
        super().__init__(config, settings)
        self.world, self.task = world, task
        self.field = GoalField(world, task.goal)
        self.unsafe = 0

    def has_arrived(self, robot: SimRobot) -> bool:
        metres, degrees = pose_error(robot.pose, self.task.goal)
        return metres <= self.settings.success_m and degrees <= self.settings.success_deg

    def rank(self, robot: SimRobot, actions: torch.Tensor) -> np.ndarray:
        endpoints = compose_pose(robot.pose, compose_steps(actions.double().numpy())[:, -1])
        scores = np.array([self.field.metres_to_go(p) for p in endpoints])
        if self.settings.scan:
            safe = safe_candidates(actions, robot_scan(robot), self.settings.clearance_m).numpy()
            self.unsafe += int((~safe).sum())
            scores = np.where(safe, scores, np.inf)
        return scores


class ConstantVelocity:
    """Keeps the current twist (zero once a wall has stopped it); never arrives."""

    uses_camera = False
    plan_calls, plan_s = 0, 0.0

    def act(self, tick: int, robot: SimRobot, frame: np.ndarray | None) -> tuple[float, float, bool]:
        return float(robot.twist[0]), float(robot.twist[1]), False


class Oracle:
    """`OracleSteering` along the shortest path to the known goal pose."""

    uses_camera = False
    plan_calls, plan_s = 0, 0.0

    def __init__(self, task: NavigationTask, limits: Limits):
        self.steering = OracleSteering(task.waypoints, task.goal, limits)

    def act(self, tick: int, robot: SimRobot, frame: np.ndarray | None) -> tuple[float, float, bool]:
        return self.steering.command(robot.pose)


def start_robot(world: World, task: NavigationTask, settings: NavSettings, limits: Limits = Limits()) -> SimRobot:
    """The robot at the task's start, already moving at START_SPEED where the straight second ahead is free."""
    robot = SimRobot(world, task.start, limits, camera=settings.camera)
    if arc_is_free(world, task.start, START_SPEED, 0.0, 1.0, clearance=robot.radius):
        robot.twist[:] = START_SPEED, 0.0
    return robot


def run_episode(world: World, task: NavigationTask, policy, settings: NavSettings, method: str = "") -> dict:
    """Drive one episode to arrival or the time limit; the record holds metrics and the 4 Hz poses."""
    robot = start_robot(world, task, settings)
    ticks_per_frame = max(1, round(STEP_SECONDS / settings.control_dt))

    def within(pose: np.ndarray) -> bool:
        metres, degrees = pose_error(pose, task.goal)
        return metres <= settings.success_m and degrees <= settings.success_deg

    poses, reached_s, arrived = [robot.pose.copy()], None, False
    for tick in range(int(round(settings.time_limit_s / settings.control_dt))):
        frame = robot.render() if policy.uses_camera and tick % ticks_per_frame == 0 else None
        speed, yaw_rate, arrived = policy.act(tick, robot, frame)
        if arrived:
            break
        robot.step(speed, yaw_rate, settings.control_dt)
        if reached_s is None and within(robot.pose):
            reached_s = robot.time_s
        if (tick + 1) % ticks_per_frame == 0:
            poses.append(robot.pose.copy())
    final_m, final_deg = pose_error(robot.pose, task.goal)
    success = within(robot.pose)
    shortest = task.shortest_m
    return {"method": method, "seed": task.seed, "in_view": getattr(task, "in_view", None), "success": bool(success),
            "reached": reached_s is not None, "time_to_goal_s": reached_s, "arrived": bool(arrived),
            "duration_s": robot.time_s, "path_m": robot.distance_m, "shortest_m": shortest,
            "spl": float(success) * shortest / max(robot.distance_m, shortest), "collisions": robot.collisions,
            "final_m": final_m, "final_deg": final_deg, "plan_calls": policy.plan_calls, "plan_s": policy.plan_s,
            "stop_reason": getattr(policy, "stop_reason", None), "unsafe_candidates": getattr(policy, "unsafe", 0),
            "poses": np.round(np.array(poses + [robot.pose]), 4).tolist()}


def make_policy(method: str, world: World, task: NavigationTask, settings: NavSettings, trained, distance=None):
    if method == "constant_velocity":
        return ConstantVelocity()
    if method == "oracle":
        return Oracle(task, Limits())
    goal_rgb = start_robot(world, task, settings).renderer.render(task.goal)[0]  # what the methods with a camera seek
    if method in ("cem", "cem_truth"):
        return CemPolicy(Predictor(trained, goal_distance=distance), goal_rgb, settings, truth=method == "cem_truth")
    config = PlanConfig(candidates=settings.candidates, top_k=settings.top_k, iterations=settings.iterations,
                        prior=PRIORS[trained.serving["action_prior"]],  # the prior the Predictor samples from
                        goal_score=settings.goal_score)
    if method == "cem_true_distance":
        return TrueDistancePolicy(config, world, task, settings)
    if method == "random":
        return RandomPolicy(config, task.seed, settings, encode=trained.representation.encode, goal_rgb=goal_rgb,
                            distance=distance)
    raise DataError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")


# --- report --------------------------------------------------------------------------------------
METRICS = ("success", "reached", "spl", "time_to_goal_s", "collisions", "final_m")
LABELS = {"cem": "CEM", "cem_truth": "CEM, true predictions",
          "cem_true_distance": "CEM's samples, true distance", "random": "random-best CEM",
          "constant_velocity": "constant velocity", "oracle": "oracle"}


def _interval(values, episodes) -> dict | None:
    """`bootstrap.interval` over the finite values (time to goal exists only for reached episodes), with n."""
    values = np.asarray(values, dtype=np.float64)
    keep = np.isfinite(values)
    if not keep.any():
        return None
    return {**interval(values[keep], np.asarray(episodes)[keep]), "n": int(keep.sum())}


def summarise(records: list[dict], methods: list[str]) -> dict:
    """Per method: each metric's mean with its 95% episode bootstrap; paired CEM - baseline differences."""
    by = {m: sorted((r for r in records if r["method"] == m), key=lambda r: r["seed"]) for m in methods}
    def value(r, k):  # (time to goal: reached only)
        return np.nan if r[k] is None else float(r[k])
    metrics = METRICS + (("nodes_missed",) if records and all("nodes_missed" in r for r in records) else ())
    summary = {m: {"episodes": len(rs),
                   **{k: _interval([value(r, k) for r in rs], [r["seed"] for r in rs]) for k in metrics},
                   "plan_s_per_call": sum(r["plan_s"] for r in rs) / max(1, sum(r["plan_calls"] for r in rs)),
                   "rejoin_share": sum(r.get("rejoin_plans", 0) for r in rs) / max(1, sum(r["plan_calls"] for r in rs))}
               for m, rs in by.items()}
    paired = {}
    if "cem" in by:
        cem = {r["seed"]: r for r in by["cem"]}
        for m in methods:
            common = [r for r in by[m] if r["seed"] in cem and m != "cem"]
            if common:
                paired[f"cem_minus_{m}"] = {k: _interval([float(cem[r["seed"]][k]) - float(r[k]) for r in common],
                                                         [r["seed"] for r in common]) for k in ("success", "spl")}
    return {"methods": summary, "paired": paired}


def paired_with(records: list[dict], other: Path) -> dict:
    """Each method's success and SPL minus the same method's in another nav-eval folder, paired by episode (the
    seeds both ran): how a change of settings moved the same routes or goals."""
    lines = (other / "episodes.jsonl").read_text().splitlines()
    theirs = {(r["method"], r["seed"]): r for r in (json.loads(line) for line in lines if line.strip())}
    methods = {}
    for method in dict.fromkeys(r["method"] for r in records):
        common = [(r, theirs[method, r["seed"]]) for r in records
                  if r["method"] == method and (method, r["seed"]) in theirs]
        if common:
            seeds = [r["seed"] for r, _ in common]
            methods[method] = {"episodes": len(common), **{k: _interval([float(r[k]) - float(t[k]) for r, t in common],
                                                                        seeds) for k in ("success", "spl")}}
    return {"folder": str(other), "methods": methods}


def markdown(report: dict) -> str:
    def f(d, p=2):
        return "–" if d is None else f"{d['mean']:.{p}f} [{d['low']:.{p}f}, {d['high']:.{p}f}]"
    s = report["settings"]
    near, far = report.get("goal_range_m", GOAL_RANGE_M)
    routes = report.get("task") == "route"
    task = (f"taught routes with corners {near:g}-{far:g} m long (shortest path), repeated from up to 0.5 m and 20° "
            "off the taught start, 10 s + 3 s/m limit" if routes else
            f"goals {near:g}-{far:g} m from the start, {s['time_limit_s']:.0f} s limit")
    lines = [f"# nwm nav-eval\n\n{report['model']}; {report['episodes']} {report['split']} episodes "
             f"(seeds {report['first_seed']}+), {task}, "
             f"re-plan every {s['replan_period_s']} s executing {s['execute_steps']} "
             f"steps, {s['candidates']} candidates, top-{s['top_k']}, {s['iterations']} CEM update(s), "
             f"motion prior weight {s.get('motion_prior_weight', 0.0):g}, stop margin {s['stop_margin']}, "
             f"stop threshold {s['stop_threshold']}, goal score {s.get('goal_score', 'cosine')}, "
             f"scan filter {'on' if s.get('scan') else 'off'}.\n",
             f"Success = ending within {s['success_m']} m and {s['success_deg']:.0f}° of the goal pose"
             f"{' (the final node)' if routes else ''}; reached = within them at any time; time to goal over reached "
             "episodes; collisions per episode"
             f"{'; nodes missed = taught nodes never passed within ' + str(s['success_m']) + ' m' if routes else ''}. "
             "Mean [95% bootstrap over episodes].\n",
             "| method | episodes | success | reached | SPL | time to goal (s) | collisions | final distance (m) |"
             + (" nodes missed |" if routes else ""),
             "|---|---:|---:|---:|---:|---:|---:|---:|" + ("---:|" if routes else "")]
    for m, d in report["summary"]["methods"].items():
        lines.append(f"| {LABELS[m]} | {d['episodes']} | {f(d['success'])} | {f(d['reached'])} | {f(d['spl'])} | "
                     f"{f(d['time_to_goal_s'], 1)} | {f(d['collisions'])} | {f(d['final_m'])} |"
                     + (f" {f(d.get('nodes_missed'), 1)} |" if routes else ""))
    rejoined = {m: d["rejoin_share"] for m, d in report["summary"]["methods"].items() if d.get("rejoin_share")}
    if rejoined:
        lines += ["", "Plans made by metres back to the taught path (`--rejoin`: the robot held by scan matching "
                  "off it, facing away from it or seeing no node): "
                  + ", ".join(f"{LABELS[m]} {share:.1%}" for m, share in rejoined.items()) + "."]
    if report.get("paired_with"):
        other = report["paired_with"]
        lines += ["", f"Paired by episode with `{other['folder']}` (this run - that one, the same method):", "",
                  "| method | episodes | success | SPL |", "|---|---:|---:|---:|"]
        lines += [f"| {LABELS[m]} | {d['episodes']} | {f(d['success'])} | {f(d['spl'])} |"
                  for m, d in other["methods"].items()]
    if report["summary"]["paired"]:
        lines += ["", "Paired differences, CEM - method (positive: CEM better):", "",
                  "| method | success | SPL |", "|---|---:|---:|"]
        lines += [f"| {LABELS[k.removeprefix('cem_minus_')]} | {f(d['success'])} | {f(d['spl'])} |"
                  for k, d in report["summary"]["paired"].items()]
    return "\n".join(lines) + "\n"


# --- command -------------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    defaults = NavSettings()
    parser.add_argument("--checkpoint", help="world-model checkpoint (default: the embedded one)")
    parser.add_argument("--episodes", type=int, default=50, help="worlds of the split, from its first seed on")
    parser.add_argument("--split", choices=tuple(SPLITS), default="test",
                        help=f"test: the held-out episodes, seeds {NAV_SEED} on (report these, never tune on them); "
                             f"tuning: seeds {NAV_TUNING_SEED} on, for choosing settings")
    parser.add_argument("--methods", help=f"comma-separated subset of {','.join(METHODS)} (default: "
                                          f"{DEFAULT_METHODS['goal']}; --task route: {DEFAULT_METHODS['route']})")
    parser.add_argument("--predictions", choices=tuple(PREDICTIONS), default="both",
                        help="what the cem method scores: the world model's predictions, the renderer's true views "
                             "(the planner's ceiling, row 'CEM, true predictions'), or both rows")
    parser.add_argument("--goal-score", choices=GOAL_SCORES, default=defaults.goal_score,
                        help="CEM's goal score and the arrival rule's: pooled cosine or the learned goal distance")
    parser.add_argument("--goal-distance", help="goal-distance checkpoint (default: the embedded one)")
    parser.add_argument("--scan", action="store_true",
                        help="CEM drops candidates whose swept footprint reaches a simulated 360-degree scan return")
    parser.add_argument("--relocalise", action=argparse.BooleanOptionalAction, default=TrackerConfig.relocalise,
                        help="--task route with --scan: scan matching holds the tracker's dead reckoning to the route "
                             "(TrackerConfig.relocalise; on by default)")
    parser.add_argument("--rejoin", type=float, default=TrackerConfig.rejoin_m, metavar="M",
                        help="--task route with --scan: a robot held (--relocalise) more than M metres off the "
                             "taught path plans back to it by metres (TrackerConfig.rejoin_m, default %(default)s; "
                             "0: off, and so are the rules below)")
    parser.add_argument("--rejoin-deg", type=float, default=TrackerConfig.rejoin_deg, metavar="DEG",
                        help="with --rejoin: so does a robot held facing more than DEG degrees from the route's "
                             "heading (TrackerConfig.rejoin_deg, default %(default)s; 180: never)")
    parser.add_argument("--clearance", type=float, default=defaults.clearance_m,
                        help="with --scan: robot radius + safety margin (m)")
    parser.add_argument("--time-limit", type=float, default=defaults.time_limit_s, help="seconds of simulated time")
    parser.add_argument("--replan-period", type=float, default=defaults.replan_period_s, help="seconds between plans")
    parser.add_argument("--execute-steps", type=int, default=defaults.execute_steps,
                        help="0.25 s plan steps executed before the robot stands still waiting for a plan")
    parser.add_argument("--candidates", type=int, default=defaults.candidates)
    parser.add_argument("--top-k", type=int, default=defaults.top_k)
    parser.add_argument("--iterations", type=int, default=defaults.iterations, help="CEM updates")
    parser.add_argument("--motion-prior-weight", type=float, default=defaults.motion_prior_weight,
                        help="CEM's keep-the-current-motion prior (see nwm plan-eval)")
    parser.add_argument("--euler-steps", type=int, default=0, help="0 = the checkpoint's serving value")
    parser.add_argument("--stop-margin", type=float, default=defaults.stop_margin,
                        help="arrive when standing still is predicted this much closer to the goal than the plan "
                             "(inf, the default: never)")
    parser.add_argument("--stop-threshold", type=float, default=defaults.stop_threshold,
                        help="arrive when the current view's goal score is at most this (default: the goal "
                             "score's calibrated threshold, 0.04 for cosine, the goal distance's arrival_m)")
    parser.add_argument("--task", choices=TASKS, default="goal",
                        help="goal: drive to a goal image; route: teach a route with corners (the oracle drives it "
                             "while it is recorded), then repeat it from a perturbed start (methods cem, cem_truth, "
                             "oracle; see nwm_core.evaluate.route_navigation)")
    parser.add_argument("--goal-range", type=float, nargs=2, metavar=("MIN_M", "MAX_M"), default=None,
                        help="goal task: straight-line distance of each goal from its start (default: 2 6; 1 2 asks "
                             "what a subgoal of a recorded route asks); route task: the route's shortest-path length "
                             "(default: 6 20)")
    parser.add_argument("--gif-episodes", type=int, default=1, help="animated GIFs of the first N episodes' CEM run")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--shard", type=shard, default=(0, 1), metavar="I/N",
                        help="run only the episodes whose index is I modulo N, appending to the same --out as the "
                             "other shards (one process per core); the same command without --shard then writes "
                             "the report of them all")
    parser.add_argument("--out", type=Path, default=Path("docs/results/nav_eval"), help="output folder")
    parser.add_argument("--paired-with", type=Path, metavar="DIR",
                        help="another nav-eval folder: the report adds each method's success and SPL minus that "
                             "folder's, paired by episode")


def shard(text: str) -> tuple[int, int]:
    """`--shard I/N` -> (I, N), 0 <= I < N."""
    try:
        index, count = (int(part) for part in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--shard {text!r}: expected I/N, e.g. 0/2") from None
    if not 0 <= index < count:
        raise argparse.ArgumentTypeError(f"--shard {text!r}: needs 0 <= I < N")
    return index, count


def _settings_and_methods(args) -> tuple[NavSettings, list[str]]:
    methods = [m.strip() for m in (args.methods or DEFAULT_METHODS[args.task]).split(",") if m.strip()]
    if "cem" in methods:  # --predictions decides which CEM rows run
        at = methods.index("cem")
        methods[at:at + 1] = [m for m in PREDICTIONS[args.predictions] if m == "cem" or m not in methods]
    unknown = sorted(set(methods) - set(METHODS))
    if unknown or not methods:
        raise DataError(f"--methods: unknown {', '.join(unknown) or '(none given)'}; choose from {', '.join(METHODS)}")
    if args.episodes < 1 or args.time_limit <= 0 or args.replan_period <= 0 or args.execute_steps < 1:
        raise DataError("--episodes and --execute-steps must be at least 1; --time-limit and --replan-period positive")
    settings = NavSettings(time_limit_s=args.time_limit, replan_period_s=args.replan_period,
                           execute_steps=args.execute_steps,
                           candidates=args.candidates, top_k=args.top_k, iterations=args.iterations,
                           motion_prior_weight=args.motion_prior_weight, euler_steps=args.euler_steps,
                           stop_margin=args.stop_margin, stop_threshold=args.stop_threshold,
                           goal_score=args.goal_score, scan=args.scan, clearance_m=args.clearance)
    PlanConfig(candidates=settings.candidates, top_k=settings.top_k, iterations=settings.iterations,
               motion_prior_weight=settings.motion_prior_weight)  # validates them
    return settings, methods


def load_records(out: Path, identity: dict) -> list[dict]:
    """Episodes already run with these settings; another run's folder is refused rather than mixed in."""
    settings_file, records_file = out / "settings.json", out / "episodes.jsonl"
    if settings_file.is_file():
        saved = json.loads(settings_file.read_text())
        if saved != identity:
            changed = sorted(k for k in identity.keys() | saved.keys() if identity.get(k) != saved.get(k))
            raise DataError(f"{out} holds a nav-eval run with other settings ({', '.join(changed)}); "
                            "pass another --out or delete that folder")
    out.mkdir(parents=True, exist_ok=True)
    settings_file.write_text(json.dumps(identity, indent=1) + "\n")
    if not records_file.is_file():
        return []
    return [json.loads(line) for line in records_file.read_text().splitlines() if line.strip()]


def run(args: argparse.Namespace) -> int:
    from nwm_core.sim.pictures import episode_gif, plot_episode  # matplotlib only here

    torch.set_num_threads(args.threads)
    settings, methods = _settings_and_methods(args)
    samples = {"cem", "cem_truth", "cem_true_distance", "random"}  # the methods that sample the checkpoint's prior
    trained = load_trained_model(args.checkpoint) if samples & set(methods) else None
    distance = (load_goal_distance(args.goal_distance, trained.representation_name)
                if trained and settings.goal_score == "learned" else None)
    model = describe(trained) if trained else "no model (baselines only)"
    sha256 = json.loads(checkpoint_paths(trained.source)[1].read_text())["sha256"] if trained else None
    identity = {"settings": asdict(settings), "split": args.split, "checkpoint": trained.source if trained else None,
                "checkpoint_sha256": sha256}
    if distance is not None:
        identity["goal_distance_sha256"] = json.loads(
            checkpoint_paths(args.goal_distance or DEFAULT_GOAL_DISTANCE)[1].read_text())["sha256"]
    routes = args.task == "route"
    from nwm_core.evaluate.route_navigation import ROUTE_METHODS, make_route_policy, run_route_episode  # imports this
    goal_range = tuple(args.goal_range or (ROUTE_RANGE_M if routes else GOAL_RANGE_M))
    if not 0 < goal_range[0] < goal_range[1]:
        raise DataError(f"--goal-range needs 0 < MIN_M < MAX_M, got {goal_range[0]:g} {goal_range[1]:g}")
    if args.paired_with and not (args.paired_with / "episodes.jsonl").is_file():  # before the episodes run
        raise DataError(f"--paired-with {args.paired_with}: no nav-eval episodes.jsonl there")
    if goal_range != GOAL_RANGE_M:  # another task set: its own folder (the default's folders predate the option)
        identity["goal_range_m"] = list(goal_range)
    if routes:
        tracker = replace(default_tracker(settings.goal_score, distance), relocalise=args.relocalise,
                          rejoin_m=args.rejoin, rejoin_deg=args.rejoin_deg)
        identity["task"], identity["tracker"] = "route", asdict(tracker)
        if set(methods) - set(ROUTE_METHODS):
            raise DataError(f"--task route runs {', '.join(ROUTE_METHODS)}; drop "
                            f"{', '.join(sorted(set(methods) - set(ROUTE_METHODS)))}")
    records = load_records(args.out, identity)
    done = {(r["method"], r["seed"]) for r in records}
    first_seed = SPLITS[args.split]
    seeds = range(first_seed, first_seed + args.episodes)
    index, count = args.shard
    todo = [(seed, m) for seed in seeds for m in methods
            if (m, seed) not in done and (seed - first_seed) % count == index]
    print(f"nav-eval {model}: {args.episodes} episodes x {len(methods)} methods, {len(todo)} to run "
          f"({len(done)} already in {args.out / 'episodes.jsonl'})", flush=True)
    tasks: dict[int, tuple] = {}

    def task_of(seed: int) -> tuple[World, NavigationTask | RouteTask, Route | None]:
        """The world, the task and (route task) the route the oracle taught; the route's final node is the goal."""
        if seed not in tasks:
            if routes:
                world, task = route_task(seed, *goal_range)
                route = teach_route(world, task, settings.camera, trained.representation_name if trained else "none")
                tasks[seed] = world, replace(task, goal=route.poses[-1]), route
            else:
                tasks[seed] = (*navigation_task(seed, *goal_range), None)
        return tasks[seed]

    # unbuffered, one write per record: shards appending to one file interleave whole lines
    with (args.out / "episodes.jsonl").open("ab", buffering=0) as log:
        for seed, method in tqdm(todo, desc="nav-eval", unit="episode"):
            world, task, route = task_of(seed)
            if routes:
                policy = make_route_policy(method, task, route, settings, trained, distance, tracker)
                record = run_route_episode(world, task, route, policy, settings, method)
            else:
                record = run_episode(world, task, make_policy(method, world, task, settings, trained, distance),
                                     settings, method)
            records.append(record)
            log.write((json.dumps(record) + "\n").encode())
    if count > 1:
        print(f"shard {index}/{count} done: run the command without --shard for the pictures and the report")
        return 0
    records = [r for r in records if r["seed"] in seeds and r["method"] in methods]
    fresh = {seed for seed, _ in todo}  # pictures of episodes run before are already drawn
    for index, seed in enumerate(seeds):
        picture = args.out / f"episode_{seed}.png"
        if seed not in fresh and picture.is_file():
            continue
        world, task, route = task_of(seed)
        nodes = None if route is None else route.poses
        episode = {r["method"]: r for r in records if r["seed"] == seed}
        plot_episode(picture, world, task, episode, settings.camera, nodes)
        if index < args.gif_episodes:
            shown = next((m for m in ("cem", "cem_truth") if m in episode), methods[0])
            episode_gif(args.out / f"episode_{seed}_{shown}.gif", world, task, episode[shown], settings.camera,
                        nodes=nodes)
    report = {"model": model, "checkpoint": identity["checkpoint"], "episodes": args.episodes, "methods": methods,
              "settings": asdict(settings), "split": args.split, "first_seed": first_seed, "goal_range_m": goal_range,
              "task": args.task,
              "tasks": [task_of(s)[1].to_dict() for s in seeds],
              "summary": summarise(records, methods)}
    if args.paired_with:
        report["paired_with"] = paired_with(records, args.paired_with)
    (args.out / "nav_eval.json").write_text(json.dumps(report, indent=1) + "\n")
    (args.out / "nav_eval.md").write_text(markdown(report))
    print((args.out / "nav_eval.md").read_text())
    return 0

"""`nwm nav-eval --task route`: teach a route in each held-out world, then repeat it from a perturbed start.

In each world (`sim.tasks.route_task`: a 6-20 m shortest path with a corner or more) the oracle drives the
route once while it is recorded (`route.teach.teach_route`, a node every metre or 30 degrees); the repeat
starts up to 0.5 m and 20 degrees off the taught start and follows the route through `RoutePolicy`: every
camera frame is localised among the route's nodes (`route.tracker.RouteTracker`) and every re-plan is CEM
toward the subgoal node's frame, through the same Predictor, follower and scan filter as goal navigation.
With `--scan` the route's nodes carry the scans taught with them and the robot stops at the final node by scan
matching (`RouteTracker`'s arrival), docking by metres once its scan matches the final node's; without, by the
view. With `--scan` the tracker's dead reckoning is also held to the route by scan matching (`--no-relocalise`:
not), and a robot that pose puts more than `--rejoin` (0.75 m) off the taught path plans back by metres.
Success = ending within 0.5 m and 30 degrees of the final node's pose; nodes missed = taught nodes the
repeat never came within 0.5 m of; the time limit is 10 s plus 3 s per metre of the shortest path.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from nwm_core.evaluate.navigation import NavSettings, Replanning, Oracle, robot_scan, run_episode
from nwm_core.planning import PlanConfig
from nwm_core.planning.cem import goal_scorer
from nwm_core.planning.true_forecast import TrueForecast
from nwm_core.route.folder import Route
from nwm_core.route.tracker import RouteTracker, TrackerConfig, default_tracker, encode_nodes
from nwm_core.serving import Predictor
from nwm_core.sim.robot import Limits, SimRobot
from nwm_core.sim.tasks import RouteTask

ROUTE_METHODS = ("cem", "cem_truth", "oracle")


class RoutePolicy(Replanning):
    """Repeat a taught route: localise each frame among its nodes, CEM toward the subgoal node, stop at the last
    node (`RouteTracker.arrived`) or when lost. `truth`: the renderer's views stand in for the model's."""

    uses_camera = True

    def __init__(self, predictor: Predictor, route: Route, settings: NavSettings, truth: bool = False,
                 tracker: TrackerConfig | None = None, distance=None, start_node: int | None = 0):
        super().__init__(settings)
        self.predictor, self.route, self.truth = predictor, route, truth
        nodes = encode_nodes(route.frames, predictor.representation.encode)
        self.tracker = RouteTracker(nodes, goal_scorer(PlanConfig(goal_score=settings.goal_score), distance),
                                    tracker or default_tracker(settings.goal_score, distance, route.spacing_m),
                                    start=start_node, node_poses=route.poses, spacing_m=route.spacing_m,
                                    spacing_deg=route.spacing_deg, node_scans=route.scans if settings.scan else None)
        self.unsafe = 0
        self.rejoin_plans = 0  # plans made by metres back to the taught path (`TrackerConfig.rejoin_m`)
        self.localised: list[int] = []  # the nearest node of every frame

    def observe(self, now: float, robot: SimRobot, frame: np.ndarray) -> None:
        """Localise the frame (with the scan taken with it, `--scan`); arriving stops the robot at this frame, not
        at the next re-plan, which at 0.5 m/s would be up to half a metre on."""
        view = self.predictor.add_frame(frame, int(round(now * 1e9)), robot.pose)
        where = self.tracker.update(view, robot.pose, robot_scan(robot) if self.settings.scan else None)
        self.localised.append(where.node)
        if where.arrived:
            self.arrived, self.stop_reason = True, "arrived"
            self.follower.stop()

    def replan(self, robot: SimRobot) -> np.ndarray | None:
        s, where = self.settings, self.tracker.latest
        if where.arrived or where.lost:
            self.stop_reason = "arrived" if where.arrived else "lost"
            return None
        forecast = TrueForecast(robot.renderer, self.predictor.representation.encode, robot.pose) if self.truth \
            else None
        plan = self.predictor.plan(self.route.frames[where.subgoal], num_candidates=s.candidates, top_k=s.top_k,
                                   iterations=s.iterations, euler_steps=s.euler_steps or None,
                                   velocity=tuple(robot.twist), motion_prior_weight=s.motion_prior_weight,
                                   goal_score=s.goal_score, obstacles=robot_scan(robot) if s.scan else None,
                                   clearance_m=s.clearance_m, forecast=forecast, goal_pose=where.metric_goal)
        self.plan_s += plan.compute_ms / 1e3
        self.unsafe += plan.unsafe
        self.rejoin_plans += where.rejoin is not None
        return plan.actions


def route_settings(settings: NavSettings, task: RouteTask) -> NavSettings:
    """The episode's settings: its time limit grows with the route (10 s + 3 s per shortest-path metre)."""
    return replace(settings, time_limit_s=10.0 + 3.0 * task.shortest_m)


def make_route_policy(method: str, task: RouteTask, route: Route, settings: NavSettings, trained, distance=None,
                      tracker: TrackerConfig | None = None):
    """`tracker`: the repeat's tracker (default: the goal score's, `default_tracker`)."""
    if method == "oracle":
        return Oracle(task, Limits())
    return RoutePolicy(Predictor(trained, goal_distance=distance), route, settings, truth=method == "cem_truth",
                       tracker=tracker, distance=distance)


def run_route_episode(world, task: RouteTask, route: Route, policy, settings: NavSettings, method: str) -> dict:
    """`run_episode` on the route's final node, with the route's own figures: nodes, nodes missed, localisation."""
    settings = route_settings(settings, task)
    record = run_episode(world, replace(task, goal=route.poses[-1]), policy, settings, method)
    poses = np.array(record["poses"])
    near = np.linalg.norm(route.poses[:, None, :2] - poses[None, :, :2], axis=-1).min(axis=1)
    record.update(nodes=len(route), nodes_missed=int((near > settings.success_m).sum()), route_m=route.length_m,
                  localised=getattr(policy, "localised", None), rejoin_plans=getattr(policy, "rejoin_plans", 0))
    return record

"""nwm_node's ~/follow_route action: teach and repeat, a taught route followed node by node to its goal node.

A mixin of `NwmNode`, beside `plan_action`. The route is a folder (`nwm_core.route.load_route`, checked against
the model's representation and the camera's frame size) or inline frames in driving order (poses unknown: the
tracker takes them a spacing apart). As `nav-eval --task route` (`evaluate.route_navigation.RoutePolicy`) does,
every frame that enters the history is localised among a window of the route's nodes by the node's goal score,
odometry carrying progress (`route.tracker.RouteTracker`), as it comes between re-plans; the loop stops when the
goal node is reached (by scan matching against the goal node's taught scan where the route has scans and `scan_topic`
is set, else by the view) or the robot is lost (every window node scored worse than `route_lost_score` for
`route_lost_views` frames in a row, no scan match holding its pose) and otherwise plans with CEM toward the
subgoal, `route_lookahead` nodes ahead, clear of the scan where one is subscribed. Each plan goes out as
feedback (path and actions) for a follower to execute, and on `~/plan`.

One goal at a time, shared with ~/plan_trajectory: a route or plan goal while either is accepted is rejected.
A goal is canceled between CEM iterations and between re-plans, and aborted when the node leaves the active
state or shuts down. A route that cannot be followed (missing frames, another size or representation, an empty
list, a malformed manifest) is aborted with the reason; the node keeps serving.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import replace

import numpy as np
import torch
from rclpy.action import ActionServer, GoalResponse
from rcl_interfaces.msg import ParameterDescriptor

from nwm_core.errors import NwmError
from nwm_core.planning.cem import PlanConfig, goal_scorer
from nwm_core.route import Localisation, Route, RouteCamera, RouteError, RouteTracker, TrackerConfig, \
    default_tracker, encode_nodes, load_route
from nwm_core.serving import Predictor
from nwm_msgs.action import FollowRoute
from nwm_ros.conversions import array_to_action_sequence, image_to_rgb, stamp_to_ns
from nwm_ros.parameters import float_range, int_range, read_only
from nwm_ros.plan_action import PlanCanceled

ARRIVED, LOST, CANCELED, ERROR = "arrived", "lost", "canceled", "error"  # FollowRoute's stop_reason
VIEWS_KEPT = 64  # frames waiting to be localised: 16 s at 4 Hz, far more than one re-plan takes
WAIT_SLICE_S = 0.05  # how often a waiting loop looks for a cancel
_TRACKER = TrackerConfig()

PARAMETERS = {
    "route_action_name": ("~/follow_route", read_only("name of the FollowRoute action server (rclpy applies no -r "
                                                      "remap to action names; set this instead)")),
    "route_replan_period_s": (1.0, float_range("a route re-plans toward its subgoal this often (at most one plan at "
                                               "a time: on a slow CPU the period is the planning time)", 0.1, 60.0)),
    "route_window_back": (_TRACKER.window_back, int_range("without odometry: route nodes behind the last one a view "
                                                          "is compared with", 0, 100)),
    "route_window_ahead": (_TRACKER.window_ahead, int_range("route nodes ahead of the last one a view is compared "
                                                            "with without odometry; with it, how far ahead dead "
                                                            "reckoning looks for the node the robot is at (the view "
                                                            "then chooses among it and its two neighbours)", 0, 100)),
    "route_lookahead": (_TRACKER.lookahead, int_range("the subgoal a route plans toward: this many nodes past the "
                                                      "nearest one", 1, 100)),
    "route_lost_score": (0.0, float_range("a view whose every window node scores worse than this is off the route, "
                                          "in goal_score's units; 0 = the goal score's default (cosine: 0.5 of 1 - "
                                          "the pooled cosine; learned: 4 spacings, 4 m at 1 m)", 0.0, 100.0)),
    "route_lost_views": (_TRACKER.lost_views, int_range("this many views off the route in a row and the route stops "
                                                        "as lost (frames at sample_rate_hz)", 1, 1000)),
    "route_arrival_score": (0.0, float_range("the goal node is reached when it is the nearest and the view scores at "
                                             "most this against it; 0 = the goal score's calibrated threshold (0.04 "
                                             "for cosine, the goal distance's arrival_m for learned)", 0.0, 100.0)),
    "route_scan_arrival_m": (_TRACKER.scan_arrival_m, float_range("a route with scans (and scan_topic set) has arrived "
                                                                  "when the scan match puts the robot this close to "
                                                                  "the goal node's pose (m)", 0.01, 10.0)),
    "route_scan_arrival_deg": (_TRACKER.scan_arrival_deg, float_range(
        "and within this of the goal node's heading (degrees, scan matching)", 0.1, 180.0)),
    "route_scan_relocalise": (_TRACKER.relocalise, ParameterDescriptor(
        description="a route with scans (and scan_topic set): match each scan to the nearest node's to hold dead "
                    "reckoning to the route (a start off the taught one, odometry that drifts) and tell how far off "
                    "the taught path the robot is (route_rejoin_m); off: dead reckoning from the start node")),
    "route_rejoin_m": (_TRACKER.rejoin_m, float_range("a robot held by route_scan_relocalise more than this off the "
                                                      "taught path (m) plans back to its subgoal node's pose by "
                                                      "metres until back within half of it; 0 = off, and so are "
                                                      "route_rejoin_deg and planning by metres where the view matches "
                                                      "no node (on held-out sim routes it raised success: "
                                                      "docs/results.md)", 0.0, 10.0)),
    "route_rejoin_deg": (_TRACKER.rejoin_deg, float_range("with route_rejoin_m: a robot held facing more than this "
                                                          "from the route's heading (degrees) plans back by metres "
                                                          "too, until within half of it; 180 = never", 1.0, 180.0)),
    "route_scan_fitness": (_TRACKER.scan_fitness, float_range("a scan match holds (arrival, docking) when this share "
                                                              "of the live returns pairs with the goal node's scan",
                                                              0.05, 1.0)),
}


class RouteViews:
    """The latents of the frames that entered the history since the route loop last took them (encoded once, by
    `Predictor.add_frame`), with their odometry poses (None: unknown). Frame intake adds every kept frame; only
    while a route is followed are they kept."""

    def __init__(self, limit: int = VIEWS_KEPT):
        self._lock = threading.Lock()
        self._views: deque[tuple[torch.Tensor, np.ndarray | None]] = deque(maxlen=limit)
        self._open = False

    def add(self, latent: torch.Tensor, pose: np.ndarray | None) -> None:
        with self._lock:
            if self._open:
                self._views.append((latent, None if pose is None else np.array(pose, dtype=np.float64)))

    def open(self) -> None:
        with self._lock:
            self._views.clear()
            self._open = True

    def close(self) -> None:
        with self._lock:
            self._views.clear()
            self._open = False

    def take(self) -> list[tuple[torch.Tensor, np.ndarray | None]]:
        with self._lock:
            views = list(self._views)
            self._views.clear()
        return views


class RouteRun:
    """One goal's route and where on it the robot is: each view localised with its odometry pose
    (`RouteTracker.update`; dead reckoning over the node poses where the route has them), and the distance driven."""

    def __init__(self, route: Route, poses_known: bool, predictor: Predictor, score, config: TrackerConfig,
                 start: int | None, goal: int | None, scans: bool = False):
        self.route, self.poses_known = route, poses_known
        nodes = encode_nodes(route.frames, predictor.representation.encode).to(predictor.device)
        self.tracker = RouteTracker(nodes, score, config, start=start, goal=goal,
                                    node_poses=route.poses if poses_known else None, spacing_m=route.spacing_m,
                                    spacing_deg=route.spacing_deg, node_scans=route.scans if scans else None)
        self.view: torch.Tensor | None = None  # the newest view's latent
        self.last_pose: np.ndarray | None = None
        self.distance_m = 0.0
        self.plans = 0

    def observe(self, views: list[tuple[torch.Tensor, np.ndarray | None]],
                scan: np.ndarray | None = None) -> Localisation | None:
        """Localise `views` (latent, odometry pose or None) in order, the newest with `scan` (P, 2), the newest
        scan's returns in the newest frame's robot frame (None: none); the newest localisation (None before the
        first view)."""
        for index, (latent, pose) in enumerate(views):
            if pose is not None:
                if self.last_pose is not None:
                    self.distance_m += float(np.linalg.norm(pose[:2] - self.last_pose[:2]))
                self.last_pose = pose
            self.view = latent
            self.tracker.update(latent, pose, scan if index == len(views) - 1 else None)
        return self.tracker.latest

    def subgoal_score(self, where: Localisation) -> float:
        return float(self.tracker.scores(self.view, np.array([where.subgoal]))[0])

    def progress(self, node: int) -> float:
        """0..1 along the route from its first node to the goal node (by node count where poses are unknown)."""
        goal = self.tracker.goal
        along = self.route.along_m if self.poses_known else np.arange(len(self.route), dtype=np.float64)
        return float(along[node] / along[goal]) if along[goal] > 0 else float(node >= goal)

    @property
    def node(self) -> int:
        return -1 if self.tracker.node is None else int(self.tracker.node)


class RouteAction:
    def _route_server(self, name: str) -> ActionServer:
        return self._action_server(FollowRoute, name, "route_action_name", "~/follow_route", self.on_follow_route,
                                   self._on_route_goal)

    def _on_route_goal(self, goal) -> GoalResponse:
        return self._claim_model("route")

    def on_follow_route(self, goal_handle):
        try:
            return self._follow_route(goal_handle)
        finally:
            self.route_views.close()
            with self._plan_slot:
                self._plan_busy = False

    def _follow_route(self, goal_handle):
        goal = goal_handle.request
        self.counters["requests"] += 1
        run, why = None, ""
        try:
            predictor = self._ready_predictor()
            self._check_plan_counts(goal)
            route, poses_known = self._goal_route(goal, predictor)
            self.route_views.open()  # from here on every kept frame is localised
            run = RouteRun(route, poses_known, predictor, *self._route_scoring(predictor, route),
                           start=None if goal.start_node < 0 else goal.start_node,
                           goal=None if goal.goal_node < 0 else goal.goal_node,
                           scans=self.scan_intake.enabled and route.scans is not None)
            self.get_logger().info(f"following {route.source}: {len(route)} nodes, {route.length_m:.1f} m")
            where = self._drive_route(goal_handle, run)
        except PlanCanceled as canceled:
            self.counters["routes_canceled"] += 1
            goal_handle.canceled()
            return self._route_result(run, False, CANCELED, str(canceled))
        except NwmError as error:  # RouteError, RequestError (start or goal node), Interrupted, not ready
            self.counters["requests_failed"] += 1
            goal_handle.abort()
            self.get_logger().warning(f"route aborted: {error}")
            return self._route_result(run, False, ERROR, str(error))
        if where.arrived:
            goal_handle.succeed()
            match = where.goal_match
            why = (f"reached goal node {run.tracker.goal} (score {where.score:.3f})" if match is None else
                   f"reached goal node {run.tracker.goal}: {match.metres:.2f} m and {match.degrees:.0f} deg from "
                   f"its pose by scan matching ({match.fitness:.0%} of the returns paired)")
            return self._route_result(run, True, ARRIVED, why)
        self.counters["routes_lost"] += 1
        goal_handle.abort()
        config = run.tracker.config
        why = (f"lost near node {where.node}: every node of the window scored worse than {config.lost_score:g} "
               f"(route_lost_score) for {config.lost_views} views in a row")
        self.get_logger().warning(f"route stopped: {why}")
        return self._route_result(run, False, LOST, why)

    def _route_scoring(self, predictor: Predictor, route: Route) -> tuple:
        """The tracker's goal score (the node's goal_score, as CEM's) and its config: the score's defaults
        (`default_tracker`), the parameters set over them."""
        goal_score = self.param("goal_score")
        distance = predictor.goal_distance if goal_score == "learned" else None
        defaults = default_tracker(goal_score, distance, route.spacing_m)
        config = replace(defaults, window_back=self.param("route_window_back"),
                         window_ahead=self.param("route_window_ahead"), lookahead=self.param("route_lookahead"),
                         lost_score=self.param("route_lost_score") or defaults.lost_score,
                         lost_views=self.param("route_lost_views"),
                         arrival_score=self.param("route_arrival_score") or defaults.arrival_score,
                         scan_arrival_m=self.param("route_scan_arrival_m"),
                         scan_arrival_deg=self.param("route_scan_arrival_deg"),
                         scan_fitness=self.param("route_scan_fitness"),
                         relocalise=self.param("route_scan_relocalise"), rejoin_m=self.param("route_rejoin_m"),
                         rejoin_deg=self.param("route_rejoin_deg"))
        return goal_scorer(PlanConfig(goal_score=goal_score), distance), config

    def _goal_route(self, goal, predictor: Predictor) -> tuple[Route, bool]:
        """The goal's route, checked against the model and the camera; whether its node poses are known."""
        shape = predictor.snapshot().frame_shape  # (H, W, 3) of the camera frames in the history
        representation = predictor.trained.representation_name
        if goal.route_folder:
            if goal.images:
                raise RouteError("a route is route_folder or images, not both")
            return load_route(goal.route_folder, representation, (shape[1], shape[0])), True
        if not goal.images:
            raise RouteError("no route: route_folder is empty and images has no frames")
        frames = []
        for index, image in enumerate(goal.images):
            rgb = image_to_rgb(image, self.param("max_image_bytes"), f"route image {index}")
            if rgb.shape != shape:
                raise RouteError(f"inline route: image {index} is {rgb.shape[1]}x{rgb.shape[0]}, the camera sends "
                                 f"{shape[1]}x{shape[0]}")
            frames.append(rgb)
        stamps = np.array([stamp_to_ns(image.header.stamp) for image in goal.images], dtype=np.int64)
        # the camera's field of view is the stream's; an inline route is never saved, so it is only a record
        camera = RouteCamera(shape[1], shape[0], predictor.fov_degrees)
        return Route(np.stack(frames), np.zeros((len(frames), 3)), stamps, camera, representation,
                     source="inline route"), False

    def _drive_route(self, goal_handle, run: RouteRun) -> Localisation:
        """Localise and re-plan until the goal node is reached or the robot is lost; raises PlanCanceled or
        NwmError."""
        def between_iterations(iteration: int, best: float) -> None:
            self._route_check(goal_handle)

        wait_s = self.param("stale_error_s")
        while True:
            started = time.monotonic()
            where = self._localise(run)
            while where is None:  # the first frame after the goal came
                self._route_wait(goal_handle, time.monotonic() + WAIT_SLICE_S)
                if time.monotonic() - started > wait_s:
                    raise NwmError(f"no camera frame entered the history for {wait_s:g} s (stale_error_s): "
                                   "nothing to localise on the route")
                where = self._localise(run)
            if where.arrived or where.lost:
                return where
            _, plan, scan = self._plan_toward(run.route.frames[where.subgoal], goal_handle.request, goal_handle,
                                              between_iterations, goal_pose=where.metric_goal)
            self.scan_intake.report(scan, plan)
            run.plans += 1
            self.counters["route_rejoin_plans"] += where.rejoin is not None
            path, _ = self._plan_path(plan)
            goal_handle.publish_feedback(FollowRoute.Feedback(
                current_node=where.node, subgoal_node=where.subgoal, node_score=where.score,
                subgoal_score=run.subgoal_score(where), progress=run.progress(where.node),
                distance_m=run.distance_m, plans=run.plans, path=path,
                actions=array_to_action_sequence(plan.actions)))
            if self.state_label == "active" and self.plan_publisher is not None:
                self.plan_publisher.publish(path)
            where = self._route_wait(goal_handle, started + self.param("route_replan_period_s"), run)
            if where is not None and (where.arrived or where.lost):
                return where

    def _localise(self, run: RouteRun) -> Localisation | None:
        """`run.observe` of the frames that entered the history since the last call, the newest with the newest
        scan where the route uses scans (the scan intake's returns relative to the newest history frame)."""
        views = self.route_views.take()
        scan = None
        if views and run.tracker.node_scans is not None:
            scan = self.scan_intake.check(self._ready_predictor().snapshot()).obstacles
        return run.observe(views, scan)

    def _route_check(self, goal_handle) -> None:
        if goal_handle.is_cancel_requested:
            raise PlanCanceled("canceled while following the route")
        if self.state_label != "active":
            raise NwmError(f"node {self.state_label} while following the route")

    def _route_wait(self, goal_handle, until: float, run: RouteRun | None = None) -> Localisation | None:
        """Sleep until the monotonic time `until`, looking for a cancel and deactivation meanwhile; given `run`,
        localise each frame as it comes and return early when one arrives or is lost (a robot passing the goal
        node between re-plans stops there, not a re-plan later). The newest localisation, or None."""
        where = None
        while True:
            self._route_check(goal_handle)
            if run is not None:
                where = self._localise(run)
                if where is not None and (where.arrived or where.lost):
                    return where
            left = until - time.monotonic()
            if left <= 0:
                return where
            time.sleep(min(left, WAIT_SLICE_S))

    def _route_result(self, run: RouteRun | None, success: bool, stop_reason: str, message: str):
        result = FollowRoute.Result(success=success, stop_reason=stop_reason, message=message, reached_node=-1)
        if run is not None:
            result.reached_node, result.distance_m = run.node, float(run.distance_m)
            result.message += f"; {run.plans} plans, {run.distance_m:.2f} m driven"
        return result

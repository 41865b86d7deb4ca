"""Where on a taught route the robot is, and which node to plan toward: teach and repeat's localisation.

As in the visualnav-transformer family's `navigate`, every camera view is compared with a window of
route nodes around the last one (`window_back` behind, `window_ahead` ahead) by the planner's own goal
score (`planning.cem.goal_scorer`: the pooled cosine, or the learned goal distance); the nearest node is
where the robot is, and the subgoal it plans toward is `lookahead` nodes past it, so the plan never aims at a
node it is standing on and a 1 m spacing keeps every subgoal within the world model's 2 s horizon.

- Odometry carries progress: dead reckoning from the start node says which node the robot is nearest
  (`odometry_node`, never going back), and the view chooses among it and its two neighbours. The pooled score prefers
  the node ahead of a view (it sees the same things, larger): without odometry one view 3 m short of the goal
  localised at the goal and the robot aimed 7 m away; re-anchoring dead reckoning at each view's node compounded
  that lean node by node. Routes without node poses count the distance driven instead.
- Scans hold dead reckoning to the route (`relocalise`). Dead reckoning alone carries the start's error along
  the route: a start 20 degrees off the taught heading, read as the start node's pose, puts the dead-reckoned
  pose 3.4 m from the robot after 10 m (on logged tuning repeats its error is a median 0.77 m, with scans
  0.005 m). Alone it did not change success on held-out sim routes, whose odometry is exact (paired 0.00
  [-0.12, 0.12] with the model, docs/results.md); with rejoin below it is the default. Where the route was taught
  with scans, `relocalise` is on and the robot has a scan, each live scan is matched to the scan of the node
  nearest the dead-reckoned pose (`route.scan_match`, from that pose in the node's frame), and a match that holds
  (`scan_fitness`) and moves the estimate less than `relocalise_m` / `relocalise_deg` replaces it: lidar teach and
  repeat's localisation against the taught map. A scan match is metric, with no lean ahead: it is the view's node,
  not the scan's pose, that must never re-anchor dead reckoning.
  While a match holds, the node odometry gives may also go back (a robot that turned and drove back is planned on
  from where it is) and the goal node's match starts from the dead-reckoned pose.
- Rejoin (`rejoin_m`; it acts only where `relocalise` holds the pose: nothing else says how far off the path the
  robot is): where a scan match holds the pose and it is more than `rejoin_m` off the taught path, the subgoal is
  `lookahead` nodes past the odometry's node and the follower plans to its pose by metres (`Localisation.rejoin`)
  until back within half of `rejoin_m`. The repeats that failed on tuning routes left the path in open space (a
  turn away at a corner, a loop) and the subgoal's view did not bring them back; on held-out routes with the model
  rejoin raised success from 0.60 to 0.84 (paired +0.24 [0.12, 0.38]). It also plans by metres where the robot
  faces more than `rejoin_deg` from the route's heading (robots turned round beside the path drove back along it by
  the view), and where the view matches no window node (`lost_score`) while the scan holds the pose: a robot
  facing a corner's wall knows where it is, so such views never count toward lost. The margin of half the limits
  keeps a robot at a limit from switching between the view and the metres every frame (docs/results.md).
- Start: a given node, or "localise" (`start=None`): the first view is compared with every node.
- Lost: every node of the window scores worse than `lost_score` for `lost_views` views in a row, without a scan
  match holding the pose (rejoin on); the follower stops with that reason rather than wander (one bad view, a
  person walking past, is not lost).
- Arrived: the goal node is the nearest and the view scores within `arrival_score` of it (the arrival rule
  of `planning.arrival`, on the final node only: intermediate nodes are passed, never stopped at). Where the goal
  node was taught with a range scan and the robot has one, the scan decides instead: once odometry or the view
  puts the robot within a node of the goal, every live scan is matched to the goal node's (`route.scan_match`),
  and the robot has arrived when the match holds (`scan_fitness` of its points paired) and puts it within
  `scan_arrival_m` and `scan_arrival_deg` of the goal node's pose: half the radius and angle `nav-eval` counts as
  success. The view cannot do this: a view 0.75 m beside the goal node scores like one 0.25 m from it, and at the
  cosine's threshold it recognises only 16 % of the poses within 0.5 m and 10 degrees of it (tuning routes,
  docs/results.md). Each match starts from the previous one carried by odometry, or from the goal node's pose;
  a frame without a scan does not arrive (the follower subscribes to scans to use a route's). While a match
  holds, `Localisation.dock` is the goal node's pose in the robot's frame: the follower docks there by metres
  (`planning.plan`'s `goal_pose`) rather than by a view score that cannot see the last metre.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import torch

from nwm_core.data.trajectory import compose_pose, relative_pose, wrap_angle
from nwm_core.errors import RequestError
from nwm_core.planning.arrival import STOP_THRESHOLD, default_threshold
from nwm_core.route.folder import SPACING_DEG, SPACING_M
from nwm_core.route.scan_match import ScanMatch, match_scans


@dataclass(frozen=True)
class TrackerConfig:
    window_back: int = 0
    window_ahead: int = 3
    lookahead: int = 1  # the subgoal: nodes past the nearest one (1 reached the goal region in 6 of 10 tuning routes
    # with true views, 2 in 4 of 10: the score leans to the node ahead, so the nearest is already a little ahead)
    lost_score: float = 0.5  # pooled 1 - cos (`default_tracker`: per score): every window node worse: off the route
    lost_views: int = 8  # consecutive such views (2 s at the camera's 4 Hz) and the robot is lost
    arrival_score: float = STOP_THRESHOLD
    scan_arrival_m: float = 0.25  # with scans: arrived within this of the goal node's pose by scan matching ...
    scan_arrival_deg: float = 15.0  # ... and this of its heading
    scan_fitness: float = 0.7  # a scan match counts when this share of the live points pairs with the node's scan
    relocalise: bool = True  # scans hold dead reckoning to the route (where it has scans and the robot a scan)
    relocalise_m: float = 1.0  # a scan match re-anchors dead reckoning when it moves it less than this ...
    relocalise_deg: float = 30.0  # ... and this (larger: more likely the match converged onto other walls)
    rejoin_m: float = 0.75  # a robot held (relocalise) this far off the taught path plans back to it by metres
    # (0: off; 1.5 times nav-eval's success radius, set from tuning replays: docs/results.md)
    rejoin_deg: float = 90.0  # ... and so does one held facing this far from the route's heading (the route ahead
    # is out of the camera's view, beside or behind it), with rejoin on

    def __post_init__(self):
        if min(self.window_back, self.window_ahead) < 0 or self.lookahead < 1 or self.lost_views < 1:
            raise RequestError(f"route tracking needs windows >= 0 and a lookahead >= 1, got {self}")
        if not (self.scan_arrival_m > 0 and self.scan_arrival_deg > 0 and 0 < self.scan_fitness <= 1
                and self.relocalise_m >= 0 and self.relocalise_deg >= 0 and self.rejoin_m >= 0
                and 0 < self.rejoin_deg <= 180):
            raise RequestError(f"scan arrival needs positive limits and a fitness in (0, 1], relocalisation and "
                               f"rejoin limits >= 0 and rejoin_deg in (0, 180], got {self}")


def default_tracker(goal_score: str, distance=None, spacing_m: float = SPACING_M) -> TrackerConfig:
    """The tracker of a goal score: the cosine's thresholds, or for the learned distance (metres) arrival at its
    calibrated `arrival_m` and lost when even the nearest window node is estimated farther than the window spans
    (`window_ahead + 1` spacings: 4 m; on real frames its best node is a median 1.6 m away, `nwm route-eval`)."""
    config = TrackerConfig(arrival_score=default_threshold(goal_score, distance))
    if goal_score == "learned":
        config = replace(config, lost_score=(config.window_ahead + 1) * spacing_m)
    return config


@torch.inference_mode()
def encode_nodes(frames: np.ndarray, encode: Callable[[np.ndarray], torch.Tensor], batch: int = 32) -> torch.Tensor:
    """(N, C, 16, 16) latents of a route's node frames (N, H, W, 3), `encode`d in batches."""
    return torch.cat([encode(frames[i:i + batch]) for i in range(0, len(frames), batch)])


@dataclass(frozen=True)
class Localisation:
    node: int  # the nearest route node
    score: float  # the view's goal score against it
    subgoal: int  # the node to plan toward
    lost: bool
    arrived: bool
    goal_match: ScanMatch | None = None  # the live scan matched to the goal node's, once near it (routes with scans)
    dock: np.ndarray | None = None  # (3,) the goal node's pose in the robot's frame, where the match holds
    rejoin: np.ndarray | None = None  # (3,) the subgoal node's pose in the robot's frame, when held off the path
    # and not docking

    @property
    def metric_goal(self) -> np.ndarray | None:
        """The pose to plan toward by metres (`planning.plan`'s `goal_pose`) instead of the subgoal's view: the
        goal node's to dock, else the subgoal's to rejoin the path; None: plan by the view."""
        return self.dock if self.dock is not None else self.rejoin


class RouteTracker:
    """Localises views among `nodes` (N, C, 16, 16) route latents; `score(latents (M, C, 16, 16), goal (C, 16, 16))
    -> (M,)`, lower is nearer. `goal`: the last node to follow to (default: the route's last). `node_poses` (N, 3):
    the taught odometry of the nodes (a route folder has them; an inline list of frames does not). `node_scans`: each
    node's taught scan, (P, 2) points in its frame (None: arrival by the view alone)."""

    def __init__(self, nodes: torch.Tensor, score: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
                 config: TrackerConfig = TrackerConfig(), start: int | None = None, goal: int | None = None,
                 node_poses: np.ndarray | None = None, spacing_m: float = SPACING_M, spacing_deg: float = SPACING_DEG,
                 node_scans: list[np.ndarray] | None = None):
        self.nodes, self.score, self.config = nodes, score, config
        if node_scans is not None and len(node_scans) != len(nodes):
            raise RequestError(f"{len(node_scans)} node scans for {len(nodes)} route nodes")
        self.node_scans = node_scans
        self.node_poses = None if node_poses is None else np.asarray(node_poses, dtype=np.float64)
        if self.node_poses is not None and self.node_poses.shape != (len(nodes), 3):
            raise RequestError(f"node poses must be ({len(nodes)}, 3), got {self.node_poses.shape}")
        self.spacing_m, self.spacing_deg = spacing_m, spacing_deg
        self.goal = len(nodes) - 1 if goal is None else goal
        if not 0 <= self.goal < len(nodes):
            raise RequestError(f"goal node {self.goal} is not on a route of {len(nodes)} nodes")
        if start is not None and not 0 <= start <= self.goal:
            raise RequestError(f"start node {start} is not on the route's nodes 0-{self.goal}")
        self.node = start  # None: not localised yet
        self.latest: Localisation | None = None
        self.off_route = 0  # consecutive views off the route
        self._on: int | None = None  # the node odometry puts the robot at (`odometry_node`), once it has a start
        self._here: np.ndarray | None = None  # dead reckoning in the route's frame (node poses), from the start node
        self._odometry: np.ndarray | None = None  # the newest odometry pose
        self._driven_m = 0.0  # odometry path length since the start node (routes without node poses)
        self._match: tuple[ScanMatch, np.ndarray | None] | None = None  # the last good goal match, its odometry
        self._held = False  # the newest scan match held dead reckoning to the route (`relocalise`)
        self._rejoining = False  # planning back to the path by metres (`rejoin_m`), until within half of it

    @property
    def route_pose(self) -> np.ndarray | None:
        """(3,) the robot's pose in the route's frame (node poses) by dead reckoning from the start node, held to
        the route by scan matching where it has scans; None before a start or without node poses."""
        return None if self._here is None else self._here.copy()

    def odometry_node(self) -> int | None:
        """The node odometry alone puts the robot at, searched from the previous one to `window_ahead` after it: the
        nearest to the dead-reckoned pose in spacings of position and heading (with node poses; ties ahead), or the
        one the distance driven has reached (without). Dead reckoning runs from the start node on and is never
        snapped to a view's node: the score's lean to the node ahead would compound at every node. While a scan
        match holds it to the route, the search also goes `window_ahead` back: a robot that turned and drove back
        along the route is planned on from where it is, not from the node it had reached."""
        if self._on is None or self._odometry is None:
            return self._on
        first = max(0, self._on - self.config.window_ahead) if self._held else self._on
        ahead = np.arange(first, min(self.goal, self._on + self.config.window_ahead) + 1)
        if self.node_poses is None:
            distance = np.abs(ahead * self.spacing_m - self._driven_m) / self.spacing_m
        else:
            metres = np.linalg.norm(self.node_poses[ahead, :2] - self._here[:2], axis=1) / self.spacing_m
            turns = np.abs(wrap_angle(self.node_poses[ahead, 2] - self._here[2])) / np.radians(self.spacing_deg)
            # in spacings: a node is a metre driven or 30 degrees turned on. The turn saturates at one spacing: it
            # tells apart the nodes of a turn on the spot, but a robot facing away from the route is not nearer a
            # node 4 m on for facing its way (on tuning repeats that jump sent rejoins 4 m ahead)
            distance = np.hypot(metres, np.minimum(turns, 1.0))
        return int(ahead[len(ahead) - 1 - np.argmin(distance[::-1])])

    def window(self) -> np.ndarray:
        """The node indices the next view is compared with: all up to the goal before the first localisation; with
        odometry `odometry_node` and one node either side; without, the current node, `window_back` behind and
        `window_ahead` ahead."""
        if self.node is None:
            return np.arange(self.goal + 1)
        c = self.config
        if self._odometry is None:
            return np.arange(max(0, self.node - c.window_back), min(self.goal, self.node + c.window_ahead) + 1)
        on = self.odometry_node()
        return np.arange(max(0, on - 1), min(self.goal, on + 1) + 1)

    @torch.inference_mode()
    def scores(self, view: torch.Tensor, nodes: np.ndarray) -> np.ndarray:
        """(len(nodes),) the view's goal score against each node: the node is the goal, as when planning to it."""
        return np.array([float(self.score(view[None], self.nodes[int(i)])[0]) for i in nodes])

    def relocalise(self, scan: np.ndarray) -> None:
        """Match the live scan (P, 2) to the taught scan of the node nearest the dead-reckoned pose (within
        `window_ahead` nodes of the odometry's node either way), from that pose in the node's frame; a match that
        holds and moves the estimate less than the config's limits becomes the dead-reckoned pose. A node without a
        scan holds nothing."""
        reach = self.config.window_ahead
        near = np.arange(max(0, self._on - reach), min(len(self.nodes) - 1, self._on + reach) + 1)
        on = int(near[np.argmin(np.linalg.norm(self.node_poses[near, :2] - self._here[:2], axis=1))])
        if not len(self.node_scans[on]):
            self._held = False
            return
        estimate = relative_pose(self.node_poses[on], self._here)  # the robot in the node's frame
        match = match_scans(scan, self.node_scans[on], estimate)
        moved, c = relative_pose(estimate, match.pose), self.config
        self._held = bool(match.fitness >= c.scan_fitness and np.hypot(*moved[:2]) <= c.relocalise_m
                          and np.degrees(abs(moved[2])) <= c.relocalise_deg)
        if self._held:
            self._here = compose_pose(self.node_poses[on], match.pose)

    def match_goal(self, scan: np.ndarray) -> ScanMatch:
        """The live scan (P, 2) matched to the goal node's, from the dead-reckoned pose while a scan match holds it
        to the route, else from the last good match moved by odometry since."""
        initial = None
        if self._held:
            initial = relative_pose(self.node_poses[self.goal], self._here)
        elif self._match is not None:
            match, odometry = self._match
            initial = match.pose if odometry is None or self._odometry is None else \
                compose_pose(match.pose, relative_pose(odometry, self._odometry))
        match = match_scans(scan, self.node_scans[self.goal], initial)
        if match.fitness >= self.config.scan_fitness:
            self._match = match, self._odometry
        return match

    def update(self, view: torch.Tensor, odometry: np.ndarray | None = None,
               scan: np.ndarray | None = None) -> Localisation:
        """Localise one view latent (C, 16, 16) and remember where it put the robot; `odometry`: the robot's pose
        (x, y, yaw) in its odometry frame when the view was taken (None: the window alone bounds progress); `scan`:
        the range scan taken with it, (P, 2) points in the robot's frame (None: none)."""
        if odometry is not None:
            odometry = np.asarray(odometry, dtype=np.float64)
            if self._odometry is not None and self.node is not None:
                self._driven_m += float(np.linalg.norm(odometry[:2] - self._odometry[:2]))
                if self._here is not None:
                    self._here = compose_pose(self._here, relative_pose(self._odometry, odometry))
            self._odometry = odometry
        if self.node is not None and self._on is None and odometry is not None:  # the start node: the robot is there
            self._on, self._driven_m = self.node, self.node * self.spacing_m
            self._here = None if self.node_poses is None else self.node_poses[self.node].copy()
        if self.config.relocalise and self.node_scans is not None and scan is not None and self._here is not None:
            self.relocalise(scan)
        window = self.window()
        scores = self.scores(view, window)
        best = int(np.argmin(scores))
        node, score = int(window[best]), float(scores[best])
        c = self.config
        unrecognised = score > c.lost_score  # no window node looks like this view
        rejoin_held = bool(c.rejoin_m and self._held)  # a scan match says where on the route the robot is
        self.off_route = self.off_route + 1 if unrecognised and not rejoin_held else 0
        lost = self.off_route >= c.lost_views
        if not unrecognised:
            self.node = node
        if self._on is not None:
            self._on = self.odometry_node()
        near_goal = max(node, self._on if self._on is not None else node) >= self.goal - 1
        by_scan = self.node_scans is not None and len(self.node_scans[self.goal]) > 0
        match = self.match_goal(scan) if by_scan and near_goal and scan is not None else None
        if not by_scan:
            arrived = node == self.goal and score <= c.arrival_score
        else:  # a frame without a scan waits for the next one: the view would stop short
            arrived = (match is not None and match.fitness >= c.scan_fitness and match.metres <= c.scan_arrival_m
                       and match.degrees <= c.scan_arrival_deg)
        if by_scan and arrived and node != self.goal:  # the scan puts the robot at the goal node, metrically
            node, score = self.goal, float(self.scores(view, np.array([self.goal]))[0])
            self.node = node
        dock = match.node_pose if match is not None and match.fitness >= c.scan_fitness else None
        subgoal = min(node + c.lookahead, self.goal)
        margin = 2 if self._rejoining else 1  # once rejoining, until back within half of either limit
        self._rejoining = rejoin_held and (unrecognised or self.off_path_m() > c.rejoin_m / margin
                                           or np.degrees(self.off_heading()) > c.rejoin_deg / margin)
        if self._rejoining:
            subgoal = min(self._on + c.lookahead, self.goal)  # the view's node means little where it cannot lead
        rejoin = relative_pose(self._here, self.node_poses[subgoal]) if self._rejoining and dock is None else None
        self.latest = Localisation(node, score, subgoal, lost, not lost and arrived, match, dock, rejoin)
        return self.latest

    def off_heading(self) -> float:
        """How far (radians) the dead-reckoned heading is from the route's: from the taught heading of the odometry's
        node or of the next one, whichever is nearer (at a corner the robot may have turned already)."""
        ahead = self.node_poses[self._on:min(self.goal, self._on + 1) + 1, 2]
        return float(np.abs(wrap_angle(ahead - self._here[2])).min())

    def off_path_m(self) -> float:
        """How far the dead-reckoned pose is from the taught path: the polyline through the nodes within
        `window_ahead` of the odometry's node either way."""
        reach = self.config.window_ahead
        near = self.node_poses[max(0, self._on - reach):min(self.goal, self._on + reach) + 1, :2]
        if len(near) == 1:
            return float(np.linalg.norm(near[0] - self._here[:2]))
        start, step = near[:-1], np.diff(near, axis=0)
        along = np.clip(((self._here[:2] - start) * step).sum(1) / np.maximum((step * step).sum(1), 1e-12), 0.0, 1.0)
        return float(np.linalg.norm(start + along[:, None] * step - self._here[:2], axis=1).min())

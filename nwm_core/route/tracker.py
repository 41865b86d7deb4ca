"""Where on a taught route the robot is, and which node to plan toward: teach and repeat's localisation.

As in the visualnav-transformer family's `navigate`, every camera view is compared with a window of
route nodes around the last one (`window_back` behind, `window_ahead` ahead) by the planner's own goal
score (`planning.cem.goal_scorer`: the pooled cosine, or the learned goal distance); the nearest node is
where the robot is, and the subgoal it plans toward is `lookahead` nodes past it, so the plan never aims at a
node it is standing on and a 1 m spacing keeps every subgoal within the world model's 2 s horizon.

- Odometry gates progress: a node ahead is a candidate only once the robot has driven to within half a spacing of
  it along the route since it was last placed (`along_m`, the nodes' cumulative distances). The pooled score
  prefers the node ahead of a view (it sees the same things, larger), and without the gate one view 3 m short of
  the goal localised at the goal and the robot aimed 7 m away.
- Start: a given node, or "localise" (`start=None`): the first view is compared with every node.
- Lost: every node of the window scores worse than `lost_score` for `lost_views` views in a row; the follower
  stops with that reason rather than wander (one bad view, a person walking past, is not lost).
- Arrived: the goal node is the nearest and the view scores within `arrival_score` of it (the arrival rule
  of `planning.arrival`, on the final node only: intermediate nodes are passed, never stopped at).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import torch

from nwm_core.errors import RequestError
from nwm_core.planning.arrival import STOP_THRESHOLD, default_threshold
from nwm_core.route.folder import SPACING_M


@dataclass(frozen=True)
class TrackerConfig:
    window_back: int = 0
    window_ahead: int = 3
    lookahead: int = 2  # the subgoal: nodes past the nearest one
    lost_score: float = 0.5  # pooled 1 - cos (`default_tracker`: per score): every window node worse: off the route
    lost_views: int = 8  # consecutive such views (2 s at the camera's 4 Hz) and the robot is lost
    arrival_score: float = STOP_THRESHOLD

    def __post_init__(self):
        if min(self.window_back, self.window_ahead) < 0 or self.lookahead < 1 or self.lost_views < 1:
            raise RequestError(f"route tracking needs windows >= 0 and a lookahead >= 1, got {self}")


def default_tracker(goal_score: str, distance=None, spacing_m: float = SPACING_M) -> TrackerConfig:
    """The tracker of a goal score: the cosine's thresholds, or for the learned distance (metres) arrival at its
    calibrated `arrival_m` and lost when even the nearest window node is estimated farther than the window spans
    (`window_ahead + 1` spacings: 4 m; on real frames its best node is a median 1.6 m away, `nwm route-eval`)."""
    config = TrackerConfig(arrival_score=default_threshold(goal_score, distance))
    if goal_score == "learned":
        config = replace(config, lost_score=(config.window_ahead + 1) * spacing_m)
    return config


@dataclass(frozen=True)
class Localisation:
    node: int  # the nearest route node
    score: float  # the view's goal score against it
    subgoal: int  # the node to plan toward
    lost: bool
    arrived: bool


class RouteTracker:
    """Localises views among `nodes` (N, C, 16, 16) route latents; `score(latents (M, C, 16, 16), goal (C, 16, 16))
    -> (M,)`, lower is nearer. `goal`: the last node to follow to (default: the route's last)."""

    def __init__(self, nodes: torch.Tensor, score: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
                 config: TrackerConfig = TrackerConfig(), start: int | None = None, goal: int | None = None,
                 along_m: np.ndarray | None = None, spacing_m: float = SPACING_M):
        self.nodes, self.score, self.config = nodes, score, config
        self.along_m = np.arange(len(nodes)) * spacing_m if along_m is None else np.asarray(along_m, np.float64)
        self.spacing_m = spacing_m
        self.driven_m = 0.0  # odometry since the robot was last placed at `node`
        self.goal = len(nodes) - 1 if goal is None else goal
        if not 0 <= self.goal < len(nodes):
            raise RequestError(f"goal node {self.goal} is not on a route of {len(nodes)} nodes")
        if start is not None and not 0 <= start <= self.goal:
            raise RequestError(f"start node {start} is not on the route's nodes 0-{self.goal}")
        self.node = start  # None: not localised yet
        self.latest: Localisation | None = None
        self.off_route = 0  # consecutive views off the route

    def window(self) -> np.ndarray:
        """The node indices the next view is compared with: all up to the goal before the first localisation."""
        if self.node is None:
            return np.arange(self.goal + 1)
        c = self.config
        ahead = min(self.goal, self.node + c.window_ahead)
        reach = self.along_m[self.node] + self.driven_m + self.spacing_m / 2
        while ahead > self.node and self.along_m[ahead] > reach:
            ahead -= 1
        return np.arange(max(0, self.node - c.window_back), ahead + 1)

    @torch.inference_mode()
    def scores(self, view: torch.Tensor, nodes: np.ndarray) -> np.ndarray:
        """(len(nodes),) the view's goal score against each node: the node is the goal, as when planning to it."""
        return np.array([float(self.score(view[None], self.nodes[int(i)])[0]) for i in nodes])

    def update(self, view: torch.Tensor, driven_m: float | None = None) -> Localisation:
        """Localise one view latent (C, 16, 16) and remember where it put the robot; `driven_m`: the odometry's
        distance since the previous view (None: no odometry, the window alone bounds progress)."""
        self.driven_m = np.inf if driven_m is None else self.driven_m + driven_m
        window = self.window()
        scores = self.scores(view, window)
        best = int(np.argmin(scores))
        node, score = int(window[best]), float(scores[best])
        c = self.config
        self.off_route = self.off_route + 1 if score > c.lost_score else 0
        lost = self.off_route >= c.lost_views
        if not self.off_route and node != self.node:
            self.node, self.driven_m = node, 0.0
        self.latest = Localisation(node, score, min(node + c.lookahead, self.goal), lost,
                                   not lost and node == self.goal and score <= c.arrival_score)
        return self.latest

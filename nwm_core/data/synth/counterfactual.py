"""Counterfactual training targets: from poses on a controller path, the view after actions it never took.

On a driven path the action is largely predictable from the history (the robot keeps
turning the way it was turning), so a model can fit the future while ignoring the action.
Here the actions are drawn from a broad prior independent of the history (both turn
directions, turns in place, stops, speeds up to 1.2 m/s) and the renderer gives the true view
of each, so only a model that reads the action can fit them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nwm_core.data.synth.generate import render_along, synthetic_run
from nwm_core.data.synth.paths import arc_is_free
from nwm_core.data.synth.render import Camera, Renderer
from nwm_core.data.trajectory import MIRROR, STEP_SECONDS, arc_action, compose_pose

ATTEMPTS = 8  # draws per target before falling back to a turn in place, which is always free


@dataclass(frozen=True)
class ActionPrior:
    """Unicycle arcs: P(stop), P(turn in place), else speed ~ U(0, max_speed); yaw rate ~ U(+-max_yaw_rate).

    A share `sharp` of the draws are instead forward arcs that turn hard: speed ~ U(max_speed / 3,
    max_speed), |yaw rate| ~ U(max_yaw_rate / 3, max_yaw_rate), either sign. Under the broad prior
    such arcs are rare, yet at 2 s they keep only a sliver of the last view in sight, and it is on
    that sliver that left and right are told apart.
    """

    max_speed: float = 1.2  # m/s
    max_yaw_rate: float = 0.6  # rad/s: +-69 degrees over 2 s
    stop: float = 0.1
    spin: float = 0.15
    sharp: float = 0.0

    def draw(self, rng: np.random.Generator) -> tuple[float, float]:
        """(speed m/s, yaw rate rad/s)."""
        if self.sharp and rng.random() < self.sharp:  # no extra draw at sharp 0: earlier runs stay reproducible
            yaw_rate = float(rng.uniform(self.max_yaw_rate / 3, self.max_yaw_rate)) * rng.choice((-1.0, 1.0))
            return float(rng.uniform(self.max_speed / 3, self.max_speed)), yaw_rate
        kind = rng.random()
        yaw_rate = float(rng.uniform(-self.max_yaw_rate, self.max_yaw_rate))
        if kind < self.stop:
            return 0.0, 0.0
        if kind < self.stop + self.spin:
            return 0.0, yaw_rate
        return float(rng.uniform(0, self.max_speed)), yaw_rate


def horizon_weights(max_horizon: int, focus: int) -> np.ndarray:
    """P(horizon = 1..max_horizon steps): uniform, or with `focus` > 0 four times likelier up to `focus` steps.

    Planning and serving ask for 1-2 s; beyond about 4 s most of a view is unknowable and
    the best prediction is a blur, so those targets teach little about the action.
    """
    weights = np.ones(max_horizon)
    if focus:
        weights[focus:] = 0.25
    return weights / weights.sum()


@dataclass(frozen=True)
class CounterfactualRun:
    """A path with its frames, and counterfactual targets drawn at its anchors.

    `anchors` (M,) index the pose each target starts from; `actions` (M, 3) and `horizons`
    (M,) steps say where it ends; `targets` (M, H, W, 3) are the rendered views there.
    """

    name: str
    poses: np.ndarray  # (T, 3)
    frames: np.ndarray  # (T, H, W, 3) uint8
    anchors: np.ndarray
    actions: np.ndarray
    horizons: np.ndarray
    targets: np.ndarray

    def mirrored(self) -> CounterfactualRun:
        """The same run in the left-right mirrored world: frames flipped, dy and dtheta negated."""
        return CounterfactualRun(self.name + "~mirror", self.poses * MIRROR, self.frames[:, :, ::-1].copy(),
                                 self.anchors, self.actions * MIRROR, self.horizons, self.targets[:, :, ::-1].copy())


def counterfactual_run(seed: int, steps: int, per_anchor: int, first_anchor: int, weights: np.ndarray,
                       prior: ActionPrior = ActionPrior(), camera: Camera = Camera()) -> CounterfactualRun:
    """`per_anchor` targets at every path step from `first_anchor` on; a pure function of its arguments."""
    world, poses = synthetic_run(seed, steps)
    renderer = Renderer(world, camera)
    rng = np.random.default_rng((seed, 1))
    anchors = np.repeat(np.arange(first_anchor, steps), per_anchor)
    horizons = rng.choice(np.arange(1, len(weights) + 1), size=len(anchors), p=weights)
    actions = np.empty((len(anchors), 3))
    for i, (anchor, horizon) in enumerate(zip(anchors, horizons)):
        seconds = horizon * STEP_SECONDS
        for _ in range(ATTEMPTS):
            speed, yaw_rate = prior.draw(rng)
            if speed == 0 or arc_is_free(world, poses[anchor], speed, yaw_rate, seconds):
                break
        else:
            speed = 0.0
        actions[i] = arc_action(speed, yaw_rate, seconds)
    targets = render_along(renderer, compose_pose(poses[anchors], actions))
    return CounterfactualRun(f"counterfactual_{seed:05d}", poses, render_along(renderer, poses), anchors, actions,
                             horizons, targets)

"""A camera's horizontal field of view: from its intrinsics, after the representation's crop, or from its frames.

The world model warps a latent by the camera's geometry (`ops.warp`), so it needs the field of view across
what it encodes: every representation keeps the central square of a frame (`representation.base.centre_square`),
which for a pinhole camera of focal f pixels sees 2 atan((side / 2) / f) across, side = min(width, height).

Datasets that do not state their camera are measured: when the robot turns in place by dtheta, a pinhole
image moves sideways by about f tan(dtheta) columns at its centre (f dtheta for small turns), so the column
shift that best aligns two consecutive frames of a near-pure rotation, divided by tan(dtheta), is the
focal length. `aligning_focal` searches the focal directly, shifting each column as the pinhole does
(off-centre columns move a little further than f tan(dtheta)), so wide cameras are not biased. Many such
pairs give a median and a spread; forward motion expands the view symmetrically and adds no net shift,
sideways motion does, so pairs that slide are left out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from nwm_core.data.trajectory import Trajectory, relative_pose
from nwm_core.errors import DataError


def check_fov_degrees(value: object, what: str = "field of view") -> float:
    """`value` as float degrees in (0, 180), or a DataError that names `what`."""
    try:
        fov = float(value)
    except (TypeError, ValueError):
        raise DataError(f"{what} {value!r}: not a number of degrees") from None
    if not math.isfinite(fov) or not 0 < fov < 180:
        raise DataError(f"{what} {value!r}: must be finite degrees in (0, 180)")
    return fov


def fov_from_focal(focal_px: float, width: int) -> float:
    """Horizontal field of view (degrees) of a pinhole `width` pixels wide with focal length `focal_px` pixels."""
    if not (math.isfinite(focal_px) and focal_px > 0) or width < 1:
        raise DataError(f"focal length {focal_px!r} px and width {width!r}: need a positive focal and width")
    return math.degrees(2 * math.atan((width / 2) / focal_px))


def focal_from_fov(fov_degrees: float, width: int) -> float:
    """Focal length in pixels of a pinhole `width` pixels wide that sees `fov_degrees` across."""
    return (width / 2) / math.tan(math.radians(check_fov_degrees(fov_degrees)) / 2)


TRANSPORTS = ("compressed", "compressedDepth", "theora", "zstd")  # image_transport's suffixes of a base topic


def camera_info_topic_of(image_topic: str) -> str:
    """The CameraInfo topic image_transport pairs with `image_topic`: `camera_info` beside its base topic
    (`/front/image_raw` and `/front/image_raw/compressed` -> `/front/camera_info`; `image` -> `camera_info`)."""
    base = image_topic.rstrip("/")
    head, slash, last = base.rpartition("/")
    if slash and last in TRANSPORTS:
        base = head
    namespace, slash, _ = base.rpartition("/")
    return f"{namespace}{slash}camera_info"


def square_crop_fov(fov_degrees: float, width: int, height: int) -> float:
    """Field of view across the central square (side min(width, height)) of a frame that sees `fov_degrees` across
    its width: what a representation's latent sees (a 128 x 96 frame at 90 degrees: 73.74)."""
    return fov_from_focal(focal_from_fov(fov_degrees, width), min(width, height))


FOCAL_GRID = np.geomspace(0.15, 4.0, 97)  # candidate focal lengths in frame widths: fields of view of 164 to 14 deg


def _gray(frame: np.ndarray) -> np.ndarray:
    return np.asarray(frame, dtype=np.float64).mean(axis=-1)


def turned_view(first: np.ndarray, dtheta: float, focal_px: float) -> tuple[np.ndarray, np.ndarray]:
    """(view, valid): gray `first` (H, W) as a pinhole of focal `focal_px` sees it after turning by `dtheta`.

    New column c looks along atan((W/2 - c - 1/2) / f), which the old view showed at column position
    W/2 - f tan(that + dtheta): each column shifts by about f tan(dtheta), off-centre ones a little more. `valid`
    (W,) marks the columns the old view covers.
    """
    width = first.shape[1]
    centres = np.arange(width) + 0.5
    x = width / 2 - focal_px * np.tan(np.arctan((width / 2 - centres) / focal_px) + dtheta) - 0.5  # pixel index
    valid = (x >= 0) & (x <= width - 1)
    index = np.clip(np.floor(x).astype(int), 0, width - 2)
    weight = np.clip(x - index, 0, 1)
    return first[:, index] * (1 - weight) + first[:, index + 1] * weight, valid


def aligning_focal(first: np.ndarray, second: np.ndarray, dtheta: float, focals: np.ndarray) -> tuple[float, float]:
    """(focal, contrast): of candidate `focals` (increasing), the one whose turn by `dtheta` best aligns `first` with
    `second`, refined by a parabola in log focal; contrast = how much lower its cost is than the median candidate's
    (0: flat, no evidence; the focal is NaN at the ends of the range, where the best may lie outside it).

    Cost: mean squared difference over the columns both views show, each frame's mean removed (an exposure change
    does not move it).
    """
    a, b = _gray(first), _gray(second)
    a, b = a - a.mean(), b - b.mean()
    costs = []
    for focal in focals:
        view, valid = turned_view(a, dtheta, focal)
        costs.append(np.mean((view[:, valid] - b[:, valid]) ** 2) if valid.sum() >= a.shape[1] // 4 else np.inf)
    costs = np.array(costs)
    best = int(costs.argmin())
    if best in (0, len(focals) - 1) or not np.isfinite(costs[best - 1 : best + 2]).all():
        return float("nan"), 0.0
    left, centre, right = costs[best - 1 : best + 2]
    curvature = left - 2 * centre + right
    offset = 0.5 * (left - right) / curvature if curvature > 0 else 0.0
    logs = np.log(focals)
    log_focal = logs[best] + offset * (logs[best + 1] - logs[best - 1]) / 2
    return float(np.exp(log_focal)), float(1 - centre / max(np.median(costs[np.isfinite(costs)]), 1e-12))


@dataclass(frozen=True)
class FovEstimate:
    """The field of view across a frame's width and across its central square, from `pairs` near-pure rotations."""

    fov_degrees: float  # across the full frame width (median focal)
    square_fov_degrees: float  # across the central square, what a latent sees
    focal_px: float  # median
    focal_quartiles: tuple[float, float]
    square_fov_quartiles: tuple[float, float]  # the square crop's field of view at the focal quartiles
    square_fov_interval: tuple[float, float]  # 95% bootstrap of the median over episodes
    pairs: int
    episodes: int
    width: int
    height: int


def rotation_pairs(trajectory: Trajectory, min_turn: float, max_slide: float) -> list[tuple[int, float]]:
    """(step, dtheta) of consecutive frames that turn by at least `min_turn` rad and slide sideways at most
    `max_slide` times the turn's own image motion (|dy| / |dtheta| in metres per radian)."""
    steps = relative_pose(trajectory.poses[:-1], trajectory.poses[1:])  # (T - 1, 3)
    turning = np.abs(steps[:, 2]) >= min_turn
    slide = np.abs(steps[:, 1]) <= max_slide * np.abs(steps[:, 2])
    return [(int(i), float(steps[i, 2])) for i in np.flatnonzero(turning & slide)]


def estimate_fov(trajectories: Sequence[Trajectory], min_turn: float = math.radians(3.0), max_turn: float | None = None,
                 max_slide: float = 0.1, min_contrast: float = 0.05, seed: int = 0) -> FovEstimate:
    """The focal length that turns explain, over every near-pure rotation of `trajectories` (frames at their own
    rate: the smaller the step, the less anything but the turn moves the view).

    `max_turn` (default: the turn that moves the centre a quarter of the width at a 90-degree guess) keeps the
    overlap large; pairs whose alignment cost has no clear minimum (`min_contrast`) are dropped. The spread:
    quartiles of the per-pair focal lengths, and a bootstrap over episodes of the median.
    """
    rows, shape = [], None
    for trajectory in trajectories:
        if trajectory.frames is None:
            raise DataError(f"{trajectory.source}: no frames to estimate a field of view from")
        height, width = trajectory.frames.shape[1:3]
        if shape not in (None, (height, width)):
            raise DataError(f"{trajectory.source}: frames are {width}x{height}, the others {shape[1]}x{shape[0]}")
        shape = (height, width)
        limit = max_turn if max_turn is not None else math.atan((width / 4 - 1) / (width / 2))
        for step, dtheta in rotation_pairs(trajectory, min_turn, max_slide):
            if abs(dtheta) > limit:
                continue
            focal, contrast = aligning_focal(trajectory.frames[step], trajectory.frames[step + 1], dtheta,
                                             width * FOCAL_GRID)
            if contrast >= min_contrast and math.isfinite(focal):
                rows.append((trajectory.name, focal))
    if len(rows) < 3:
        raise DataError(f"only {len(rows)} near-pure rotations with a clear alignment (turns >= "
                        f"{math.degrees(min_turn):.1f} deg, sideways slide <= {max_slide} m/rad): too few to estimate "
                        "a field of view")
    height, width = shape
    names = np.array([name for name, _ in rows])
    focal = np.array([f for _, f in rows])
    episodes = np.unique(names)
    rng = np.random.default_rng(seed)
    medians = [np.median(focal[np.isin(names, rng.choice(episodes, len(episodes)))]) for _ in range(1000)]
    side = min(width, height)
    q1, median, q3 = np.percentile(focal, [25, 50, 75])
    low, high = np.percentile(medians, [2.5, 97.5])
    return FovEstimate(fov_from_focal(median, width), fov_from_focal(median, side), float(median),
                       (float(q1), float(q3)), (fov_from_focal(q3, side), fov_from_focal(q1, side)),
                       (fov_from_focal(high, side), fov_from_focal(low, side)), len(rows), len(episodes), width, height)

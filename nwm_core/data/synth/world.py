"""Procedural 2.5-D layouts: textured wall segments (arena, partitions, boxes) and landmark pillars.

A world is a set of vertical wall segments of one height, each with a texture; the floor
and the sky are procedural too. Everything derives from one seed, so a world is a pure
function of (seed, size, the points it must keep clear).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TEXTURE_SIZE = 32  # texels per texture side; one texture tile spans TILE_METRES on a wall
TILE_METRES = 1.0
WALL_HEIGHT = 2.0
NEAR_PATH_METRES = 6.0
COUNTED_AREA = 60.0 * 60.0  # square metres


@dataclass(frozen=True)
class World:
    """Segments `starts`/`ends` (S, 2) in metres with `texture_ids` (S,) into `textures` (K, R, R, 3) uint8.

    `floor` is one (R, R, 3) tile repeating every TILE_METRES; `sky_top`/`sky_horizon` are
    the RGB colours the sky blends between.
    """

    starts: np.ndarray
    ends: np.ndarray
    texture_ids: np.ndarray
    textures: np.ndarray
    floor: np.ndarray
    sky_top: np.ndarray
    sky_horizon: np.ndarray


def polygon_segments(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Segments of a closed polygon given its (K, 2) corners."""
    corners = np.asarray(corners, dtype=np.float64)
    return corners, np.roll(corners, -1, axis=0)


def rectangle_corners(centre: np.ndarray, half_sides: float | np.ndarray) -> np.ndarray:
    """(4, 2) corners, counter-clockwise, of an axis-aligned rectangle (a square for a scalar)."""
    offsets = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64) * half_sides
    return np.asarray(centre, dtype=np.float64) + offsets


def make_textures(rng: np.random.Generator, count: int) -> np.ndarray:
    """`count` distinct wall textures: bricks, stripes, checkers and noise in random colours."""
    v, u = np.mgrid[0:TEXTURE_SIZE, 0:TEXTURE_SIZE] / TEXTURE_SIZE
    textures = []
    for index in range(count):
        base, accent = rng.uniform(40, 230, size=(2, 3))
        pattern = index % 4
        if pattern == 0:  # bricks: rows of offset blocks with mortar lines
            row = np.floor(v * 4)
            shifted = (u * 2 + 0.5 * (row % 2)) % 1
            mask = ((v * 4) % 1 < 0.12) | (shifted < 0.06)
        elif pattern == 1:  # vertical stripes
            mask = (u * 4) % 1 < 0.5
        elif pattern == 2:  # checkers
            mask = ((np.floor(u * 4) + np.floor(v * 4)) % 2) == 0
        else:  # blotchy noise
            mask = rng.random((TEXTURE_SIZE // 4, TEXTURE_SIZE // 4)).repeat(4, 0).repeat(4, 1) < 0.5
        texture = np.where(mask[..., None], accent, base) + rng.normal(0, 6, size=(TEXTURE_SIZE, TEXTURE_SIZE, 3))
        textures.append(np.clip(texture, 0, 255))
    return np.stack(textures).astype(np.uint8)


def landmark_texture(rng: np.random.Generator) -> np.ndarray:
    """A saturated two-colour banded texture that stands out from walls: what a goal image shows."""
    v = np.mgrid[0:TEXTURE_SIZE, 0:TEXTURE_SIZE][0] / TEXTURE_SIZE
    hue = rng.integers(0, 3)
    first = np.full(3, 30.0)
    first[hue] = 250.0
    second = np.full(3, 240.0)
    second[(hue + 1) % 3] = 20.0
    return np.where(((v * 3) % 1 < 0.5)[..., None], first, second).astype(np.uint8)


def floor_tile(rng: np.random.Generator) -> np.ndarray:
    """A floor tile: large checkers with grain, so forward motion shows as texture flow."""
    v, u = np.mgrid[0:TEXTURE_SIZE, 0:TEXTURE_SIZE] / TEXTURE_SIZE
    dark, light = rng.uniform(50, 110, 3), rng.uniform(120, 190, 3)
    checker = (((u * 2).astype(int) + (v * 2).astype(int)) % 2 == 0)[..., None]
    tile = np.where(checker, light, dark) + rng.normal(0, 8, (TEXTURE_SIZE, TEXTURE_SIZE, 3))
    return np.clip(tile, 0, 255).astype(np.uint8)


def assemble_world(
    rng: np.random.Generator,
    wall_polygons: list[np.ndarray],
    landmark_polygons: list[np.ndarray],
    wall_textures: int = 8,
) -> World:
    """A world from closed polygons: walls get random textures, landmarks their own bright ones."""
    textures = list(make_textures(rng, wall_textures)) + [landmark_texture(rng) for _ in landmark_polygons]
    starts, ends, ids = [], [], []
    for index, polygon in enumerate(wall_polygons + landmark_polygons):
        a, b = polygon_segments(polygon)
        starts.append(a)
        ends.append(b)
        is_landmark = index >= len(wall_polygons)
        texture = wall_textures + index - len(wall_polygons) if is_landmark else rng.integers(0, wall_textures, len(a))
        ids.append(np.broadcast_to(texture, len(a)))
    sky_horizon = rng.uniform(170, 230, 3)
    return World(
        starts=np.concatenate(starts),
        ends=np.concatenate(ends),
        texture_ids=np.concatenate(ids).astype(np.int64),
        textures=np.stack(textures),
        floor=floor_tile(rng),
        sky_top=np.clip(sky_horizon * rng.uniform(0.4, 0.8, 3), 0, 255),
        sky_horizon=sky_horizon,
    )


def random_world(seed: int, half_extent: float = 10.0, keep_clear: np.ndarray | None = None,
                 clearance: float = 1.0) -> World:
    """An arena of side 2*half_extent around the origin with boxes, partition walls and landmark pillars.

    Nothing is placed within `clearance` metres of the `keep_clear` (K, 2) points, so a path
    given in advance (real odometry) never passes through a wall; the arena grows to
    contain it, and obstacles are then placed within NEAR_PATH_METRES of the path, where
    the camera sees them. Obstacle counts follow the area, capped at that of a
    COUNTED_AREA arena, which bounds the rendering cost of long paths.
    """
    rng = np.random.default_rng(seed)
    centre = np.zeros(2)
    if keep_clear is not None and len(keep_clear):
        keep_clear = np.asarray(keep_clear, dtype=np.float64)[:, :2]
        low, high = keep_clear.min(axis=0), keep_clear.max(axis=0)
        centre = (low + high) / 2
        half_extent = max(half_extent, float((high - low).max()) / 2 + 3 * clearance)
    arena = rectangle_corners(centre, half_extent)[::-1]  # clockwise, so its walls face inwards

    def free(point: np.ndarray, radius: float) -> bool:
        inside = np.all(np.abs(point - centre) < half_extent - radius - 0.5)
        if keep_clear is None or not len(keep_clear):
            return bool(inside)
        return bool(inside and np.min(np.linalg.norm(keep_clear - point, axis=1)) > radius + clearance)

    area = min((2 * half_extent) ** 2, COUNTED_AREA)
    boxes, partitions, landmarks = [], [], []
    kinds = (  # (how many, half-side range, aspect range, where): boxes, partition walls, landmarks
        (int(area / 30), (0.4, 1.2), (1.0, 1.0), boxes),
        (int(area / 80), (0.1, 0.15), (6.0, 15.0), partitions),
        (max(3, int(area / 60)), (0.15, 0.3), (1.0, 1.0), landmarks),
    )
    for wanted, sizes, aspects, placed in kinds:
        for _ in range(wanted * 20):
            if len(placed) == wanted:
                break
            if keep_clear is None or not len(keep_clear):
                point = centre + rng.uniform(-half_extent, half_extent, 2)
            else:
                point = keep_clear[rng.integers(len(keep_clear))] + rng.uniform(-NEAR_PATH_METRES, NEAR_PATH_METRES, 2)
            half_sides = rng.uniform(*sizes) * np.array([rng.uniform(*aspects), 1.0])[rng.permutation(2)]
            if free(point, half_sides.max() * 1.5):
                placed.append(rectangle_corners(point, half_sides))
    return assemble_world(rng, [arena] + boxes + partitions, landmarks)

"""Vectorised ray caster: one ray per image column, then per-pixel shading, for a batch of poses.

Each column's ray is intersected with every wall segment at once (numpy broadcasting over
frames x columns x segments); the nearest hit gives the wall distance and texture
coordinate. Rows are then shaded without loops: wall texels between the projected wall top
and bottom, floor texels from inverse perspective below, a sky gradient above, and
distance fog over walls and floor. A pinhole camera with square pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nwm_core.data.synth.world import TEXTURE_SIZE, TILE_METRES, WALL_HEIGHT, World

_FAR = 1e6


@dataclass(frozen=True)
class Camera:
    """Image size, horizontal field of view and the height of the lens above the floor."""

    width: int = 128
    height: int = 96
    fov_degrees: float = 90.0
    height_metres: float = 0.5
    fog_metres: float = 25.0

    @property
    def focal(self) -> float:
        return (self.width / 2) / np.tan(np.radians(self.fov_degrees) / 2)

    @property
    def square_fov_degrees(self) -> float:
        """Horizontal field of view of the central square crop, the view every representation encodes."""
        return float(np.degrees(2 * np.arctan((min(self.width, self.height) / 2) / self.focal)))

    @property
    def column_angles(self) -> np.ndarray:
        """Ray angle of each column relative to the heading; column 0 is the left edge (positive angle)."""
        return np.arctan((self.width / 2 - (np.arange(self.width) + 0.5)) / self.focal)


def cast_rays(world: World, origins: np.ndarray, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest wall hit of rays from (N, 2) origins at (N, W) world angles.

    Returns distance along the ray (N, W) (`_FAR` where nothing is hit), the hit segment
    index (N, W) and the distance along that segment from its start in metres (N, W).
    """
    direction = np.stack([np.cos(angles), np.sin(angles)], axis=-1)[:, :, None, :]  # N W 1 2
    edge = (world.ends - world.starts)[None, None]  # 1 1 S 2
    to_start = world.starts[None, None] - origins[:, None, None, :]  # N 1 S 2
    denominator = direction[..., 0] * edge[..., 1] - direction[..., 1] * edge[..., 0]  # N W S
    with np.errstate(divide="ignore", invalid="ignore"):
        along_ray = (to_start[..., 0] * edge[..., 1] - to_start[..., 1] * edge[..., 0]) / denominator
        along_edge = (to_start[..., 0] * direction[..., 1] - to_start[..., 1] * direction[..., 0]) / denominator
    hit = (along_ray > 1e-6) & (along_edge >= 0) & (along_edge <= 1)
    along_ray = np.where(hit, along_ray, _FAR)
    segment = along_ray.argmin(axis=-1)
    distance = np.take_along_axis(along_ray, segment[..., None], -1)[..., 0]
    fraction = np.take_along_axis(along_edge, segment[..., None], -1)[..., 0]
    length = np.linalg.norm(world.ends - world.starts, axis=1)
    return distance, segment, np.nan_to_num(fraction) * length[segment]


class Renderer:
    """Renders one world through one camera; colours are precomputed so shading is pure indexing.

    Every pixel's colour is an entry of a lookup table (`_palette`) holding each wall texel
    under each of FOG_LEVELS distance-fog levels and LIGHT_LEVELS orientation lights, the
    floor texels under each fog level and the sky colour of each row. Per pixel the renderer
    only computes an integer index; one gather then makes the image. Fog and lighting are
    quantised to those levels, which is invisible at these resolutions.
    """

    FOG_LEVELS = 16
    LIGHT_LEVELS = 4

    def __init__(self, world: World, camera: Camera = Camera()):
        self.world, self.camera = world, camera
        edge = world.ends - world.starts
        light = np.abs(edge[:, 0]) / np.maximum(np.linalg.norm(edge, axis=1), 1e-9)  # lit by orientation
        self._light_level = np.round(light * (self.LIGHT_LEVELS - 1)).astype(np.int64)
        self._segment_length = np.linalg.norm(edge, axis=1)
        self._fog_step = 3 * camera.fog_metres / self.FOG_LEVELS
        fog = np.exp(-(np.arange(self.FOG_LEVELS) + 0.5) * self._fog_step / camera.fog_metres)[:, None, None]
        lights = 0.65 + 0.35 * np.arange(self.LIGHT_LEVELS) / (self.LIGHT_LEVELS - 1)
        texels = world.textures.reshape(1, 1, -1, 3) * lights[None, :, None, None]  # 1 light K*R*R 3
        walls = (texels * fog[..., None] + world.sky_horizon * (1 - fog[..., None])).reshape(-1, 3)
        floor = world.floor.reshape(1, -1, 3) * fog + world.sky_horizon * (1 - fog)
        rows = np.arange(camera.height) + 0.5
        sky_mix = np.clip(rows / (camera.height / 2), 0, 1)[:, None]
        sky = world.sky_top * (1 - sky_mix) + world.sky_horizon * sky_mix
        self._palette = np.concatenate([walls, floor.reshape(-1, 3), sky]).astype(np.uint8)
        self._floor_start, self._sky_start = len(walls), len(walls) + floor.size // 3
        self._texture_entries = world.textures.shape[0] * TEXTURE_SIZE * TEXTURE_SIZE

    def render(self, poses: np.ndarray) -> np.ndarray:
        """RGB uint8 frames (N, H, W, 3) seen from (N, 3) poses (x, y, yaw)."""
        camera, world = self.camera, self.world
        poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
        offsets = camera.column_angles
        angles = poses[:, 2:3] + offsets
        distance, segment, along = cast_rays(world, poses[:, :2], angles)
        depth = np.maximum(distance * np.cos(offsets), 1e-3)  # perpendicular distance: straight walls
        focal, horizon, texel = camera.focal, camera.height / 2, TEXTURE_SIZE / TILE_METRES
        rows = (np.arange(camera.height, dtype=np.float32) + 0.5)[None, :, None]  # 1 H 1

        # Walls: per column the texture, u, light and fog are fixed; per pixel only v varies.
        wall_top = (horizon - focal * (WALL_HEIGHT - camera.height_metres) / depth)[:, None, :].astype(np.float32)
        wall_bottom = (horizon + focal * camera.height_metres / depth)[:, None, :].astype(np.float32)
        fog = np.minimum(depth / self._fog_step, self.FOG_LEVELS - 1).astype(np.int64)
        u = (along * texel).astype(np.int64) % TEXTURE_SIZE
        column_base = ((fog * self.LIGHT_LEVELS + self._light_level[segment]) * self._texture_entries
                       + world.texture_ids[segment] * TEXTURE_SIZE * TEXTURE_SIZE + u)
        texels_per_pixel = np.float32(WALL_HEIGHT * texel) / (wall_bottom - wall_top)
        v = ((rows - wall_top) * texels_per_pixel).astype(np.int32) % TEXTURE_SIZE
        index = column_base[:, None, :].astype(np.int32) + v * TEXTURE_SIZE

        # Below the horizon, where no wall is: floor by inverse perspective (row -> distance).
        lower = slice(camera.height // 2, camera.height)
        floor_depth = focal * camera.height_metres / np.maximum(rows[:, lower] - horizon, 1e-3)  # 1 h 1
        floor_range = (floor_depth / np.cos(offsets).astype(np.float32))[None]  # 1 h W
        x = poses[:, 0, None, None].astype(np.float32) + floor_range * np.cos(angles).astype(np.float32)[:, None, :]
        y = poses[:, 1, None, None].astype(np.float32) + floor_range * np.sin(angles).astype(np.float32)[:, None, :]
        floor_fog = np.minimum(floor_depth / self._fog_step, self.FOG_LEVELS - 1).astype(np.int32)
        floor = (self._floor_start + floor_fog * TEXTURE_SIZE * TEXTURE_SIZE
                 + ((y * texel).astype(np.int32) % TEXTURE_SIZE) * TEXTURE_SIZE
                 + (x * texel).astype(np.int32) % TEXTURE_SIZE)
        is_wall = (rows >= wall_top) & (rows < wall_bottom)
        sky = np.broadcast_to((self._sky_start + np.arange(camera.height, dtype=np.int32))[None, :, None], index.shape)
        background = sky.copy()
        background[:, lower] = floor
        return self._palette[np.where(is_wall, index, background)]


def render(world: World, poses: np.ndarray, camera: Camera = Camera()) -> np.ndarray:
    """One-off rendering of `poses` in `world`; build a `Renderer` to render a world repeatedly."""
    return Renderer(world, camera).render(poses)

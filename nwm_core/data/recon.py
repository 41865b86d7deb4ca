"""RECON HDF5 files: `jackal/position` (T, 2 or 3), `jackal/yaw` (T,), `images/rgb_left` (JPEG bytes per step)."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from nwm_core.data.image_codecs import decode_jpeg, encode_jpeg
from nwm_core.data.trajectory import Trajectory, steady_timestamps
from nwm_core.errors import DataError

POSITION, YAW, IMAGES = "jackal/position", "jackal/yaw", "images/rgb_left"


def read_recon_trajectory(path: Path) -> Trajectory:
    """One RECON file; its steps are already at 4 Hz."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    try:
        file = h5py.File(path, "r")
    except OSError as error:
        raise DataError(f"{path}: not an HDF5 file: {error}") from None
    with file:
        missing = [key for key in (POSITION, YAW, IMAGES) if key not in file]
        if missing:
            raise DataError(f"{path}: missing dataset(s) {', '.join(missing)}")
        position = np.asarray(file[POSITION], dtype=np.float64)
        yaw = np.asarray(file[YAW], dtype=np.float64).reshape(-1)
        if position.ndim != 2 or position.shape[1] < 2 or len(yaw) != len(position):
            raise DataError(f"{path}: position {position.shape} and yaw {yaw.shape} do not describe T poses")
        jpegs = file[IMAGES]
        if len(jpegs) != len(position):
            raise DataError(f"{path}: {len(jpegs)} images for {len(position)} poses")
        frames = np.stack([decode_jpeg(jpegs[step], f"{path}:{IMAGES} (step {step})") for step in range(len(jpegs))])
    poses = np.column_stack([position[:, :2], yaw])
    return Trajectory(str(path), poses, steady_timestamps(len(poses)), frames)


def write_recon_trajectory(trajectory: Trajectory, path: Path) -> Path:
    """Write a trajectory in RECON layout (z = 0); frames are required."""
    if trajectory.frames is None:
        raise DataError(f"{trajectory.source}: RECON files need frames")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as file:
        position = np.column_stack([trajectory.poses[:, :2], np.zeros(len(trajectory))])
        file.create_dataset(POSITION, data=position)
        file.create_dataset(YAW, data=trajectory.poses[:, 2])
        jpegs = file.create_dataset(IMAGES, (len(trajectory),), dtype=h5py.vlen_dtype(np.uint8))
        for step, frame in enumerate(trajectory.frames):
            jpegs[step] = np.frombuffer(encode_jpeg(frame), dtype=np.uint8)
    return path

"""One entry for "read this recording, whatever its format" (CLI tools, bag conversion, training)."""

from __future__ import annotations

from pathlib import Path

from nwm_core.data.gnm import POSES_FILE, read_gnm_trajectory
from nwm_core.data.recon import read_recon_trajectory
from nwm_core.data.rosbag import read_bag_trajectory
from nwm_core.data.trajectory import Trajectory
from nwm_core.errors import DataError

RECON_SUFFIXES = (".h5", ".hdf5")


def source_format(path: Path) -> str:
    """'gnm', 'recon' or 'bag', from what is on disk."""
    path = Path(path)
    if path.is_dir() and (path / POSES_FILE).is_file():
        return "gnm"
    if path.suffix in RECON_SUFFIXES and path.is_file():
        return "recon"
    if (path.is_file() and path.suffix in (".bag", ".mcap", ".db3")) or (path.is_dir() and (path / "metadata.yaml").is_file()):
        return "bag"
    if not path.exists():
        raise DataError(f"{path}: not found")
    raise DataError(f"{path}: not a GNM folder ({POSES_FILE}), RECON file ({'/'.join(RECON_SUFFIXES)}), "
                    "ROS 1 .bag or rosbag2 folder (metadata.yaml)")


def read_trajectory(path: Path, image_topic: str | None = None, odometry_topic: str | None = None) -> Trajectory:
    """A 4 Hz trajectory with frames from a GNM folder, a RECON HDF5 file or a ROS 1 / rosbag2 bag."""
    kind = source_format(Path(path))
    if kind == "gnm":
        return read_gnm_trajectory(Path(path))
    if kind == "recon":
        return read_recon_trajectory(Path(path))
    return read_bag_trajectory(Path(path), image_topic, odometry_topic)

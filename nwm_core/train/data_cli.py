"""`nwm data ...`: dataset tools. `nwm data synth` writes synthetic trajectories in any supported format;
`nwm data camera-fov FOLDER` measures a GNM dataset's camera from its turns (`data.camera.estimate_fov`)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from tqdm import tqdm

from nwm_core.data.camera import estimate_fov
from nwm_core.data.gnm import read_gnm_dataset, write_gnm_trajectory
from nwm_core.data.recon import write_recon_trajectory
from nwm_core.data.rosbag import write_bag_trajectory
from nwm_core.data.synth.generate import synthetic_trajectory
from nwm_core.data.synth.render import Camera
from nwm_core.data.trajectory import Trajectory, keep_long_enough
from nwm_core.errors import DataError

WRITERS = {
    "gnm": lambda trajectory, out: write_gnm_trajectory(trajectory, out / trajectory.name),
    "recon": lambda trajectory, out: write_recon_trajectory(trajectory, out / f"{trajectory.name}.h5"),
    "rosbag2": lambda trajectory, out: write_bag_trajectory(trajectory, out / trajectory.name, storage="mcap"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="data_command", metavar="DATA_COMMAND", required=True)
    synth = sub.add_parser("synth", help="render synthetic trajectories and write them as a dataset")
    synth.add_argument("--out", type=Path, required=True, help="output folder (created)")
    synth.add_argument("--trajectories", type=int, default=10, help="number of trajectories")
    synth.add_argument("--steps", type=int, default=100, help="steps (0.25 s each) per trajectory")
    synth.add_argument("--format", choices=sorted(WRITERS), default="gnm", help="dataset format to write")
    synth.add_argument("--seed", type=int, default=0, help="trajectory i uses seed + i")
    synth.add_argument("--width", type=int, default=Camera.width, help="frame width in pixels")
    synth.add_argument("--height", type=int, default=Camera.height, help="frame height in pixels")
    synth.add_argument(
        "--odometry",
        type=Path,
        help="GNM-layout folder of real odometry (e.g. shared/data/scand_odom) to drive the camera; "
        "default: a goal-seeking controller",
    )
    synth.set_defaults(_data_run=run_synth)
    fov = sub.add_parser("camera-fov", help="estimate a GNM dataset's horizontal field of view from its turns")
    fov.add_argument("folder", type=Path, help="a GNM dataset folder (trajectory folders with traj_data.pkl)")
    fov.add_argument("--min-turn", type=float, default=3.0, help="degrees: the smallest turn between frames used")
    fov.add_argument("--max-slide", type=float, default=0.1,
                     help="metres of sideways motion per radian of turn above which a pair is not a pure rotation")
    fov.set_defaults(_data_run=run_camera_fov)


def run(args: argparse.Namespace) -> int:
    return args._data_run(args)


def _odometry_paths(folder: Path, steps: int) -> list[Trajectory]:
    usable = keep_long_enough(read_gnm_dataset(folder, frames=False), steps, f"--odometry paths of --steps {steps}")
    if not usable:
        raise DataError(f"{folder}: no odometry trajectory has {steps} steps; lower --steps")
    return usable


def run_camera_fov(args: argparse.Namespace) -> int:
    """Every frame at its own rate (no resampling: consecutive frames differ least), the estimate and its spread."""
    e = estimate_fov(read_gnm_dataset(args.folder), math.radians(args.min_turn), max_slide=args.max_slide)
    print(f"{args.folder}: {e.pairs} near-pure rotations in {e.episodes} trajectories, {e.width}x{e.height} frames\n"
          f"  focal {e.focal_px:.1f} px (quartiles {e.focal_quartiles[0]:.1f}-{e.focal_quartiles[1]:.1f})\n"
          f"  horizontal field of view {e.fov_degrees:.1f} deg across the frame width\n"
          f"  across the central {min(e.width, e.height)}-px square (what a latent sees): "
          f"{e.square_fov_degrees:.1f} deg, quartiles {e.square_fov_quartiles[0]:.1f}-{e.square_fov_quartiles[1]:.1f}, "
          f"95% episode bootstrap of the median {e.square_fov_interval[0]:.1f}-{e.square_fov_interval[1]:.1f}")
    return 0


def run_synth(args: argparse.Namespace) -> int:
    if args.trajectories < 1 or args.steps < 1:
        raise DataError("--trajectories and --steps must be at least 1")
    if args.width < 16 or args.height < 16:
        raise DataError("--width and --height must be at least 16 pixels")
    camera = Camera(width=args.width, height=args.height)
    odometry = _odometry_paths(args.odometry, args.steps) if args.odometry else None
    args.out.mkdir(parents=True, exist_ok=True)
    for index in tqdm(range(args.trajectories), desc=f"synth {args.format}", unit="traj"):
        path = odometry[index % len(odometry)].poses if odometry else None
        trajectory = synthetic_trajectory(args.seed + index, args.steps, camera, path)
        WRITERS[args.format](trajectory, args.out)
    print(f"wrote {args.trajectories} trajectories of {args.steps} steps to {args.out} ({args.format})")
    return 0

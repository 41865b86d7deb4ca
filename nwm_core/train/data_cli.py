"""`nwm data ...`: dataset tools. `nwm data synth` writes synthetic trajectories in any supported format."""

from __future__ import annotations

import argparse
from pathlib import Path

from tqdm import tqdm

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


def run(args: argparse.Namespace) -> int:
    return args._data_run(args)


def _odometry_paths(folder: Path, steps: int) -> list[Trajectory]:
    usable = keep_long_enough(read_gnm_dataset(folder, frames=False), steps, f"--odometry paths of --steps {steps}")
    if not usable:
        raise DataError(f"{folder}: no odometry trajectory has {steps} steps; lower --steps")
    return usable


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

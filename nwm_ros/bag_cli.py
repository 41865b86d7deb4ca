"""`nwm bag convert | replay | predict`: recordings in and out of ROS.

- convert: a RECON HDF5 file, GNM folder or ROS 1 / rosbag2 bag -> rosbag2 (mcap) in the
  topic layout the node subscribes to, the camera's CameraInfo included (`camera_info` beside the image topic)
  when the source has one or `--fov-degrees` gives it. It writes into a hidden `.<out>.partial` folder and
  renames on success, so an interrupted or failed conversion never leaves output that looks complete.
- replay: publish a bag with its original timing (`--rate`, `--remap FROM:=TO`).
- predict: run the world model over a bag offline, no ROS graph: at each step, predict the
  frame `--horizon` steps ahead from the true action, and report it against copy-last-frame.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from nwm_core.data.camera import camera_info_topic_of, check_fov_degrees
from nwm_core.data.rosbag import write_bag_trajectory
from nwm_core.data.sources import read_trajectory
from nwm_core.data.trajectory import STEP_SECONDS, relative_pose
from nwm_core.errors import DataError

IMAGE_TOPIC, ODOMETRY_TOPIC = "/image/compressed", "/odom"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bag_command", metavar="BAG_COMMAND", required=True)
    convert = sub.add_parser("convert", help="RECON HDF5 / GNM folder / ROS 1 or rosbag2 bag -> rosbag2 (mcap)")
    convert.add_argument("source", type=Path)
    convert.add_argument("out", type=Path, help="rosbag2 folder to create")
    convert.add_argument("--image-topic", help="source image topic (bags; default: SCAND/RECON names)")
    convert.add_argument("--odom-topic",
                         help="source odometry topic (bags; default: /odom, /jackal_velocity_controller/odom)")
    convert.add_argument("--camera-info-topic",
                         help="source sensor_msgs/CameraInfo topic (bags; default: camera_info beside the image topic, "
                              "kept when present)")
    convert.add_argument("--fov-degrees", type=float,
                         help="the source camera's horizontal field of view across its frames, for sources without a "
                              "CameraInfo (GNM folders, RECON files); written as a CameraInfo")
    convert.add_argument("--out-image-topic", default=IMAGE_TOPIC, help=f"image topic written (default {IMAGE_TOPIC})")
    convert.add_argument("--out-odom-topic", default=ODOMETRY_TOPIC,
                         help=f"odometry topic written (default {ODOMETRY_TOPIC})")
    convert.add_argument("--force", action="store_true", help="replace an existing output")
    convert.set_defaults(_bag_run=run_convert)

    replay = sub.add_parser("replay", help="publish a bag into the ROS graph with its original timing")
    replay.add_argument("bag", type=Path)
    replay.add_argument("--rate", type=float, default=1.0, help="playback speed factor; 0 = as fast as possible")
    replay.add_argument("--remap", action="append", default=[], metavar="FROM:=TO", help="rename a topic (repeatable)")
    replay.add_argument("--topics", nargs="+", help="publish only these topics")
    replay.set_defaults(_bag_run=run_replay)

    predict = sub.add_parser("predict", help="run the world model over a recording offline, without ROS")
    predict.add_argument("bag", type=Path, help="bag, GNM folder or RECON file")
    predict.add_argument("--checkpoint", help="world-model checkpoint (default: the embedded model)")
    predict.add_argument("--horizon", type=int, default=4,
                         help=f"steps ({STEP_SECONDS:g} s) ahead to predict (default 4 = {4 * STEP_SECONDS:g} s)")
    predict.add_argument("--every", type=int, default=4, help="predict at every N-th step")
    predict.add_argument("--euler-steps", type=int, default=0, help="0 = the checkpoint's default")
    predict.add_argument("--out", type=Path, default=Path("out/bag_predict"), help="folder for the PNG strip")
    predict.add_argument("--image-topic")
    predict.add_argument("--odom-topic")
    predict.set_defaults(_bag_run=run_predict)


def run(args: argparse.Namespace) -> int:
    return args._bag_run(args)


def run_convert(args: argparse.Namespace) -> int:
    out: Path = args.out
    if out.exists() and not args.force:
        raise DataError(f"{out} exists; pass --force to replace it")
    trajectory = read_trajectory(args.source, args.image_topic, args.odom_topic, args.camera_info_topic)
    if trajectory.frames is None:
        raise DataError(f"{args.source}: has no camera frames to convert")
    if args.fov_degrees is not None:
        if trajectory.fov_degrees is not None:
            raise DataError(f"{args.source}: has a CameraInfo ({trajectory.fov_degrees:.2f} deg across its width); "
                            "--fov-degrees is for sources without one")
        trajectory = replace(trajectory, fov_degrees=check_fov_degrees(args.fov_degrees, "--fov-degrees"))
    staging = out.parent / f".{out.name}.partial"  # the bag keeps its final name inside; only a rename publishes it
    shutil.rmtree(staging, ignore_errors=True)
    try:
        write_bag_trajectory(trajectory, staging / out.name, storage="mcap", image_topic=args.out_image_topic,
                             odometry_topic=args.out_odom_topic)
        if out.exists():
            shutil.rmtree(out)
        (staging / out.name).rename(out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    camera = ("" if trajectory.fov_degrees is None else
              f" + {camera_info_topic_of(args.out_image_topic)} (CameraInfo, {trajectory.fov_degrees:.2f} deg)")
    print(f"wrote {out}: {len(trajectory)} steps at 4 Hz, {args.out_image_topic} (CompressedImage jpeg) + "
          f"{args.out_odom_topic} (Odometry){camera}")
    return 0


def run_replay(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from nwm_ros.replay import BagPlayer, parse_remaps

    remap = parse_remaps(args.remap)
    rclpy.init()
    node = rclpy.create_node("nwm_bag_replay")
    try:
        count = BagPlayer(node, args.bag, args.rate, remap, args.topics).play()
        print(f"published {count} messages from {args.bag}")
    except (KeyboardInterrupt, ExternalShutdownException):
        print("replay interrupted", file=sys.stderr)
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def run_predict(args: argparse.Namespace) -> int:
    import cv2
    import torch

    from nwm_core.planning import goal_distance
    from nwm_core.representation.base import centre_square
    from nwm_core.serving import Predictor

    if args.horizon < 1 or args.every < 1:
        raise DataError("--horizon and --every must be at least 1")
    trajectory = read_trajectory(args.bag, args.image_topic, args.odom_topic)
    if trajectory.frames is None or len(trajectory) <= args.horizon:
        raise DataError(f"{args.bag}: needs camera frames and more than --horizon={args.horizon} steps")
    predictor = Predictor.load(args.checkpoint, euler_steps=args.euler_steps or None)
    rows, model_distance, copy_distance = [], [], []
    steps = range(len(trajectory) - args.horizon)
    for i in tqdm(steps, desc=f"predicting {args.horizon * STEP_SECONDS:g} s ahead", unit="step"):
        predictor.add_frame(trajectory.frames[i], int(trajectory.timestamps[i] * 1e9), trajectory.poses[i])
        if i % args.every:
            continue
        poses = trajectory.poses[i : i + args.horizon + 1]
        actions = relative_pose(poses[:-1], poses[1:])[None]  # (1, horizon, 3): the true steps
        prediction = predictor.predict(actions, "direct")
        with torch.inference_mode():
            truth, last = predictor.encode(trajectory.frames[i + args.horizon]), predictor.encode(trajectory.frames[i])
        model_distance.append(goal_distance(prediction.latents, truth).item())
        copy_distance.append(goal_distance(last[None], truth).item())
        now, future = centre_square(trajectory.frames[[i, i + args.horizon]], prediction.frames.shape[1])
        rows.append(np.concatenate([now, prediction.frames[0], future], 1))
    args.out.mkdir(parents=True, exist_ok=True)
    strip = args.out / "predictions.png"
    cv2.imwrite(str(strip), cv2.cvtColor(np.concatenate(rows[:8], 0), cv2.COLOR_RGB2BGR))
    print(f"{len(model_distance)} predictions {args.horizon * STEP_SECONDS:g} s ahead over {args.bag}")
    print(f"latent cosine distance: model {np.mean(model_distance):.4f}, copy-last-frame {np.mean(copy_distance):.4f}")
    print(f"columns: now | predicted | truth -> {strip}")
    return 0

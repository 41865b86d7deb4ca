"""`nwm route record | from-bag`: teach a route, a folder of frames a spacing apart with their poses and camera.

- record: run `nwm_route_recorder` on the live camera and odometry (the topics nwm_node reads), and the range scan
  with `--scan-topic`, until Ctrl-C, which writes the folder; `ros2 service call /nwm_route_recorder/save
  std_srvs/srv/Trigger` writes it earlier. A route with scans is docked at its last node by scan matching.
- from-bag: the same route from a recorded drive: each camera frame with the odometry pose stamped nearest to it
  (within 0.5 s), thinned to a node every `--spacing-m` or `--spacing-deg`, the camera from the bag's CameraInfo
  or `--fov-degrees`. The folder format is `nwm_core/route/folder.py`'s.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from nwm_core.errors import DataError
from nwm_core.route.folder import SPACING_DEG, SPACING_M


def _spacing(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--spacing-m", type=float, default=SPACING_M,
                        help=f"a node every this many metres driven (default {SPACING_M:g})")
    parser.add_argument("--spacing-deg", type=float, default=SPACING_DEG,
                        help=f"or every this many degrees turned (default {SPACING_DEG:g})")
    parser.add_argument("--checkpoint", help="world-model checkpoint the route is for: its representation is "
                                             "recorded (default: the embedded model)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="route_command", metavar="ROUTE_COMMAND", required=True)
    record = sub.add_parser("record", help="record a route from the live camera and odometry (nwm_route_recorder)")
    record.add_argument("--out", type=Path, required=True, help="route folder to write")
    _spacing(record)
    record.add_argument("--fov-degrees", type=float, default=0.0,
                        help="the camera's horizontal field of view across its width, while no CameraInfo arrives")
    record.add_argument("--scan-topic", default="",
                        help="sensor_msgs/LaserScan topic recorded with each node, e.g. scan (default: none)")
    record.add_argument("--image-topic-type", choices=("raw", "compressed", "both"), default="both",
                        help="camera input: raw (image), compressed (image/compressed) or both")
    record.add_argument("--remap", action="append", default=[], metavar="FROM:=TO",
                        help="rename a topic, e.g. image:=/front/image_raw (repeatable)")
    record.add_argument("--force", action="store_true", help="replace an existing folder")
    record.set_defaults(_route_run=run_record)

    from_bag = sub.add_parser("from-bag", help="a route from a recorded drive (rosbag2 or ROS 1 bag)")
    from_bag.add_argument("bag", type=Path)
    from_bag.add_argument("--out", type=Path, required=True, help="route folder to write")
    from_bag.add_argument("--image-topic", help="CompressedImage or Image topic (default: SCAND/RECON names, then "
                                                "/image/compressed, /image)")
    from_bag.add_argument("--odom-topic",
                          help="nav_msgs/Odometry topic (default: /odom, /jackal_velocity_controller/odom)")
    from_bag.add_argument("--camera-info-topic",
                          help="sensor_msgs/CameraInfo topic (default: camera_info beside the image topic)")
    from_bag.add_argument("--fov-degrees", type=float,
                          help="the camera's horizontal field of view across its width, for bags without a CameraInfo")
    from_bag.add_argument("--scan-topic",
                          help="sensor_msgs/LaserScan topic to keep with each node (the follower then stops at the "
                               "final node by scan matching); default: none")
    _spacing(from_bag)
    from_bag.add_argument("--force", action="store_true", help="replace an existing folder")
    from_bag.set_defaults(_route_run=run_from_bag)


def run(args: argparse.Namespace) -> int:
    return args._route_run(args)


def _check_out(out: Path, force: bool) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not force:
        raise DataError(f"{out} exists; pass --force to replace the route there")


def run_from_bag(args: argparse.Namespace) -> int:
    from nwm_core.route.recording import checkpoint_representation, route_from_bag

    _check_out(args.out, args.force)
    route = route_from_bag(args.bag, checkpoint_representation(args.checkpoint), args.image_topic, args.odom_topic,
                           args.camera_info_topic, args.fov_degrees, args.spacing_m, args.spacing_deg,
                           args.scan_topic)
    route.save(args.out)
    print(f"wrote {args.out}: {len(route)} nodes over {route.length_m:.1f} m, {route.camera.width}x"
          f"{route.camera.height} frames at {route.camera.fov_degrees:.2f} deg, representation "
          f"'{route.representation}'" + ("" if route.scans is None else
                                         f", {sum(len(scan) > 0 for scan in route.scans)} nodes with a scan"))
    return 0


def run_record(args: argparse.Namespace) -> int:
    from nwm_ros.route_recorder import main

    _check_out(args.out, args.force)
    parameters = {"out": str(args.out.resolve()), "spacing_m": args.spacing_m, "spacing_deg": args.spacing_deg,
                  "camera_fov_degrees": args.fov_degrees, "image_topic_type": args.image_topic_type}
    if args.scan_topic:
        parameters["scan_topic"] = args.scan_topic
    if args.checkpoint:
        parameters["checkpoint"] = str(Path(args.checkpoint).resolve())
    ros_args = ["--ros-args"] + [f for name, value in parameters.items() for f in ("-p", f"{name}:={value}")]
    for remap in args.remap:
        if ":=" not in remap:
            raise DataError(f"--remap {remap!r}: expected FROM:=TO")
        ros_args += ["-r", remap]
    return main(["nwm_route_recorder", *ros_args])

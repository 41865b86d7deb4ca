"""`nwm bench score-paths`: the latency of nwm_node's `~/score_paths` per candidate path, as a client sees it.

The node (the embedded model unless --checkpoint) spins on its own executor thread in this process; a client
streams a history of camera frames with odometry into it over loopback DDS, then asks it to score a fan of
unstamped arcs in the odometry frame (timed at --speed) against a goal image, --repeats times, alternating
with a one-path request so that machine noise hits both alike. Reported: the median round trip (serialisation,
resampling, the model) and the node's compute_ms per request, per path, and the marginal cost of one more path
(the difference of the two requests over the paths added; the goal encoding and the call are paid once).
On a machine that other jobs share, wall time measures the contention too: the process CPU time per request
is also reported, which with one torch thread is what the request takes on an idle core.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import numpy as np

from nwm_core.data.trajectory import STEP_SECONDS, arc_action, compose_pose
from nwm_core.errors import NwmError

TIMEOUT_S = 120.0
START_NS = 10**9 * 100


def add_arguments(parser) -> None:
    parser.add_argument("--checkpoint", default="", help="world-model checkpoint (default: the embedded model)")
    parser.add_argument("--paths", type=int, default=32, help="candidate paths per request")
    parser.add_argument("--seconds", type=float, default=2.0, help="duration of each path (2 s = 8 model steps)")
    parser.add_argument("--speed", type=float, default=0.5, help="m/s timing the unstamped paths")
    parser.add_argument("--spacing", type=float, default=0.05, help="metres between path poses (a costmap's)")
    parser.add_argument("--repeats", type=int, default=5, help="requests timed (after one warm-up)")
    parser.add_argument("--euler-steps", type=int, default=0, help="0 = the checkpoint's serving default")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's default)")
    parser.add_argument("--domain-id", type=int, default=91)
    parser.add_argument("--json", type=Path, help="also write the figures here")


def fan_of_arcs(count: int, seconds: float, speed: float, spacing: float, origin: np.ndarray) -> list[np.ndarray]:
    """`count` arcs from `origin` at yaw rates spread over +-0.5 rad/s, poses every `spacing` metres."""
    times = np.linspace(0.0, seconds, max(2, round(speed * seconds / spacing) + 1))
    return [compose_pose(origin, arc_action(speed, yaw_rate, times)) for yaw_rate in np.linspace(-0.5, 0.5, count)]


def run(args) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    import torch
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    from nwm_msgs.srv import ScorePaths
    from nwm_ros.conversions import ns_to_stamp, planar_odometry, poses_to_path, rgb_to_image
    from nwm_ros.executor import ServingExecutor
    from nwm_ros.node import NwmNode, bring_up

    if args.paths < 1 or args.repeats < 1 or args.seconds <= 0 or args.speed <= 0 or args.spacing <= 0:
        raise NwmError("--paths and --repeats must be >= 1; --seconds, --speed and --spacing positive")
    if args.threads:
        torch.set_num_threads(args.threads)
    context = Context()
    rclpy.init(context=context, domain_id=args.domain_id)
    executor = ServingExecutor(context=context)
    overrides = [Parameter("checkpoint", value=args.checkpoint),
                 Parameter("max_candidates", value=max(256, args.paths)),
                 Parameter("max_steps", value=max(16, int(np.ceil(args.seconds / STEP_SECONDS))))]
    node = NwmNode(context=context, parameter_overrides=overrides)
    client = rclpy.create_node("bench_score_paths", context=context)
    executor.add_node(node)
    executor.add_node(client)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    try:
        if not bring_up(node):
            raise NwmError("nwm_node did not configure and activate; see its log")
        spinner.start()
        history, euler_steps = node.predictor.history_frames, args.euler_steps or node.predictor.euler_steps
        model = node.predictor.describe()
        rng = np.random.default_rng(0)
        frames = rng.integers(0, 256, (history + 1, 96, 128, 3), dtype=np.uint8)  # the last is the goal
        images = client.create_publisher(Image, "image", qos_profile_sensor_data)
        odometry = client.create_publisher(Odometry, "odom", 50)
        deadline = time.monotonic() + TIMEOUT_S
        while images.get_subscription_count() == 0 or odometry.get_subscription_count() == 0:
            if time.monotonic() > deadline:
                raise NwmError(f"nwm_node's subscriptions were not discovered in {TIMEOUT_S:.0f} s")
            time.sleep(0.01)
        pose = np.zeros(3)
        for index in range(history):  # the robot drives 0.1 m a step along x
            stamp = ns_to_stamp(START_NS + index * int(STEP_SECONDS * 1e9))
            pose = np.array([0.1 * index, 0.0, 0.0])
            odometry.publish(planar_odometry(pose, np.zeros(2), stamp))
            while len(node.odometry) <= index and time.monotonic() < deadline:
                time.sleep(0.005)
            images.publish(rgb_to_image(frames[index], stamp, "camera"))
            while node.predictor.history_length <= index and time.monotonic() < deadline:
                time.sleep(0.005)
        if node.predictor.history_length < history:
            raise NwmError(f"only {node.predictor.history_length} of {history} frames entered the history")

        service = client.create_client(ScorePaths, "/nwm_node/score_paths")
        if not service.wait_for_service(timeout_sec=TIMEOUT_S):
            raise NwmError("~/score_paths did not appear")
        paths = [poses_to_path(p, ns_to_stamp(0), "odom", step_ns=0)  # unstamped, as Nav2 planners leave them
                 for p in fan_of_arcs(args.paths, args.seconds, args.speed, args.spacing, pose)]
        goal = rgb_to_image(frames[-1], ns_to_stamp(0), "camera")
        requests = {count: ScorePaths.Request(paths=paths[:count], goal=goal, speed=args.speed,
                                              euler_steps=args.euler_steps) for count in sorted({1, args.paths})}
        round_trips = {count: [] for count in requests}
        compute = {count: [] for count in requests}
        cpu = {count: [] for count in requests}
        for repeat in range(args.repeats + 1):  # the first round warms up
            for count, request in requests.items():
                answered = threading.Event()
                started, started_cpu = time.perf_counter(), time.process_time()
                future = service.call_async(request)
                future.add_done_callback(lambda _: answered.set())
                answered.wait(TIMEOUT_S)
                response = future.result()
                if response is None or not response.success:
                    raise NwmError(f"score_paths failed: {'timeout' if response is None else response.message}")
                if repeat:
                    round_trips[count].append((time.perf_counter() - started) * 1e3)
                    cpu[count].append((time.process_time() - started_cpu) * 1e3)
                    compute[count].append(response.compute_ms)
                    print(f"  repeat {repeat}/{args.repeats}  {round_trips[count][-1]:8.1f} ms round trip, "
                          f"{compute[count][-1]:8.1f} ms compute, {cpu[count][-1]:8.1f} ms CPU  ({response.message})")
    finally:
        executor.shutdown(timeout_sec=2.0)
        client.destroy_node()
        node.destroy_node()
        context.try_shutdown()

    round_trip_ms, compute_ms, cpu_ms = (float(np.median(values[args.paths])) for values in (round_trips, compute, cpu))
    one_ms, one_cpu_ms = float(np.median(round_trips[1])), float(np.median(cpu[1]))
    marginal_ms, marginal_cpu_ms = ((total - one) / (args.paths - 1) if args.paths > 1 else float("nan")
                                    for total, one in ((round_trip_ms, one_ms), (cpu_ms, one_cpu_ms)))
    report = {"paths": args.paths, "seconds": args.seconds, "speed": args.speed, "spacing": args.spacing,
              "poses_per_path": len(paths[0].poses), "repeats": args.repeats, "euler_steps": euler_steps,
              "torch_threads": torch.get_num_threads(), "cpus": os.cpu_count(),
              "load_average": os.getloadavg()[0], "checkpoint": args.checkpoint or "embedded default", "model": model,
              "round_trip_ms": round_trips, "compute_ms": compute, "cpu_ms": cpu, "median_round_trip_ms": round_trip_ms,
              "median_compute_ms": compute_ms, "median_cpu_ms": cpu_ms,
              "round_trip_ms_per_path": round_trip_ms / args.paths,
              "cpu_ms_per_path": cpu_ms / args.paths, "one_path_round_trip_ms": one_ms, "one_path_cpu_ms": one_cpu_ms,
              "marginal_ms_per_path": marginal_ms, "marginal_cpu_ms_per_path": marginal_cpu_ms}
    print(f"\n{args.paths} paths of {args.seconds:g} s ({report['poses_per_path']} poses each), "
          f"{euler_steps} Euler steps, {report['torch_threads']} torch threads, load average "
          f"{report['load_average']:.2f}: median {round_trip_ms:.0f} ms round trip ({compute_ms:.0f} ms compute), "
          f"{round_trip_ms / args.paths:.1f} ms per path; one path {one_ms:.0f} ms, each further path "
          f"{marginal_ms:.1f} ms\nprocess CPU time: {cpu_ms:.0f} ms a request, {cpu_ms / args.paths:.1f} ms per path; "
          f"one path {one_cpu_ms:.0f} ms, each further path {marginal_cpu_ms:.1f} ms")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0

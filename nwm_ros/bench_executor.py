"""`nwm bench executor`: how many messages an executor delivers, stock rclpy vs ServingExecutor.

A publisher thread sends Odometry at a fixed rate on a best-effort, depth-5 topic (the
sensor-data QoS the camera uses) while the executor spins in another thread; the figure is
the share of messages that reached the callback. Both executors run side by side in one
process, alternating, so machine noise hits them alike.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

from nwm_core.errors import NwmError

EXECUTORS = ("rclpy MultiThreadedExecutor", "ServingExecutor")


def add_arguments(parser) -> None:
    parser.add_argument("--rate", type=float, default=200.0,
                        help="messages per second (200 = odometry + camera at 8x replay)")
    parser.add_argument("--seconds", type=float, default=3.0, help="length of each stream")
    parser.add_argument("--repeats", type=int, default=3, help="streams per executor, alternating")
    parser.add_argument("--domain-id", type=int, default=90)
    parser.add_argument("--json", type=Path, help="also write the figures here")


def delivered_share(executor_class, rate: float, seconds: float, domain_id: int) -> float:
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.qos import qos_profile_sensor_data

    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    executor = executor_class(num_threads=4, context=context)
    subscriber, publisher_node = (rclpy.create_node("bench_sub", context=context),
                                  rclpy.create_node("bench_pub", context=context))
    received = [0]
    subscriber.create_subscription(Odometry, "bench", lambda _: received.__setitem__(0, received[0] + 1),
                                   qos_profile_sensor_data)
    publisher = publisher_node.create_publisher(Odometry, "bench", qos_profile_sensor_data)
    executor.add_node(subscriber)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        deadline = time.monotonic() + 10.0
        while publisher.get_subscription_count() == 0:
            if time.monotonic() > deadline:
                raise NwmError(f"the benchmark subscriber was not discovered in 10 s on domain {domain_id}")
            time.sleep(0.01)
        time.sleep(0.5)  # let the subscriber match the publisher too
        count, period, start = int(rate * seconds), 1.0 / rate, time.perf_counter()
        for i in range(count):
            time.sleep(max(0.0, start + i * period - time.perf_counter()))
            publisher.publish(Odometry())
        time.sleep(0.5)  # drain
        return received[0] / count
    finally:
        executor.shutdown(timeout_sec=1.0)
        subscriber.destroy_node()
        publisher_node.destroy_node()
        context.try_shutdown()


def run(args) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from rclpy.executors import MultiThreadedExecutor

    from nwm_ros.executor import ServingExecutor

    classes = dict(zip(EXECUTORS, (MultiThreadedExecutor, ServingExecutor)))
    shares: dict[str, list[float]] = {name: [] for name in EXECUTORS}
    for repeat in range(args.repeats):
        for name, executor_class in classes.items():
            share = delivered_share(executor_class, args.rate, args.seconds, args.domain_id)
            shares[name].append(share)
            print(f"  repeat {repeat + 1}/{args.repeats}  {name:<28} {share:6.1%} delivered")
    print(f"\n{args.rate:.0f} msg/s for {args.seconds:.0f} s, best-effort depth 5, executor with 4 threads "
          f"(median of {args.repeats})\n")
    print("| executor | delivered | callbacks/s |\n|---|---|---|")
    report = {"rate_hz": args.rate, "seconds": args.seconds, "repeats": args.repeats, "cpus": os.cpu_count(),
              "executors": {}}
    for name, values in shares.items():
        median = sorted(values)[len(values) // 2]
        report["executors"][name] = {"delivered": values, "median_delivered": median}
        print(f"| {name} | {median:.1%} | {median * args.rate:.0f} |")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"\nwrote {args.json}")
    return 0

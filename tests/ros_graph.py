"""Helpers for launch-free ROS tests: bounded spinning, and streams of camera frames and odometry."""

from __future__ import annotations

import itertools
import math
import os
import threading
import time

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.action import ActionClient
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from nwm_core.data.image_codecs import encode_jpeg
from nwm_msgs.action import PlanTrajectory
from nwm_msgs.msg import ActionSequence, PlanarAction
from nwm_msgs.srv import PredictFutures
from nwm_ros.conversions import ns_to_stamp, rgb_to_image
from nwm_ros.executor import ServingExecutor
from nwm_ros.node import NwmNode

TIMEOUT_S = 60.0
STEP_NS = 250_000_000

# Domain ids 1..100 are safe on Linux; start from the pid so two suites on one host rarely collide.
_domain_ids = itertools.cycle(range(1, 101))
for _ in range(os.getpid() % 100):
    next(_domain_ids)


def next_domain_id() -> int:
    """A domain id of its own for each graph a test starts (in process or as a subprocess)."""
    return next(_domain_ids)


def spin_until(executor, predicate, timeout_s: float = TIMEOUT_S) -> bool:
    """Spin callbacks until `predicate()` holds, at most `timeout_s`; spin_once waits on work, never sleeps."""
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return predicate()


def camera_info(width: int, height: int, fov_degrees: float) -> CameraInfo:
    """A pinhole of `fov_degrees` across `width`, square pixels, principal point at the centre."""
    focal = (width / 2) / math.tan(math.radians(fov_degrees) / 2)
    message = CameraInfo(width=width, height=height, distortion_model="plumb_bob")
    message.k = [focal, 0.0, width / 2, 0.0, focal, height / 2, 0.0, 0.0, 1.0]
    return message


def camera_frame(index: int) -> np.ndarray:
    rng = np.random.default_rng(index)
    return rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)


def odometry(stamp_ns: int, x: float, yaw: float = 0.0, child_frame_id: str = "base_link") -> Odometry:
    message = Odometry()
    message.header.stamp, message.header.frame_id = ns_to_stamp(stamp_ns), "odom"
    message.child_frame_id = child_frame_id
    message.pose.pose.position.x = x
    message.pose.pose.orientation.z, message.pose.pose.orientation.w = np.sin(yaw / 2), np.cos(yaw / 2)
    return message


def candidates(n: int, steps: int = 8) -> list[ActionSequence]:
    return [ActionSequence(steps=[PlanarAction(dx=0.1, dy=0.01 * i, dtheta=0.02 * i)] * steps, step_dt=0.25)
            for i in range(n)]


def call(executor, client, request) -> PredictFutures.Response:
    assert client.wait_for_service(timeout_sec=TIMEOUT_S)
    future = client.call_async(request)
    executor.spin_until_future_complete(future, timeout_sec=TIMEOUT_S)
    assert future.done(), "no response within the timeout"
    return future.result()


def stream(executor, node, client, count: int, start: int = 0, compressed: bool = False, base_ns: int = 10**9 * 100,
           with_odometry: bool = True) -> None:
    """Publish `count` frames 0.25 s apart from `base_ns` (with odometry unless told not to) and wait until the
    node has taken them."""
    images = client.create_publisher(CompressedImage if compressed else Image,
                                     "image/compressed" if compressed else "image", qos_profile_sensor_data)
    odom = client.create_publisher(Odometry, "odom", 50)
    assert spin_until(executor, lambda: images.get_subscription_count() > 0 and odom.get_subscription_count() > 0)
    for i in range(start, start + count):
        stamp_ns = base_ns + i * STEP_NS
        received, kept = node.counters["odometry_received"], node.counters["frames_kept"]
        if with_odometry:
            odom.publish(odometry(stamp_ns, 0.1 * i))
            assert spin_until(executor, lambda: node.counters["odometry_received"] > received)
        if compressed:
            message = CompressedImage(format="jpeg", data=encode_jpeg(camera_frame(i)))
            message.header.stamp, message.header.frame_id = ns_to_stamp(stamp_ns), "camera"
        else:
            message = rgb_to_image(camera_frame(i), ns_to_stamp(stamp_ns), "camera")
        images.publish(message)
        assert spin_until(executor, lambda: node.counters["frames_kept"] > kept), f"frame {i} never entered the history"


def unconfigured_beside_manager(context, checkpoint: str) -> tuple[ServingExecutor, NwmNode, Node]:
    """An nwm_node left unconfigured (autostart off) and a `lifecycle_manager` node to drive it, on one executor."""
    executor = ServingExecutor(context=context)
    node = NwmNode(context=context, parameter_overrides=[Parameter("checkpoint", value=checkpoint),
                                                         Parameter("autostart", value=False)])
    manager = Node("lifecycle_manager", context=context)
    executor.add_node(node)
    executor.add_node(manager)
    return executor, node, manager


def activate(node) -> None:
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS


def goal_image() -> Image:
    return rgb_to_image(camera_frame(99), ns_to_stamp(0), "camera")


def send_plan(executor, action: ActionClient, feedback=None, **fields):
    """Send a PlanTrajectory goal; returns its goal handle (accepted or not)."""
    assert action.wait_for_server(timeout_sec=TIMEOUT_S)
    sent = action.send_goal_async(PlanTrajectory.Goal(**fields), feedback_callback=feedback)
    executor.spin_until_future_complete(sent, timeout_sec=TIMEOUT_S)
    assert sent.done(), "the goal was neither accepted nor rejected"
    return sent.result()


def wait_result(executor, handle):
    future = handle.get_result_async()
    executor.spin_until_future_complete(future, timeout_sec=TIMEOUT_S)
    assert future.done(), "no plan result within the timeout"
    return future.result()


class ComputeProbe:
    """Wraps predictor methods and records the most calls that ran at once (the node's one-at-a-time policy)."""

    def __init__(self):
        self.running = self.peak = 0
        self._lock = threading.Lock()

    def wrap(self, method):
        def tracked(*args, **kwargs):
            with self._lock:
                self.running += 1
                self.peak = max(self.peak, self.running)
            try:
                return method(*args, **kwargs)
            finally:
                with self._lock:
                    self.running -= 1
        return tracked


class KeptFrames:
    """Wraps `node.predictor.add_frame`: the stamps of the frames that entered the history, in order.

    Counting on the stamps, or waiting for the next frames, makes a test independent of how fast
    this machine is and of when the node got to a queued frame.
    """

    def __init__(self, node):
        self.stamps_ns: list[int] = []
        self._entered = threading.Condition()
        add_frame = node.predictor.add_frame

        def counted(rgb, stamp_ns, *args, **kwargs):
            latent = add_frame(rgb, stamp_ns, *args, **kwargs)
            with self._entered:
                self.stamps_ns.append(stamp_ns)
                self._entered.notify_all()
            return latent
        node.predictor.add_frame = counted

    def __len__(self) -> int:
        return len(self.stamps_ns)

    def wait_for(self, count: int, timeout_s: float = TIMEOUT_S) -> bool:
        """Block (off the spinning thread) until `count` frames have entered in all."""
        with self._entered:
            return self._entered.wait_for(lambda: len(self.stamps_ns) >= count, timeout=timeout_s)


class Camera30Hz:
    """A camera publishing raw frames at 30 Hz on its own executor thread, stamped by the wall clock.

    Its own thread keeps the rate independent of how busy the node's executor is, and wall-clock
    stamps make "frames per second of stream time" mean frames per second.
    """

    RATE_HZ = 30.0

    def __init__(self, context, name: str = "camera_30hz"):
        self.node = Node(name, context=context)
        self.publisher = self.node.create_publisher(Image, "image", qos_profile_sensor_data)
        self.frame = rgb_to_image(camera_frame(0), ns_to_stamp(0), "camera")
        self.published = 0
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)

    def _publish(self) -> None:
        self.frame.header.stamp = self.node.get_clock().now().to_msg()
        self.publisher.publish(self.frame)
        self.published += 1

    def __enter__(self) -> "Camera30Hz":
        self.started = time.perf_counter()
        self.node.create_timer(1 / self.RATE_HZ, self._publish)
        self._thread.start()
        return self

    def rate_hz(self) -> float:
        return self.published / (time.perf_counter() - self.started)

    def __exit__(self, *exc) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self._thread.join(TIMEOUT_S)
        self.node.destroy_node()

"""Publishing a recorded bag into a live ROS graph with its original timing.

Messages go out as the bag's own serialized bytes (`publish_raw`), so nothing is decoded on
the way; ROS 1 bags are converted to CDR by `rosbags` first. Timing follows recording time
divided by `rate`; `rate=0` publishes as fast as the graph takes it (tests, soak).
"""

from __future__ import annotations

import importlib
import threading
import time
from pathlib import Path

from rclpy.node import Node

from nwm_core.data.rosbag import open_bag
from nwm_core.errors import DataError


def message_class(msgtype: str):
    """The rclpy class of 'pkg/msg/Type'; a type this install lacks is a clear error."""
    package, _, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError):
        raise DataError(f"message type {msgtype} is not available in this ROS install") from None


def parse_remaps(remaps: list[str]) -> dict[str, str]:
    """['/a:=/b', ...] -> {'/a': '/b'}."""
    pairs = {}
    for remap in remaps:
        source, sep, target = remap.partition(":=")
        if not sep or not source or not target:
            raise DataError(f"bad remap '{remap}': use FROM:=TO, e.g. /image_raw/compressed:=/image/compressed")
        pairs[source] = target
    return pairs


class BagPlayer:
    def __init__(self, node: Node, path: Path, rate: float = 1.0, remap: dict[str, str] | None = None,
                 topics: list[str] | None = None, wait_for_subscribers_s: float = 2.0, start_delay_s: float = 0.5):
        if rate < 0:
            raise DataError(f"rate must be >= 0 (0 = as fast as possible), got {rate}")
        self.node, self.path, self.rate = node, Path(path), rate
        self.remap, self.topics = remap or {}, topics
        self.wait_for_subscribers_s = wait_for_subscribers_s  # so the first messages are not lost to discovery
        # Matching is asymmetric: a publisher can see a subscriber before that subscriber has
        # matched it, and best-effort data sent meanwhile is dropped (`ros2 bag play --delay`).
        self.start_delay_s = start_delay_s
        self.published = 0
        self._publishers: dict[str, object] = {}

    def _publisher(self, topic: str, msgtype: str):
        if topic not in self._publishers:
            self._publishers[topic] = self.node.create_publisher(message_class(msgtype),
                                                                 self.remap.get(topic, topic), 50)
        return self._publishers[topic]

    def play(self, stop: threading.Event | None = None, until_ns: int | None = None) -> int:
        """Publish every message (up to bag time `until_ns` from the start); returns how many."""
        stop = stop or threading.Event()
        ros1 = self.path.suffix == ".bag"
        with open_bag(self.path) as (reader, typestore):
            connections = [c for c in reader.connections if self.topics is None or c.topic in self.topics]
            publishers = {c.topic: self._publisher(c.topic, c.msgtype) for c in connections}
            deadline = time.monotonic() + self.wait_for_subscribers_s
            while not all(p.get_subscription_count() for p in publishers.values()) and time.monotonic() < deadline:
                if stop.wait(0.02):
                    return self.published
            if stop.wait(self.start_delay_s):
                return self.published
            start_ns = reader.start_time
            wall_start = time.monotonic()
            for connection, stamp_ns, raw in reader.messages(connections=connections):
                offset_ns = stamp_ns - start_ns
                if until_ns is not None and offset_ns > until_ns:
                    break
                if self.rate > 0 and stop.wait(max(0.0, wall_start + offset_ns / 1e9 / self.rate - time.monotonic())):
                    break
                if stop.is_set():
                    break
                data = typestore.ros1_to_cdr(raw, connection.msgtype) if ros1 else raw
                publishers[connection.topic].publish(bytes(data))
                self.published += 1
        return self.published

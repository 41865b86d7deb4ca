"""Load (concurrent clients while the camera streams) and soak (10,000 frames) on the live node."""

from __future__ import annotations

import gc
import resource
import time

import numpy as np
import pytest
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from ros_graph import TIMEOUT_S, Camera30Hz, KeptFrames, camera_frame, candidates, odometry, spin_until, stream
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image

from nwm_core.serving.memory import retain_freed_memory
from nwm_msgs.srv import PredictFutures
from nwm_ros.conversions import ns_to_stamp, rgb_to_image

CLIENTS, CALLS_PER_CLIENT = 4, 25


def active(graph):
    executor, node, client = graph
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    node.trigger_activate()
    return executor, node, client


@pytest.mark.slow
def test_four_clients_while_the_camera_streams_at_30_hz(graph, record_property):
    executor, node, client = active(graph)
    stream(executor, node, client, 2)
    clients = [Node(f"load_client_{i}", context=executor.context) for i in range(CLIENTS)]
    latencies: list[float] = []
    answered = [0] * CLIENTS
    services = []
    for client_node in clients:
        executor.add_node(client_node)
        services.append(client_node.create_client(PredictFutures, "/nwm_node/predict_futures"))
        assert services[-1].wait_for_service(timeout_sec=TIMEOUT_S)

    def next_call(index, sent=None):
        """Each client keeps exactly one request in flight until it has made its 25 calls."""
        if sent is not None:
            assert sent.result().success, sent.result().message
            latencies.append(time.perf_counter() - sent.started)
            answered[index] += 1
        if answered[index] < CALLS_PER_CLIENT:
            future = services[index].call_async(PredictFutures.Request(candidates=candidates(4), euler_steps=1))
            future.started = time.perf_counter()
            future.add_done_callback(lambda done: next_call(index, done))

    kept = KeptFrames(node)

    def clock_ns() -> int:
        return node.get_clock().now().nanoseconds  # the camera's stamps are this clock

    try:
        with Camera30Hz(executor.context) as camera:
            assert spin_until(executor, lambda: node.counters["frames_kept"] > 2)  # the camera is matched
            window_start_ns, started = clock_ns(), time.perf_counter()
            for index in range(CLIENTS):
                next_call(index)
            assert spin_until(executor, lambda: sum(answered) == CLIENTS * CALLS_PER_CLIENT, timeout_s=600)
            elapsed = time.perf_counter() - started
            window_end_ns = clock_ns()
            camera_rate = camera.rate_hz()
            # frames queued while the last replies went out still enter: wait for one stamped after the window
            assert spin_until(executor, lambda: len(kept) and kept.stamps_ns[-1] > window_end_ns)
    finally:
        for client_node in clients:
            executor.remove_node(client_node)
            client_node.destroy_node()
    stamps = np.array(kept.stamps_ns)
    first, last = np.searchsorted(stamps, window_start_ns) - 1, np.searchsorted(stamps, window_end_ns)
    spanning = stamps[max(first, 0): last + 1] / 1e9  # the kept frames just before, in and just after the window
    kept_rate, gaps = (len(spanning) - 1) / (spanning[-1] - spanning[0]), np.diff(spanning)
    p50, p95 = np.percentile(np.array(latencies) * 1e3, [50, 95])
    record_property("load", dict(calls=len(latencies), p50_ms=p50, p95_ms=p95, kept_hz=kept_rate, camera_hz=camera_rate,
                                 seconds=elapsed))
    print(f"\nload: {len(latencies)} calls from {CLIENTS} clients in {elapsed:.1f} s, p50 {p50:.0f} ms, "
          f"p95 {p95:.0f} ms; camera {camera_rate:.1f} Hz, {kept_rate:.2f} frames/s entered the history, "
          f"their stamps at most {gaps.max():.3f} s apart")
    assert len(latencies) == CLIENTS * CALLS_PER_CLIENT
    assert camera_rate >= 25.0  # the test really streamed at about 30 Hz
    # The 4 Hz history keeps up: every 0.25 s tick of the window gave a frame. Counted on the
    # frames' own stamps, not on when the node got to them: a kept frame is at most one 30 Hz
    # period past its tick, and a missed tick would leave a gap of at least 0.5 s - 33 ms.
    assert first >= 0, "no frame was kept before the clients started"
    assert gaps.max() < 0.45, f"a tick got no frame: gaps up to {gaps.max():.3f} s among {len(gaps)}"


def rss_bytes() -> int:
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * resource.getpagesize()


@pytest.mark.slow
def test_soak_10000_frames_with_a_prediction_every_50(graph, record_property):
    retain_freed_memory()  # as every node process does (run_node); whether tests/bench ran first must not matter
    executor, node, client = active(graph)
    images = client.create_publisher(Image, "image", qos_profile_sensor_data)
    odom = client.create_publisher(Odometry, "odom", 50)
    service = client.create_client(PredictFutures, "/nwm_node/predict_futures")
    assert service.wait_for_service(timeout_sec=TIMEOUT_S)
    assert spin_until(executor, lambda: images.get_subscription_count() > 0 and odom.get_subscription_count() > 0)
    frame = rgb_to_image(camera_frame(1), ns_to_stamp(0), "camera")
    answered, sent, rss, cache_bytes = 0, 0, {}, set()
    for i in range(10_000):
        stamp = 10**9 * 100 + i * 250_000_000
        frame.header.stamp = ns_to_stamp(stamp)
        kept = node.counters["frames_kept"]
        odom.publish(odometry(stamp, 0.01 * i))
        images.publish(frame)
        assert spin_until(executor, lambda: node.counters["frames_kept"] > kept), f"frame {i} was lost"
        if i % 50 == 49:
            future = service.call_async(PredictFutures.Request(candidates=candidates(4), euler_steps=1))
            sent += 1
            executor.spin_until_future_complete(future, timeout_sec=TIMEOUT_S)
            answered += bool(future.done() and future.result().success)
            cache_bytes.add(node.predictor.cache_nbytes())
        if i in (1_000, 9_999):  # after warm-up, and at the end
            gc.collect()
            rss[i] = rss_bytes()
    growth = rss[9_999] / rss[1_000] - 1
    record_property("soak", dict(frames=10_000, predictions=sent, rss_growth=growth))
    print(f"\nsoak: 10000 frames, {answered}/{sent} predictions answered, RSS {rss[1_000] / 2**20:.0f} -> "
          f"{rss[9_999] / 2**20:.0f} MiB ({growth:+.1%}), cache bytes {sorted(cache_bytes)}")
    assert answered == sent == 200
    assert len(cache_bytes) == 1
    assert growth <= 0.05

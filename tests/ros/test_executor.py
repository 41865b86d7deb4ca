"""ServingExecutor: each ready callback reaches the thread pool once, so a burst is not starved."""

from __future__ import annotations

from collections import Counter

from nav_msgs.msg import Odometry
from rclpy.node import Node
from ros_graph import next_domain_id, spin_until

from nwm_ros.executor import ServingExecutor

BURST = 300


def test_a_burst_of_messages_is_handed_to_the_pool_once_per_callback(ros_context):
    executor = ServingExecutor(context=ros_context)
    submitted: Counter = Counter()
    submit = executor._executor.submit

    def counting_submit(function, handler):
        submitted[handler] += 1
        return submit(function, handler)

    executor._executor.submit = counting_submit  # the stock executor re-submits queued handlers (rclpy#1452)
    subscriber, publisher_node = (Node("burst_subscriber", context=ros_context),
                                  Node("burst_publisher", context=ros_context))
    received = []
    subscriber.create_subscription(Odometry, "burst", received.append, BURST)
    publisher = publisher_node.create_publisher(Odometry, "burst", BURST)
    executor.add_node(subscriber)
    executor.add_node(publisher_node)
    try:
        assert spin_until(executor, lambda: publisher.get_subscription_count() > 0)
        submitted.clear()
        for _ in range(BURST):
            publisher.publish(Odometry())
        assert spin_until(executor, lambda: len(received) == BURST)
        assert max(submitted.values()) == 1, f"a handler was queued {max(submitted.values())} times"
        assert sum(submitted.values()) >= BURST  # one handler per message taken
    finally:
        executor.shutdown(timeout_sec=2.0)
        subscriber.destroy_node()
        publisher_node.destroy_node()


def test_a_context_shut_down_under_the_spin_loop_ends_the_spin_instead_of_raising(ros_context):
    """Ctrl-C shuts the context down from a signal handler, possibly between spin's check of the context
    and its next wait: that wait then fails in rcl, and must end the spin, not crash nwm_node's exit."""
    executor, node = ServingExecutor(context=ros_context), Node("shutdown_race", context=ros_context)
    executor.add_node(node)
    try:
        executor.spin_once(timeout_sec=0.05)
        ros_context.try_shutdown()
        executor._spin_once_impl(timeout_sec=0.05)  # the wait spin() would make right after its check
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()


def test_the_executor_benchmark_writes_its_figures(tmp_path, capsys):
    import json

    from nwm_ros.cli import run as nwm

    out = tmp_path / "executor.json"
    assert nwm(["bench", "executor", "--rate", "100", "--seconds", "1", "--repeats", "3",
                "--domain-id", str(next_domain_id()), "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert set(report["executors"]) == {"rclpy MultiThreadedExecutor", "ServingExecutor"}
    assert report["executors"]["ServingExecutor"]["median_delivered"] > 0.9
    assert "| ServingExecutor |" in capsys.readouterr().out

"""Launch-free ROS fixtures: one rclpy Context and domain id per test, torn down in `finally`."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

rclpy = pytest.importorskip("rclpy", reason="rclpy missing: run `make setup` (CI always has it)")
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from ros_graph import next_domain_id

from nwm_ros import node as nwm_node
from nwm_ros.executor import ServingExecutor
from nwm_ros.node import NwmNode


@pytest.fixture(autouse=True)
def eager_nodes(request, monkeypatch):
    """nwm_node compiles its query path by default, 5-20 s per candidate count: the ROS tests' nodes serve
    eagerly, but for the tests of compiling and of the declared defaults (marked `declared_defaults`)."""
    if request.node.get_closest_marker("declared_defaults") is None:
        _, descriptor = nwm_node.PARAMETERS["compile_candidates"]
        monkeypatch.setitem(nwm_node.PARAMETERS, "compile_candidates", ([0], descriptor))


@pytest.fixture
def ros_context():
    context = Context()
    rclpy.init(context=context, domain_id=next_domain_id())
    try:
        yield context
    finally:
        context.try_shutdown()


@pytest.fixture
def executor(ros_context):
    executor = SingleThreadedExecutor(context=ros_context)
    try:
        yield executor
    finally:
        for node in list(executor.get_nodes()):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown(timeout_sec=1.0)


@pytest.fixture
def graph(ros_context, checkpoint):
    """(executor, nwm node, client node); the nwm node starts unconfigured."""
    executor = ServingExecutor(context=ros_context)
    node = NwmNode(context=ros_context, parameter_overrides=[Parameter("checkpoint", value=checkpoint)])
    client = Node("test_client", context=ros_context)
    executor.add_node(node)
    executor.add_node(client)
    try:
        yield executor, node, client
    finally:
        executor.shutdown(timeout_sec=2.0)
        client.destroy_node()
        node.destroy_node()

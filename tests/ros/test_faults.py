"""Faults: a client that vanishes mid-call, a compile that fails, Ctrl-C during a prediction, a truncated bag."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from ros_graph import TIMEOUT_S, call, camera_frame, candidates, next_domain_id, stream

from nwm_msgs.srv import PredictFutures
from nwm_core.serving import Predictor
from nwm_ros.cli import main as nwm
from nwm_ros.conversions import ns_to_stamp, rgb_to_image


# rclpy warns that the vanished client will not get its response: that is the fault being injected
@pytest.mark.filterwarnings("ignore:failed to send response:RuntimeWarning")
def test_a_client_that_disappears_mid_call_does_not_hurt_the_node(graph):
    executor, node, client_node = graph
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    node.trigger_activate()
    stream(executor, node, client_node, 2)
    leaving = Node("leaving_client", context=executor.context)
    service = leaving.create_client(PredictFutures, "/nwm_node/predict_futures")
    assert service.wait_for_service(timeout_sec=TIMEOUT_S)
    requests_before = node.counters["requests"]
    service.call_async(PredictFutures.Request(candidates=candidates(32), euler_steps=4))
    executor.add_node(leaving)
    executor.spin_once(timeout_sec=1.0)  # let the request reach the node
    executor.remove_node(leaving)
    leaving.destroy_node()
    staying = client_node.create_client(PredictFutures, "/nwm_node/predict_futures")
    response = call(executor, staying, PredictFutures.Request(candidates=candidates(2)))
    assert response.success, response.message
    assert node.counters["requests"] == requests_before + 2


def test_a_compile_that_fails_leaves_the_node_serving_eagerly(graph, monkeypatch):
    executor, node, client_node = graph

    def no_compiler(self, candidates):
        raise RuntimeError("no C++ compiler")

    monkeypatch.setattr(Predictor, "compile_queries", no_compiler)
    assert node.set_parameters([Parameter("compile_candidates", value=2)])[0].successful
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS  # the speed-up is lost, not the node
    node.trigger_activate()
    assert node.predictor.compiled_candidates is None and node.predictor.model.compiled_queries is None
    stream(executor, node, client_node, 2)
    service = client_node.create_client(PredictFutures, "/nwm_node/predict_futures")
    response = call(executor, service, PredictFutures.Request(candidates=candidates(2)))
    assert response.success, response.message


def test_ctrl_c_during_a_prediction_shuts_down_cleanly(checkpoint):
    domain_id = next_domain_id()
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    process = subprocess.Popen([sys.executable, "-m", "nwm_ros.node", "--ros-args", "-p", f"checkpoint:={checkpoint}"],
                               env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    client = Node("sigint_client", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(client)
    try:
        service = client.create_client(PredictFutures, "/nwm_node/predict_futures")
        assert service.wait_for_service(timeout_sec=TIMEOUT_S), "nwm_node did not come up"
        images = client.create_publisher(type(rgb_to_image(camera_frame(0), ns_to_stamp(0), "c")), "image", 10)
        ready = None
        for i in range(50):  # until the node has a frame: each answer tells
            images.publish(rgb_to_image(camera_frame(i), ns_to_stamp(10**9 * (1 + i)), "camera"))
            ready = call(executor, service, PredictFutures.Request(candidates=candidates(1), euler_steps=1))
            if ready.success:
                break
        assert ready is not None and ready.success, ready.message if ready else "no answer"
        heavy = service.call_async(PredictFutures.Request(candidates=candidates(120), euler_steps=50))
        executor.spin_once(timeout_sec=1.0)  # the node is now inside the prediction
        assert not heavy.done()
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
        executor.shutdown(timeout_sec=1.0)
        client.destroy_node()
        context.try_shutdown()
    assert process.returncode == 0, stderr
    assert "Traceback" not in stderr, stderr


def test_a_truncated_source_bag_is_reported_and_nothing_is_written(shared_data, tmp_path, capsys):
    source = tmp_path / "source"
    assert nwm(["bag", "convert", str(shared_data / "go_stanford" / "no1vc_10_0"), str(source)]) == 0
    (mcap,) = source.glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])  # recording cut off mid-write
    capsys.readouterr()
    out = tmp_path / "converted"
    assert nwm(["bag", "convert", str(source), str(out)]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("nwm bag: error:") and str(source) in error and len(error.splitlines()) == 1
    assert not out.exists() and not (tmp_path / ".converted.partial").exists()

"""Bag conversion, replay into a live node, and streaming while predictions run."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
from rclpy.lifecycle import TransitionCallbackReturn
from ros_graph import TIMEOUT_S, Camera30Hz, KeptFrames, call, candidates, next_domain_id, spin_until, stream

import nwm_ros.bag_cli as bag_cli
from nwm_core.data.sources import read_trajectory
from nwm_msgs.srv import PredictFutures
from nwm_ros.cli import run as nwm
from nwm_ros.replay import BagPlayer


@pytest.fixture(scope="module")
def go_stanford_bag(shared_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("bags") / "no1vc_7_0"
    assert nwm(["bag", "convert", str(shared_data / "go_stanford" / "no1vc_7_0"), str(out)]) == 0
    return out


def test_convert_keeps_every_step_of_the_real_recording(go_stanford_bag, shared_data):
    source = read_trajectory(shared_data / "go_stanford" / "no1vc_7_0")
    converted = read_trajectory(go_stanford_bag)
    assert len(converted) == len(source) == 60
    np.testing.assert_allclose(converted.poses, source.poses, atol=1e-6)
    assert np.abs(converted.frames.astype(int) - source.frames).mean() < 3  # JPEG re-encoding only


def test_failed_conversion_leaves_nothing_that_looks_valid(shared_data, tmp_path, monkeypatch):
    def write_then_fail(trajectory, path, **kwargs):
        path.mkdir(parents=True)
        (path / "metadata.yaml").write_text("half written")
        raise OSError("disk full")

    monkeypatch.setattr(bag_cli, "write_bag_trajectory", write_then_fail)
    out = tmp_path / "bag"
    with pytest.raises(OSError, match="disk full"):
        nwm(["bag", "convert", str(shared_data / "go_stanford" / "no1vc_10_0"), str(out)])
    assert list(tmp_path.iterdir()) == []


def test_convert_refuses_to_overwrite_and_names_bad_sources(tmp_path, capsys):
    (tmp_path / "exists").mkdir()
    assert nwm(["bag", "convert", str(tmp_path), str(tmp_path / "exists")]) == 2
    assert "exists; pass --force" in capsys.readouterr().err
    assert nwm(["bag", "convert", str(tmp_path / "missing"), str(tmp_path / "out")]) == 2
    assert "missing: not found" in capsys.readouterr().err


def test_replaying_a_converted_go_stanford_bag_fills_the_history(graph, go_stanford_bag):
    executor, node, client_node = graph
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    node.trigger_activate()
    # 2x: 8 frames/s plus 40 odometry/s. At 8x (32 + 160) one clean-clone CI run kept fewer than
    # 60 frames; a busy node can lose frames from the best-effort image queue (depth 5).
    player = BagPlayer(client_node, go_stanford_bag, rate=2.0)
    replay = threading.Thread(target=player.play)
    replay.start()
    try:
        assert spin_until(executor, lambda: not replay.is_alive() and node.counters["frames_kept"] == 60), \
            node.counters
    finally:
        replay.join(TIMEOUT_S)
    assert player.published == 60 + 59 * 5 + 1  # every image and every odometry message
    client = client_node.create_client(PredictFutures, "/nwm_node/predict_futures")
    response = call(executor, client, PredictFutures.Request(candidates=candidates(3), return_frames=True))
    assert response.success and len(response.frames) == 3 and response.history_length == 4
    assert node.counters["images_rejected"] == node.counters["odometry_rejected"] == 0


def test_frames_keep_entering_the_history_while_a_prediction_runs(graph):
    executor, node, client_node = graph
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    node.trigger_activate()
    stream(executor, node, client_node, 4)
    client = client_node.create_client(PredictFutures, "/nwm_node/predict_futures")
    kept, entered_during = KeptFrames(node), []
    predict = node.predictor.predict

    def long_predict(*args, **kwargs):
        """A prediction that lasts until two more frames came, however fast this machine computes it."""
        before = len(kept)
        prediction = predict(*args, **kwargs)
        kept.wait_for(before + 2)
        entered_during.append(len(kept) - before)
        return prediction
    node.predictor.predict = long_predict
    with Camera30Hz(executor.context):
        assert spin_until(executor, lambda: len(kept) > 0)  # the camera is matched
        stamp_before = node.predictor.snapshot().stamp_ns
        response = call(executor, client, PredictFutures.Request(candidates=candidates(8), euler_steps=1))
    assert response.success, response.message
    assert entered_during[0] >= 2, "frames did not enter the history while the prediction ran"
    # the reply describes the history it started from, not frames that arrived meanwhile (a frame
    # may still enter between reading stamp_before and the service taking the request)
    reply_stamp = response.history_stamp.sec * 10**9 + response.history_stamp.nanosec
    assert stamp_before <= reply_stamp < node.predictor.snapshot().stamp_ns


@pytest.mark.parametrize("storage", ["ros1", "recon"])
def test_convert_reads_ros1_scand_layout_and_recon_files(tmp_path, storage):
    from nwm_core.data.recon import write_recon_trajectory
    from nwm_core.data.rosbag import write_bag_trajectory
    from nwm_core.data.synth.generate import synthetic_trajectory

    trajectory = synthetic_trajectory(seed=4, steps=6)
    if storage == "ros1":
        source = write_bag_trajectory(trajectory, tmp_path / "scand.bag", storage="ros1",
                                      image_topic="/camera/rgb/image_raw/compressed",
                                      odometry_topic="/jackal_velocity_controller/odom")
    else:
        source = write_recon_trajectory(trajectory, tmp_path / "recon.h5")
    assert nwm(["bag", "convert", str(source), str(tmp_path / "out")]) == 0
    converted = read_trajectory(tmp_path / "out")
    assert len(converted) == 6
    np.testing.assert_allclose(converted.poses, trajectory.poses, atol=1e-6)


def test_bag_predict_runs_the_model_offline(checkpoint, tmp_path, capsys):
    sample = str(Path(__file__).resolve().parents[2] / "bags" / "sample_synthetic")
    assert nwm(["bag", "predict", sample, "--checkpoint", checkpoint, "--every", "12", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "4 predictions 1 s ahead" in out and "copy-last-frame" in out
    assert (tmp_path / "predictions.png").stat().st_size > 0


def test_the_demo_runs_end_to_end_and_writes_its_pictures(checkpoint, tmp_path):
    import subprocess
    import sys

    result = subprocess.run([sys.executable, "-m", "nwm_ros.cli", "demo", "--checkpoint", checkpoint,
                             "--candidates", "6", "--rate", "8", "--out", str(tmp_path), "--eager",
                             "--domain-id", str(next_domain_id())],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    assert "predict_futures, 6 candidates -> 6 frames" in result.stdout
    assert "plan_trajectory -> 8 poses" in result.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == ["candidates.png", "history.png", "plan.png"]


def test_convert_keeps_the_camera_info_or_writes_the_one_given(tmp_path):
    from dataclasses import replace

    from nwm_core.data.gnm import write_gnm_trajectory
    from nwm_core.data.rosbag import write_bag_trajectory
    from nwm_core.data.synth.generate import synthetic_trajectory

    trajectory = replace(synthetic_trajectory(seed=4, steps=6), fov_degrees=90.0)  # the renderer's camera
    source = write_bag_trajectory(trajectory, tmp_path / "with_info", image_topic="/front/image_raw/compressed")
    assert nwm(["bag", "convert", str(source), str(tmp_path / "out"), "--image-topic",
                "/front/image_raw/compressed"]) == 0
    assert read_trajectory(tmp_path / "out").fov_degrees == pytest.approx(90.0)  # /camera_info beside /image
    folder = write_gnm_trajectory(replace(trajectory, fov_degrees=None), tmp_path / "gnm")
    assert nwm(["bag", "convert", str(folder), str(tmp_path / "plain")]) == 0
    assert read_trajectory(tmp_path / "plain").fov_degrees is None
    assert nwm(["bag", "convert", str(folder), str(tmp_path / "given"), "--fov-degrees", "101.5"]) == 0
    assert read_trajectory(tmp_path / "given").fov_degrees == pytest.approx(101.5)
    assert nwm(["bag", "convert", str(source), str(tmp_path / "twice"), "--image-topic",
                "/front/image_raw/compressed", "--fov-degrees", "60"]) == 2  # the source has its own
    assert nwm(["bag", "convert", str(folder), str(tmp_path / "bad"), "--fov-degrees", "nan"]) == 2

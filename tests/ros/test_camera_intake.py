"""nwm_node's camera intake without a ROS graph: the CameraInfo topic's layout, malformed and mismatched ones
refused by reason, the fallback and its WARN, and a camera's field of view moving a turn's predicted frame."""

from __future__ import annotations


import numpy as np
import pytest
import torch
from diagnostic_msgs.msg import DiagnosticStatus
from ros_graph import camera_info
from sensor_msgs.msg import CameraInfo

from nwm_core.data.camera import square_crop_fov
from nwm_core.model import ModelConfig, WorldModel
from nwm_core.ops.warp import yaw_warp_latent, yaw_warp_matrix
from nwm_core.representation import load_representation
from nwm_core.serving.predictor import Predictor
from nwm_core.trained_model import TrainedModel
from nwm_core.errors import RequestError
from nwm_ros.camera_intake import PARAMETERS, CameraIntake, camera_info_topic, camera_model


class Logger:
    def __init__(self):
        self.warnings: list[str] = []

    def warning(self, text: str, **_) -> None:
        self.warnings.append(text)


def make_intake(**parameters) -> tuple[CameraIntake, dict, Logger]:
    values = {name: default for name, (default, _) in PARAMETERS.items()} | parameters
    logger = Logger()
    return CameraIntake(values.__getitem__, lambda: 5.0, logger), values, logger


def test_the_topic_is_the_camera_info_beside_the_image():
    assert camera_info_topic("", "/front/image_raw") == "/front/camera_info"
    assert camera_info_topic("", "/image") == "/camera_info"
    assert camera_info_topic("", "image") == "camera_info"
    assert camera_info_topic("/calibrated/info", "/front/image_raw") == "/calibrated/info"


def test_a_valid_camera_info_gives_the_field_of_view_after_the_centre_crop():
    intake, _, _ = make_intake()
    intake.on_camera_info(camera_info(640, 480, 90.0))
    assert intake.fov_for((480, 640, 3)) == pytest.approx(square_crop_fov(90.0, 640, 480))
    assert intake.fov_for((480, 640, 3)) == pytest.approx(73.7398, abs=1e-4)  # 2 atan(240 / 320)
    assert intake.source == "camera_info" and intake.health() is None
    values = intake.values(6.0, 73.74)
    assert values["camera_fov_source"] == "camera_info" and values["camera_info_age_s"] == "1.00"


@pytest.mark.parametrize("edit, reason", [
    (lambda m: setattr(m, "k", [float("nan")] + list(m.k[1:])), "k_not_finite"),
    (lambda m: setattr(m, "k", [0.0] + list(m.k[1:])), "focal"),
    (lambda m: setattr(m, "k", list(m.k[:4]) + [-1.0] + list(m.k[5:])), "focal"),
    (lambda m: setattr(m, "width", 0), "size"),
    (lambda m: setattr(m, "binning_x", 2), "binning_roi"),
    (lambda m: setattr(m.roi, "width", 320), "binning_roi"),
])
def test_a_malformed_camera_info_is_refused_and_counted_by_reason(edit, reason):
    intake, _, logger = make_intake(camera_fov_degrees=100.0)
    message = camera_info(640, 480, 90.0)
    edit(message)
    intake.on_camera_info(message)  # never raises
    assert intake.latest is None and intake.rejections == {reason: 1}
    assert logger.warnings and intake.last_rejection.startswith(reason)
    assert intake.fov_for((480, 640, 3)) == pytest.approx(square_crop_fov(100.0, 640, 480))  # the fallback
    level, text = intake.health()
    assert level == DiagnosticStatus.WARN and "camera_fov_degrees=100" in text and reason in text


def test_a_camera_info_for_another_image_size_is_refused_once_and_the_fallback_serves():
    intake, _, _ = make_intake()
    intake.on_camera_info(camera_info(1280, 720, 90.0))
    for _ in range(3):
        assert intake.fov_for((96, 96, 3)) is None  # camera_fov_degrees 0: the model's own camera
    assert intake.rejections == {"size_mismatch": 1} and intake.source == "model"
    level, text = intake.health()
    assert level == DiagnosticStatus.WARN and "model's own configured camera" in text and "1280x720" in text


def test_without_any_camera_info_the_node_warns_and_serves_the_model_camera():
    intake, values, _ = make_intake()
    assert intake.fov_for((480, 640, 3)) is None
    level, text = intake.health()
    assert level == DiagnosticStatus.WARN and "no valid camera info yet" in text
    values["camera_fov_degrees"] = 120.0
    assert intake.fov_for((480, 640, 3)) == pytest.approx(square_crop_fov(120.0, 640, 480))
    assert intake.source == "parameter"
    with pytest.raises(Exception):
        camera_model(CameraInfo())  # all zeros: size 0


def warp_only_predictor() -> Predictor:
    """A model whose network adds nothing (its output layers start at zero): a prediction is the shared noise plus
    the last frame turned by the action, so what the camera changes is the warp alone."""
    representation = load_representation("pixel")
    cfg = ModelConfig.preset("tiny", latent_channels=representation.channels, anchor="yaw_warp",
                             prediction="warp_residual")
    trained = TrainedModel(WorldModel(cfg).eval(), representation, "pixel",
                           {"history_frames": 2, "euler_steps": 1, "action_prior": "go_stanford"})
    return Predictor(trained, dtype="float32")


def test_a_camera_info_with_another_field_of_view_moves_a_turns_predicted_frame_by_its_columns():
    predictor, intake = warp_only_predictor(), make_intake()[0]
    frame = np.zeros((64, 64, 3), np.uint8)
    frame[:, 36:40] = 255  # one bright latent column (9) right of the centre
    predictor.add_frame(frame, 1)
    turn = np.array([[[0.0, 0.0, -0.3]]], np.float32)  # right, 17 degrees: content moves left
    before = predictor.predict(turn, return_frames=False, shared_noise=True).latents
    intake.on_camera_info(camera_info(64, 64, 120.0))
    predictor.set_camera_fov(intake.fov_for(frame.shape))
    assert predictor.fov_degrees == pytest.approx(120.0)
    after = predictor.predict(turn, return_frames=False, shared_noise=True).latents
    last = predictor.encode(frame)[None]
    expected = (yaw_warp_latent(last, yaw_warp_matrix(torch.tensor([-0.3]), 16, torch.tensor([120.0])))
                - yaw_warp_latent(last, yaw_warp_matrix(torch.tensor([-0.3]), 16, ModelConfig.fov_degrees)))
    assert expected.abs().max() > 0.5  # the two cameras put the column in different places
    torch.testing.assert_close(after - before, expected, rtol=0, atol=1e-5)
    column = {name: int(torch.argmax(warped.mean((0, 1, 2)))) for name, warped in
              (("73.74", yaw_warp_latent(last, yaw_warp_matrix(torch.tensor([-0.3]), 16, 73.74))),
               ("120", yaw_warp_latent(last, yaw_warp_matrix(torch.tensor([-0.3]), 16, torch.tensor([120.0])))))}
    assert column["120"] > column["73.74"]  # a wider camera moves it by fewer columns: it stays nearer column 9
    predictor.set_camera_fov(None)  # back to the model's camera: the prediction it gave before
    torch.testing.assert_close(predictor.predict(turn, return_frames=False, shared_noise=True).latents, before,
                               rtol=0, atol=0)
    with pytest.raises(RequestError, match="finite degrees"):
        predictor.set_camera_fov(float("nan"))

"""nwm_node's camera-model intake: the field of view each prediction warps by, from `sensor_msgs/CameraInfo`.

The world model moves content across the picture by the action's turn, by the camera's columns
(`nwm_core/ops/warp.py`), so it needs the horizontal field of view across what the representation encodes: the
central square of each frame. A pinhole of focal fx pixels sees 2 atan((side / 2) / fx) across a centred square
of side min(width, height).

The CameraInfo topic follows image_transport's layout: the `camera_info` sibling of the image topic (an `image`
remapped to `/front/image_raw` reads `/front/camera_info`), unless `camera_info_topic` names one. Each message
is checked (K finite with a positive focal, a positive size, no binning or region of interest: the node encodes
the full image it is sent); a malformed one is refused and counted by reason, never raised. A valid one whose
size differs from the camera frames' is refused too (`fov_for`), once per message: K describes another image.
Until a valid one arrives the `camera_fov_degrees` parameter (across the full width) stands in, and with it at
0 the model's own configured camera does, exactly as before the camera model; diagnostics WARN meanwhile.
"""

from __future__ import annotations

import math
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import ParameterDescriptor
from sensor_msgs.msg import CameraInfo

from nwm_core.data.camera import camera_info_topic_of, fov_from_focal, square_crop_fov
from nwm_core.errors import NwmError
from nwm_ros.parameters import float_range

PARAMETERS = {
    "camera_info_topic": ("", ParameterDescriptor(description="sensor_msgs/CameraInfo topic whose K sets the field of "
                                                              "view predictions warp by; empty = the camera_info "
                                                              "sibling of the image topic (image_transport's layout, "
                                                              "it follows a remapped image); read at activate")),
    "camera_fov_degrees": (0.0, float_range("horizontal field of view (degrees, across the full image width) used "
                                            "until a valid CameraInfo arrives; 0 = the model's own configured camera",
                                            0.0, 179.0)),
}


class CameraInfoRejected(NwmError):
    """A malformed or mismatched CameraInfo; `reason` is the short key it is counted under."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


def camera_info_topic(configured: str, image_topic: str) -> str:
    """`configured`, or the `camera_info` beside the resolved `image_topic` (`/front/image_raw` ->
    `/front/camera_info`)."""
    return configured or camera_info_topic_of(image_topic)


@dataclass(frozen=True)
class CameraModel:
    """A checked CameraInfo: the size it describes, its focal length and field of view across the full width."""

    width: int
    height: int
    focal_px: float
    fov_degrees: float  # across the full width
    arrived: float  # monotonic seconds

    def square_fov_degrees(self) -> float:
        """Across the central square of a frame, what a latent sees."""
        return fov_from_focal(self.focal_px, min(self.width, self.height))


def camera_model(message: CameraInfo, arrived: float = 0.0) -> CameraModel:
    """The checked pinhole of a CameraInfo; a malformed one raises CameraInfoRejected."""
    width, height = int(message.width), int(message.height)
    if width <= 0 or height <= 0:
        raise CameraInfoRejected("size", f"camera info has size {width}x{height}: width and height must be positive")
    k = [float(v) for v in message.k]
    if len(k) != 9 or not all(math.isfinite(v) for v in k):
        raise CameraInfoRejected("k_not_finite", f"camera info K must be 9 finite numbers, got {k}")
    fx = k[0]
    if not fx > 0 or not k[4] > 0:
        raise CameraInfoRejected("focal", f"camera info focal lengths fx={fx}, fy={k[4]} must be positive")
    roi = message.roi
    if message.binning_x > 1 or message.binning_y > 1 or roi.width or roi.height or roi.x_offset or roi.y_offset:
        raise CameraInfoRejected("binning_roi", f"camera info has binning {message.binning_x}x{message.binning_y} or "
                                                f"a region of interest {roi.width}x{roi.height}; the node encodes "
                                                "the full image, send its own CameraInfo")
    return CameraModel(width, height, fx, fov_from_focal(fx, width), arrived)


class CameraIntake:
    """The latest valid CameraInfo, its rejections, and the field of view of each frame's predictions.

    `param(name)`: the node's parameter values; `clock()`: monotonic seconds. `on_camera_info` runs in the node's
    input callback group, beside the camera frames `fov_for` is asked about.
    """

    def __init__(self, param: Callable[[str], object], clock: Callable[[], float], logger):
        self.param, self.clock, self.logger = param, clock, logger
        self.latest: CameraModel | None = None
        self.received = 0
        self.rejections: Counter[str] = Counter()
        self.last_rejection = ""
        self.source = "model"  # what the newest frame's field of view came from: camera_info, parameter or model
        self._mismatched: CameraModel | None = None  # a valid CameraInfo already refused for the frames' size
        self._lock = threading.Lock()  # counters are read by diagnostics and written by inputs

    def _reject(self, error: CameraInfoRejected) -> None:
        with self._lock:
            self.rejections[error.reason] += 1
            self.last_rejection = f"{error.reason}: {error}"
        self.logger.warning(f"rejected camera info: {error}", throttle_duration_sec=1.0)

    def on_camera_info(self, message: CameraInfo) -> None:
        self.received += 1
        try:
            self.latest = camera_model(message, self.clock())
        except CameraInfoRejected as error:
            self._reject(error)

    def fov_for(self, image_shape: tuple[int, ...]) -> float | None:
        """The field of view (degrees) across the central square of frames of `image_shape` (H, W, ...), for
        `Predictor.set_camera_fov`: the latest valid CameraInfo's when it describes that size, else the
        `camera_fov_degrees` parameter's, else None (the model's configured camera)."""
        height, width = int(image_shape[0]), int(image_shape[1])
        camera = self.latest
        if camera is not None and (camera.width, camera.height) != (width, height):
            if camera is not self._mismatched:  # count each message once, however many frames it meets
                self._mismatched = camera
                self._reject(CameraInfoRejected("size_mismatch", f"camera info is for {camera.width}x{camera.height} "
                                                                 f"images, the camera frames are {width}x{height}"))
            camera = None
        if camera is not None:
            self.source = "camera_info"
            return camera.square_fov_degrees()
        fallback = float(self.param("camera_fov_degrees"))
        if fallback > 0:
            self.source = "parameter"
            return square_crop_fov(fallback, width, height)
        self.source = "model"
        return None

    def usable(self) -> bool:
        """A valid CameraInfo arrived and was not refused for the frames' size."""
        return self.latest is not None and self.latest is not self._mismatched

    def health(self) -> tuple[int, str] | None:
        """A WARN for /diagnostics while no usable CameraInfo has arrived, else None."""
        if self.usable():
            return None
        with self._lock:
            rejected = f"; last rejected: {self.last_rejection}" if self.rejections else ""
        fallback = float(self.param("camera_fov_degrees"))
        using = (f"camera_fov_degrees={fallback:g} across the image width" if fallback > 0
                 else "the model's own configured camera (camera_fov_degrees=0)")
        return DiagnosticStatus.WARN, f"no valid camera info yet: predictions warp by {using}{rejected}"

    def values(self, now: float, fov_degrees: float) -> dict[str, object]:
        """Diagnostics key-values; `fov_degrees`: the field of view the predictor serves (`Predictor.fov_degrees`)."""
        camera = self.latest
        with self._lock:
            return {"camera_fov_source": self.source, "camera_fov_degrees": f"{fov_degrees:.2f}",
                    "camera_infos_received": self.received, "camera_infos_rejected": sum(self.rejections.values()),
                    "camera_info_rejections": ", ".join(f"{k}={v}" for k, v in sorted(self.rejections.items())),
                    "last_camera_info_rejection": self.last_rejection,
                    "camera_info_age_s": "nan" if camera is None else f"{now - camera.arrived:.2f}"}

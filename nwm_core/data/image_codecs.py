"""Camera bytes -> RGB uint8 frames (JPEG/PNG, raw sensor_msgs/Image layouts) and back to JPEG.

Strict about damaged input: OpenCV silently decodes a truncated JPEG into a partly grey
image, and a training set or a history full of those is worse than an error, so a missing
end-of-image marker is an error here. Raw images are checked against their own header.
"""

from __future__ import annotations

import cv2
import numpy as np

from nwm_core.errors import DataError

_CHANNELS = {"rgb8": 3, "bgr8": 3, "mono8": 1, "bgra8": 4, "rgba8": 4}
_TO_RGB = {"bgr8": cv2.COLOR_BGR2RGB, "mono8": cv2.COLOR_GRAY2RGB, "bgra8": cv2.COLOR_BGRA2RGB,
           "rgba8": cv2.COLOR_RGBA2RGB}
_START_OF_IMAGE = b"\xff\xd8"
_END_OF_IMAGE = b"\xff\xd9"


def decode_jpeg(data: bytes, where: str) -> np.ndarray:
    """RGB uint8 (H, W, 3) from JPEG (or PNG) bytes; `where` names the file and step for errors."""
    data = bytes(data)
    if data.startswith(_START_OF_IMAGE) and not data.rstrip(b"\x00").endswith(_END_OF_IMAGE):
        raise DataError(f"{where}: truncated JPEG ({len(data)} bytes, no end-of-image marker)")
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise DataError(f"{where}: not a decodable image ({len(data)} bytes)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def encode_jpeg(frame: np.ndarray, quality: int = 95) -> bytes:
    """JPEG bytes of an RGB uint8 (H, W, 3) frame."""
    ok, buffer = cv2.imencode(".jpg", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise DataError(f"could not JPEG-encode a frame of shape {frame.shape}")
    return buffer.tobytes()


def raw_image_to_rgb(message, where: str) -> np.ndarray:
    """RGB uint8 (H, W, 3) from a sensor_msgs/Image (rclpy or rosbags) in rgb8, bgr8, mono8, bgra8 or rgba8."""
    channels = _CHANNELS.get(message.encoding)
    if channels is None:
        raise DataError(f"{where}: unsupported image encoding '{message.encoding}' (use one of {', '.join(_CHANNELS)})")
    row_bytes = message.width * channels
    data = np.asarray(message.data, dtype=np.uint8)
    if message.step < row_bytes or len(data) < message.step * message.height:
        raise DataError(f"{where}: image data ({len(data)} bytes, step {message.step}) too short for "
                        f"{message.width}x{message.height} {message.encoding}")
    pixels = data[: message.step * message.height].reshape(message.height, message.step)[:, :row_bytes]
    pixels = pixels.reshape(message.height, message.width, channels)
    return pixels.copy() if message.encoding == "rgb8" else cv2.cvtColor(pixels, _TO_RGB[message.encoding])

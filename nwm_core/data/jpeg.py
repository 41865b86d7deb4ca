"""JPEG bytes <-> RGB uint8 frames, strict about damaged files.

OpenCV silently decodes a truncated JPEG into a partly grey image; a training set full of
those is worse than an error, so a missing end-of-image marker is an error here.
"""

from __future__ import annotations

import cv2
import numpy as np

from nwm_core.errors import DataError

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

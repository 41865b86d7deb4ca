"""Fixtures of the data tests."""

import numpy as np
import pytest

from nwm_core.data.image_codecs import decode_jpeg, encode_jpeg


@pytest.fixture
def jpeg_round_trip():
    """What frames look like after the writers' JPEG encoding: the exact value a reader must return."""
    return lambda frames: np.stack([decode_jpeg(encode_jpeg(frame), "reference") for frame in frames])

"""Untrusted bytes: no code path unpickles user files (but the numpy-only GNM reader), and
fuzzed images, bags and traj_data.pkl files only ever produce a clear DataError."""

from __future__ import annotations

import ast
import pickle
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from nwm_core.data.gnm import POSES_FILE, read_gnm_poses
from nwm_core.data.image_codecs import encode_jpeg
from nwm_core.data.rosbag import read_bag_trajectory
from nwm_core.errors import DataError

ROOT = Path(__file__).resolve().parents[2]
FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

# Calls that can run code from a file: pickle and everything built on it.
UNSAFE_CALLS = {("pickle", "load"), ("pickle", "loads"), ("pickle", "Unpickler"), ("torch", "load"),
                ("joblib", "load"), ("dill", "load"), ("cloudpickle", "load")}


def unsafe_calls(path: Path) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
            if (node.value.id, node.attr) in UNSAFE_CALLS:
                found.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.value.id}.{node.attr}")
        if isinstance(node, ast.keyword) and node.arg == "allow_pickle" and not (
                isinstance(node.value, ast.Constant) and node.value.value is False):
            found.append(f"{path.relative_to(ROOT)}:{node.value.lineno} allow_pickle")
    return found


def test_only_the_numpy_only_gnm_reader_touches_pickle():
    sources = [p for package in ("nwm_core", "nwm_ros") for p in (ROOT / package).rglob("*.py")]
    found = [hit for path in sources for hit in unsafe_calls(path)]
    outside_reader = [hit for hit in found if not hit.startswith("nwm_core/data/gnm.py:")]
    assert not outside_reader, f"pickle-based loading outside the numpy-only GNM reader: {outside_reader}"
    assert found, "the scan should see the GNM reader's restricted unpickler (is it still there?)"


@FUZZ
@given(data=st.binary(max_size=4096))
def test_fuzzed_compressed_images_decode_or_fail_clearly(data):
    from sensor_msgs.msg import CompressedImage

    from nwm_ros.conversions import compressed_to_rgb

    try:
        rgb = compressed_to_rgb(CompressedImage(format="jpeg", data=data), max_bytes=1 << 20)
    except DataError:
        return
    assert rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3


VALID_JPEG = encode_jpeg(np.random.default_rng(0).integers(0, 256, (24, 32, 3), dtype=np.uint8))


@FUZZ
@given(cut=st.integers(0, len(VALID_JPEG)),
       flips=st.lists(st.tuples(st.integers(0, len(VALID_JPEG) - 1), st.integers(1, 255)), max_size=8))
def test_damaged_jpegs_decode_or_fail_clearly(cut, flips):
    from sensor_msgs.msg import CompressedImage

    from nwm_ros.conversions import compressed_to_rgb

    data = bytearray(VALID_JPEG)
    for index, value in flips:
        data[index] ^= value
    try:
        compressed_to_rgb(CompressedImage(format="jpeg", data=bytes(data[:cut])), max_bytes=1 << 20)
    except DataError:
        pass


@FUZZ
@given(height=st.integers(0, 64), width=st.integers(0, 64), step=st.integers(0, 256),
       encoding=st.sampled_from(["rgb8", "bgr8", "mono8", "bgra8", "rgba8", "16UC1", ""]), size=st.integers(0, 20000))
def test_fuzzed_raw_image_headers_decode_or_fail_clearly(height, width, step, encoding, size):
    from sensor_msgs.msg import Image

    from nwm_ros.conversions import image_to_rgb

    message = Image(height=height, width=width, step=step, encoding=encoding, data=bytes(size))
    try:
        rgb = image_to_rgb(message, max_bytes=1 << 20)
    except DataError:
        return
    assert rgb.shape == (height, width, 3)


@pytest.fixture(scope="module")
def valid_bag(tmp_path_factory):
    from nwm_core.data.rosbag import write_bag_trajectory
    from nwm_core.data.synth.generate import synthetic_trajectory

    folder = tmp_path_factory.mktemp("bag") / "valid"
    write_bag_trajectory(synthetic_trajectory(seed=3, steps=6), folder, storage="mcap")
    return folder


@FUZZ
@given(cut=st.floats(0.0, 1.0), flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(1, 255)), max_size=6))
@example(cut=1.0, flips=[(0.0002, 1)])  # found by this test: a record length that made rosbags raise MemoryError
def test_damaged_bags_read_or_fail_clearly(valid_bag, tmp_path_factory, cut, flips):
    (mcap,) = valid_bag.glob("*.mcap")
    data = bytearray(mcap.read_bytes())
    for where, value in flips:
        data[int(where * (len(data) - 1))] ^= value
    folder = tmp_path_factory.mktemp("damaged") / "valid"
    folder.mkdir()
    (folder / "metadata.yaml").write_bytes((valid_bag / "metadata.yaml").read_bytes())
    (folder / mcap.name).write_bytes(bytes(data[: int(cut * len(data))]))
    try:
        read_bag_trajectory(folder)
    except DataError:
        pass


@FUZZ
@given(data=st.binary(max_size=2048))
def test_fuzzed_ros1_bags_fail_clearly(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("ros1") / "fuzz.bag"
    path.write_bytes(b"#ROSBAG V2.0\n" + data)
    with pytest.raises(DataError):
        read_bag_trajectory(path)


VALID_PICKLE = pickle.dumps({"position": np.zeros((5, 2)), "yaw": np.zeros(5)})


@FUZZ
@given(cut=st.integers(0, len(VALID_PICKLE)),
       flips=st.lists(st.tuples(st.integers(0, len(VALID_PICKLE) - 1), st.integers(1, 255)), max_size=6))
def test_damaged_traj_data_pickles_read_or_fail_clearly(tmp_path_factory, cut, flips):
    data = bytearray(VALID_PICKLE)
    for index, value in flips:
        data[index] ^= value
    path = tmp_path_factory.mktemp("pkl") / POSES_FILE
    path.write_bytes(bytes(data[:cut]))
    try:
        poses = read_gnm_poses(path)
    except DataError:
        return
    assert poses.ndim == 2 and poses.shape[1] == 3


@FUZZ
@given(data=st.binary(max_size=512))
def test_random_bytes_as_traj_data_fail_clearly(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("pkl") / POSES_FILE
    path.write_bytes(pickle.PROTO + bytes([4]) + data)
    with pytest.raises(DataError):
        read_gnm_poses(path)



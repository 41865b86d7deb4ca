import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from nwm_core.data.image_codecs import raw_image_to_rgb
from nwm_core.data.rosbag import odometry_message, read_bag_trajectory, stamped_header, write_bag_trajectory
from nwm_core.data.synth.generate import synthetic_trajectory
from nwm_core.data.synth.render import Camera
from nwm_core.data.trajectory import Trajectory
from nwm_core.errors import DataError

JAZZY = get_typestore(Stores.ROS2_JAZZY)


@pytest.fixture(scope="module")
def run():
    base = synthetic_trajectory(seed=7, steps=10, camera=Camera(width=64, height=48))
    return Trajectory(base.source, base.poses, base.timestamps + 1_700_000_000.0, base.frames)  # realistic epoch stamps


def _bag_path(tmp_path, storage):
    return tmp_path / ("run.bag" if storage == "ros1" else "run")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "ros1"])
def test_writer_round_trips_through_reader(tmp_path, run, storage, jpeg_round_trip):
    back = read_bag_trajectory(write_bag_trajectory(run, _bag_path(tmp_path, storage), storage=storage))
    np.testing.assert_allclose(back.poses, run.poses, atol=1e-9)
    np.testing.assert_allclose(back.timestamps, run.timestamps, atol=1e-6)
    np.testing.assert_array_equal(back.frames, jpeg_round_trip(run.frames))


def test_faster_camera_is_resampled_to_latest_image_every_quarter_second(tmp_path, run, jpeg_round_trip):
    fast = Trajectory("fast", run.poses, run.timestamps[0] + np.arange(10) * 0.1, run.frames)  # 10 Hz
    back = read_bag_trajectory(write_bag_trajectory(fast, tmp_path / "fast", odometry_per_step=1))
    latest = [0, 2, 5, 7]  # latest 10 Hz message at t = 0, 0.25, 0.5, 0.75 s
    np.testing.assert_allclose(back.timestamps - back.timestamps[0], [0, 0.25, 0.5, 0.75],
                               atol=1e-6)  # float64 at epoch 1.7e9 s
    np.testing.assert_array_equal(back.frames, jpeg_round_trip(run.frames[latest]))
    np.testing.assert_allclose(back.poses, run.poses[latest], atol=1e-9)


def test_topics_can_be_overridden(tmp_path, run):
    path = write_bag_trajectory(run, tmp_path / "scand", image_topic="/camera/rgb/image_raw/compressed",
                                odometry_topic="/jackal_velocity_controller/odom")
    assert len(read_bag_trajectory(path)) == len(run)  # SCAND names are found by default
    custom = write_bag_trajectory(run, tmp_path / "custom", image_topic="/front/jpeg", odometry_topic="/wheel/odom")
    with pytest.raises(DataError, match=r"custom: no image topic /image_raw/compressed or .* "
                                        r"the bag has /front/jpeg, /wheel/odom"):
        read_bag_trajectory(custom)
    assert len(read_bag_trajectory(custom, image_topic="/front/jpeg", odometry_topic="/wheel/odom")) == len(run)


def _raw_image(encoding: str, pixels: np.ndarray, padding: int = 0):
    height, width = pixels.shape[:2]
    rows = pixels.reshape(height, -1)
    rows = np.concatenate([rows, np.zeros((height, padding), np.uint8)], axis=1)
    header = JAZZY.types["std_msgs/msg/Header"](stamp=JAZZY.types["builtin_interfaces/msg/Time"](sec=1, nanosec=0),
                                                frame_id="camera")
    return JAZZY.types["sensor_msgs/msg/Image"](header=header, height=height, width=width, encoding=encoding,
                                                is_bigendian=0, step=rows.shape[1], data=rows.ravel())


@pytest.mark.parametrize(
    "encoding, convert",
    [
        ("rgb8", lambda rgb: rgb),
        ("bgr8", lambda rgb: rgb[..., ::-1]),
        ("bgra8", lambda rgb: np.concatenate([rgb[..., ::-1], np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=-1)),
    ],
)
def test_raw_image_encodings_become_rgb(encoding, convert):
    rgb = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    np.testing.assert_array_equal(raw_image_to_rgb(_raw_image(encoding, np.ascontiguousarray(convert(rgb)), padding=3),
                                                   "x"), rgb)


def test_mono8_becomes_grey_rgb_and_unknown_encoding_is_named():
    grey = np.arange(35, dtype=np.uint8).reshape(5, 7)
    np.testing.assert_array_equal(raw_image_to_rgb(_raw_image("mono8", grey), "x"),
                                  np.repeat(grey[..., None], 3, axis=-1))
    with pytest.raises(DataError, match="cam.bag: unsupported image encoding '16UC1'"):
        raw_image_to_rgb(_raw_image("16UC1", grey), "cam.bag")


def _write_mcap(path, messages):
    """A rosbag2 (mcap) of (topic, msgtype, stamp_ns, message) in the given order."""
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {}
        for topic, msgtype, stamp_ns, message in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=JAZZY)
            writer.write(connections[topic], stamp_ns, JAZZY.serialize_cdr(message, msgtype))
    return path


def _image_and_odometry(run, image_stamps_ns, encode_image):
    odometry = [("/odom", "nav_msgs/msg/Odometry", int(t), odometry_message(JAZZY, pose, int(t)))
                for pose, t in zip(run.poses, run.timestamps * 1e9)]
    images = []
    for step, stamp in enumerate(image_stamps_ns):
        message = encode_image(run.frames[step])
        message.header = stamped_header(JAZZY, int(stamp), "camera")
        images.append(("/image_raw", "sensor_msgs/msg/Image", int(run.timestamps[step] * 1e9), message))
    return odometry + images


def test_raw_images_are_read_from_a_bag(tmp_path, run):
    def bgr(frame):
        return _raw_image("bgr8", np.ascontiguousarray(frame[..., ::-1]))

    path = _write_mcap(tmp_path / "raw", _image_and_odometry(run, run.timestamps * 1e9, bgr))
    back = read_bag_trajectory(path)
    np.testing.assert_array_equal(back.frames, run.frames)  # raw images are lossless
    np.testing.assert_allclose(back.poses, run.poses, atol=1e-9)


def test_non_monotonic_stamps_name_topic_and_message(tmp_path, run):
    stamps = run.timestamps * 1e9
    stamps[4] = stamps[2]  # camera clock jumps back at message 4
    def rgb(frame):
        return _raw_image("rgb8", frame)

    path = _write_mcap(tmp_path / "backwards", _image_and_odometry(run, stamps, rgb))
    with pytest.raises(DataError, match=r"backwards: /image_raw stamps not increasing at message 4"):
        read_bag_trajectory(path)


def test_bag_without_odometry_and_missing_bag_are_clear(tmp_path, run):
    path = tmp_path / "images_only"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        writer.add_connection("/image_raw/compressed", "sensor_msgs/msg/CompressedImage", typestore=JAZZY)
    with pytest.raises(DataError, match=r"images_only: no odometry topic /odom or /jackal_velocity_controller/odom"):
        read_bag_trajectory(path)
    wrong = tmp_path / "wrong_type"
    with Writer(wrong, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        writer.add_connection("/image_raw/compressed", "std_msgs/msg/String", typestore=JAZZY)
        writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=JAZZY)
    with pytest.raises(DataError, match=r"wrong_type: topic /image_raw/compressed has type std_msgs/msg/String, "
                                        r"expected sensor_msgs/msg/CompressedImage or sensor_msgs/msg/Image"):
        read_bag_trajectory(wrong)
    with pytest.raises(DataError, match=r"nothing_here: bag not found"):
        read_bag_trajectory(tmp_path / "nothing_here")


def test_existing_bag_is_not_overwritten_and_garbage_is_not_a_bag(tmp_path, run):
    path = write_bag_trajectory(run, tmp_path / "once")
    with pytest.raises(DataError, match=r"once: exists already; bags are never overwritten"):
        write_bag_trajectory(run, path)
    garbage = tmp_path / "garbage.bag"
    garbage.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 4)
    with pytest.raises(DataError, match=r"garbage.bag: not a readable bag"):
        read_bag_trajectory(garbage)


def test_a_camera_info_beside_the_image_gives_the_camera_and_is_written_back(tmp_path, run):
    from dataclasses import replace

    from nwm_core.data.rosbag import camera_info_message

    seen = replace(run, fov_degrees=75.0)
    path = write_bag_trajectory(seen, tmp_path / "seen", image_topic="/front/image_raw/compressed")
    assert read_bag_trajectory(path, image_topic="/front/image_raw/compressed").fov_degrees == pytest.approx(75.0)
    assert read_bag_trajectory(write_bag_trajectory(run, tmp_path / "blind")).fov_degrees is None  # none written
    with pytest.raises(DataError, match="no camera info topic /elsewhere"):
        read_bag_trajectory(path, image_topic="/front/image_raw/compressed", camera_info_topic="/elsewhere")

    def jpeg(frame):
        from nwm_core.data.image_codecs import encode_jpeg
        return JAZZY.types["sensor_msgs/msg/CompressedImage"](header=stamped_header(JAZZY, 0, "camera"), format="jpeg",
                                                               data=np.frombuffer(encode_jpeg(frame), np.uint8))

    def with_info(name, width, height, edit=None):
        info = camera_info_message(JAZZY, width, height, 80.0, int(run.timestamps[0] * 1e9), "camera")
        if edit:
            edit(info)
        messages = _image_and_odometry(run, run.timestamps * 1e9, jpeg)
        messages = [(("/image_raw/compressed", "sensor_msgs/msg/CompressedImage", *rest) if topic == "/image_raw"
                     else (topic, kind, *rest)) for topic, kind, *rest in messages]
        return _write_mcap(tmp_path / name, messages + [("/camera_info", "sensor_msgs/msg/CameraInfo",
                                                         int(run.timestamps[0] * 1e9), info)])

    assert read_bag_trajectory(with_info("ok", 64, 48)).fov_degrees == pytest.approx(80.0)
    with pytest.raises(DataError, match="describes 640x480 images.*K belongs to another image"):
        read_bag_trajectory(with_info("other_size", 640, 480))
    with pytest.raises(DataError, match="K must be 9 finite numbers"):
        read_bag_trajectory(with_info("nan", 64, 48, lambda info: info.k.__setitem__(0, np.nan)))

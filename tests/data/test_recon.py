import h5py
import numpy as np
import pytest


from nwm_core.data.recon import read_recon_trajectory, write_recon_trajectory
from nwm_core.data.synth.generate import synthetic_trajectory
from nwm_core.data.synth.render import Camera
from nwm_core.errors import DataError


@pytest.fixture(scope="module")
def run():
    return synthetic_trajectory(seed=5, steps=12, camera=Camera(width=64, height=48))


def test_writer_round_trips_through_reader(tmp_path, run, jpeg_round_trip):
    back = read_recon_trajectory(write_recon_trajectory(run, tmp_path / "run.h5"))
    np.testing.assert_allclose(back.poses, run.poses)
    np.testing.assert_array_equal(back.timestamps, run.timestamps)
    np.testing.assert_array_equal(back.frames, jpeg_round_trip(run.frames))


def test_reads_the_recon_layout_with_3d_positions(tmp_path, run):
    path = write_recon_trajectory(run, tmp_path / "run.h5")
    with h5py.File(path, "r") as file:
        assert file["jackal/position"].shape == (12, 3)
        assert file["images/rgb_left"][0][:2].tobytes() == b"\xff\xd8"  # JPEG bytes per step


def test_missing_dataset_is_named(tmp_path, run):
    path = write_recon_trajectory(run, tmp_path / "run.h5")
    with h5py.File(path, "a") as file:
        del file["jackal/yaw"]
    with pytest.raises(DataError, match=r"run.h5: missing dataset\(s\) jackal/yaw"):
        read_recon_trajectory(path)


def test_truncated_jpeg_names_step(tmp_path, run):
    path = write_recon_trajectory(run, tmp_path / "run.h5")
    with h5py.File(path, "a") as file:
        file["images/rgb_left"][4] = file["images/rgb_left"][4][:100]
    with pytest.raises(DataError, match=r"images/rgb_left \(step 4\): truncated JPEG"):
        read_recon_trajectory(path)


def test_not_hdf5_is_clear(tmp_path):
    path = tmp_path / "run.h5"
    path.write_text("hello")
    with pytest.raises(DataError, match="run.h5: not an HDF5 file"):
        read_recon_trajectory(path)

import os
import pickle

import numpy as np
import pytest


from nwm_core.data.gnm import load_numpy_pickle, read_gnm_dataset, read_gnm_trajectory, write_gnm_trajectory
from nwm_core.data.image_codecs import encode_jpeg
from nwm_core.data.trajectory import Trajectory, steady_timestamps
from nwm_core.errors import DataError

GO_STANFORD_FRAMES = {"no1vc_10_0": 8, "no1vc_7_0": 60, "no1vc_9_1": 70, "no1vc_10_1": 124}


def test_reads_real_go_stanford_object_arrays(shared_data):
    runs = read_gnm_dataset(shared_data / "go_stanford")
    assert {run.name: len(run) for run in runs} == GO_STANFORD_FRAMES
    for run in runs:
        assert run.poses.dtype == np.float64 and run.frames.shape[1:] == (120, 160, 3)
        step = np.linalg.norm(np.diff(run.poses[:, :2], axis=0), axis=1).mean()
        assert 0.05 < step < 0.2  # README: about 0.10-0.16 m per 0.25 s step
    first = read_gnm_trajectory(shared_data / "go_stanford" / "no1vc_10_0")
    np.testing.assert_allclose(first.poses[0], [-21.678343856614323, 19.158057841016767, 2.30168204], atol=1e-8)


def test_reads_real_scand_odometry_without_frames(shared_data):
    runs = read_gnm_dataset(shared_data / "scand_odom", frames=False)
    assert len(runs) == 120
    assert all(run.frames is None for run in runs)
    assert min(map(len, runs)) == 1 and max(map(len, runs)) > 1000
    long_runs = [run for run in runs if len(run) > 20]
    steps = np.concatenate([np.linalg.norm(np.diff(r.poses[:, :2], axis=0), axis=1) for r in long_runs])
    assert 0.2 < steps.mean() < 0.5  # README: about 0.34 m per step


class _RunsShell:
    def __reduce__(self):
        return (os.system, ("touch pwned_by_pickle",))


def test_pickle_that_would_run_code_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "traj_data.pkl"
    path.write_bytes(pickle.dumps({"position": _RunsShell(), "yaw": np.zeros(3)}))
    with pytest.raises(DataError, match=r"traj_data.pkl: not a numpy-only pickle: refusing to load posix.system"):
        load_numpy_pickle(path)
    assert not (tmp_path / "pwned_by_pickle").exists()


def test_pickle_with_other_classes_is_refused(tmp_path):
    path = tmp_path / "traj_data.pkl"
    path.write_bytes(pickle.dumps({"position": np.zeros((2, 2)), "yaw": np.zeros(2),
                                   "when": __import__("datetime").date(2026, 1, 1)}))
    with pytest.raises(DataError, match="refusing to load datetime.date"):
        load_numpy_pickle(path)


def _small_run(steps: int = 5) -> Trajectory:
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 256, (steps, 24, 32, 3), dtype=np.uint8)
    frames = np.repeat(np.repeat(frames[:, ::4, ::4], 4, 1), 4, 2)  # blocky: survives JPEG well
    poses = np.column_stack([np.arange(steps) * 0.1, np.zeros(steps), np.linspace(0, 1, steps)])
    return Trajectory("small", poses, steady_timestamps(steps), frames)


def test_writer_round_trips_through_reader(tmp_path, jpeg_round_trip):
    run = _small_run()
    back = read_gnm_trajectory(write_gnm_trajectory(run, tmp_path / "small"))
    np.testing.assert_array_equal(back.poses, run.poses)
    np.testing.assert_array_equal(back.timestamps, run.timestamps)
    np.testing.assert_array_equal(back.frames, jpeg_round_trip(run.frames))


def test_missing_frame_names_file_and_step(tmp_path):
    folder = write_gnm_trajectory(_small_run(), tmp_path / "run")
    (folder / "3.jpg").unlink()
    with pytest.raises(DataError, match=r"run/3.jpg: frame of step 3 is missing"):
        read_gnm_trajectory(folder)


def test_truncated_jpeg_names_file_and_step(tmp_path):
    folder = write_gnm_trajectory(_small_run(), tmp_path / "run")
    data = (folder / "2.jpg").read_bytes()
    (folder / "2.jpg").write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match=r"run/2.jpg \(step 2\): truncated JPEG"):
        read_gnm_trajectory(folder)


def test_nan_pose_in_pickle_names_step(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    for step in range(3):
        (folder / f"{step}.jpg").write_bytes(encode_jpeg(np.zeros((8, 8, 3), np.uint8)))
    position = np.array([[0, 0], [np.nan, 1], [2, 2]], dtype=float)
    (folder / "traj_data.pkl").write_bytes(pickle.dumps({"position": position, "yaw": np.zeros(3)}))
    with pytest.raises(DataError, match=r"run: pose at step 1 is not finite"):
        read_gnm_trajectory(folder)


def test_missing_pickle_and_empty_dataset_are_clear(tmp_path):
    with pytest.raises(DataError, match=r"nowhere/traj_data.pkl: file not found"):
        read_gnm_trajectory(tmp_path / "nowhere")
    with pytest.raises(DataError, match=r"no '<trajectory>/traj_data.pkl' found"):
        read_gnm_dataset(tmp_path)


GO2_FRAMES = {"go2_20250717_174636": 122, "go2_20250717_175049": 103, "go2_20250717_175151": 93,
              "go2_20250717_175257": 95, "go2_20250717_175423": 89, "go2_20250717_175701": 68,
              "go2_20250717_175819": 86, "go2_20250717_175934": 68, "go2_20250717_180032": 97,
              "go2_20250717_180130": 80, "go2_20250717_180335": 86, "go2_20250717_180502": 94,
              "go2_20250717_180609": 104}


def _ten_hz_folder(tmp_path, frames: int = 26):
    """A GNM folder as a 10 Hz recorder writes it: frame i is flat grey 9 i, so it is recognisable after JPEG."""
    poses = np.column_stack([np.arange(frames) * 0.03, np.zeros(frames), np.arange(frames) * 0.01])
    images = np.broadcast_to((np.arange(frames) * 9).astype(np.uint8)[:, None, None, None], (frames, 16, 16, 3))
    run = Trajectory("ten_hz", poses, steady_timestamps(frames), np.ascontiguousarray(images))
    return write_gnm_trajectory(run, tmp_path / "ten_hz"), poses


def test_a_10hz_folder_is_resampled_to_the_latest_frame_and_pose_at_each_tick(tmp_path):
    folder, poses = _ten_hz_folder(tmp_path)
    run = read_gnm_trajectory(folder, rate_hz=10.0)
    kept = [0, 2, 5, 7, 10, 12, 15, 17, 20, 22, 25]  # the latest frame at or before 0, 0.25, 0.5, ... s
    assert len(run) == len(kept) == int(25 * 0.4) + 1
    np.testing.assert_allclose(run.timestamps, np.arange(len(kept)) * 0.25)
    np.testing.assert_array_equal(run.poses, poses[kept])
    np.testing.assert_allclose(run.frames.mean(axis=(1, 2, 3)), np.array(kept) * 9, atol=2)
    np.testing.assert_array_equal(read_gnm_trajectory(folder).poses, poses)  # at the default 4 Hz every frame


def test_only_the_kept_frames_are_decoded(tmp_path):
    folder, _ = _ten_hz_folder(tmp_path)
    (folder / "1.jpg").unlink()  # dropped by resampling, so never read
    assert len(read_gnm_trajectory(folder, rate_hz=10.0)) == 11
    (folder / "5.jpg").unlink()
    with pytest.raises(DataError, match=r"ten_hz/5.jpg: frame of step 2 is missing"):
        read_gnm_trajectory(folder, rate_hz=10.0)


@pytest.mark.parametrize("rate_hz", [0.0, -10.0, float("nan"), float("inf"), 2.0, "fast"])
def test_a_bad_frame_rate_is_a_data_error(tmp_path, rate_hz):
    folder, _ = _ten_hz_folder(tmp_path, frames=3)
    with pytest.raises(DataError, match="frame rate"):
        read_gnm_trajectory(folder, rate_hz=rate_hz)


def test_reads_real_go2_at_10hz_as_4hz(shared_data):
    runs = read_gnm_dataset(shared_data / "go2", rate_hz=10.0)
    assert {run.name: len(run) for run in runs} == {name: int((n - 1) * 0.4) + 1 for name, n in GO2_FRAMES.items()}
    assert all(run.frames.shape[1:] == (96, 96, 3) for run in runs)
    steps = np.concatenate([np.linalg.norm(np.diff(run.poses[:, :2], axis=0), axis=1) for run in runs])
    assert 0.06 < np.median(steps) < 0.11  # README: 0.03 m per 0.1 s frame, so ~0.075 m per 0.25 s step

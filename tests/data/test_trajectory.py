import math
import warnings

import numpy as np
import pytest

from nwm_core.data.trajectory import (
    Trajectory, compose_pose, keep_long_enough, latest_at_ticks, relative_pose, steady_timestamps,
)
from nwm_core.errors import DataError


@pytest.mark.parametrize(
    "origin, target, expected",
    [
        ((0, 0, 0), (1, 0, 0), (1, 0, 0)),  # straight ahead
        ((0, 0, math.pi / 2), (0, 2, math.pi / 2), (2, 0, 0)),  # facing +y, moved along +y: still "ahead"
        ((1, 1, math.pi / 2), (0, 1, math.pi / 2), (0, 1, 0)),  # moved to -x while facing +y: to the left
        ((0, 0, math.pi), (1, 0, -math.pi / 2), (-1, 0, math.pi / 2)),  # behind, and turned +90 deg
        ((2, 0, math.pi / 4), (3, 1, math.pi / 4), (math.sqrt(2), 0, 0)),  # diagonal ahead
        ((0, 0, 3.0), (0, 0, -3.0), (0, 0, 2 * math.pi - 6.0)),  # yaw difference wraps through pi
    ],
)
def test_relative_pose_matches_hand_computed_cases(origin, target, expected):
    np.testing.assert_allclose(relative_pose(origin, target), expected, atol=1e-12)


def test_compose_inverts_relative_pose_for_batches():
    rng = np.random.default_rng(0)
    origin, target = rng.uniform(-5, 5, (2, 50, 3))
    target[:, 2] = (target[:, 2] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(compose_pose(origin, relative_pose(origin, target)), target, atol=1e-9)


def test_latest_at_ticks_takes_the_latest_message_of_each_stream():
    images = np.array([0, 100, 200, 300, 400, 500, 600, 700]) * 1_000_000  # 10 Hz from 0 ms
    odometry = np.arange(30, 800, 50) * 1_000_000  # 20 Hz from 30 ms
    ticks, (image_index, odometry_index) = latest_at_ticks([images, odometry])
    np.testing.assert_array_equal(ticks, np.array([30, 280, 530]) * 1_000_000)
    np.testing.assert_array_equal(image_index, [0, 2, 5])
    np.testing.assert_array_equal(odometry_index, [0, 5, 10])


def test_nan_pose_names_source_and_step():
    poses = np.zeros((5, 3))
    poses[3, 1] = np.nan
    with pytest.raises(DataError, match=r"run_a: pose at step 3 is not finite"):
        Trajectory("data/run_a", poses, steady_timestamps(5))


def test_non_increasing_timestamps_name_the_step():
    with pytest.raises(DataError, match=r"run_b: timestamps not increasing at step 2"):
        Trajectory("run_b", np.zeros((4, 3)), np.array([0.0, 0.25, 0.25, 0.75]))


def test_frames_must_match_poses():
    with pytest.raises(DataError, match="3 frames for 4 poses"):
        Trajectory("run_c", np.zeros((4, 3)), steady_timestamps(4), np.zeros((3, 8, 8, 3), np.uint8))


def test_short_trajectories_are_skipped_with_one_counted_warning():
    runs = [Trajectory(f"r{n}", np.zeros((n, 3)), steady_timestamps(n)) for n in (1, 5, 10, 3)]
    with pytest.warns(UserWarning,
                      match=r"skipped 2 of 4 trajectories shorter than 5 steps \(test\): r1, r3") as caught:
        kept = keep_long_enough(runs, 5, "test")
    assert [t.name for t in kept] == ["r5", "r10"]
    assert len(caught) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        keep_long_enough(runs, 1, "nothing to skip")

"""Resampling planner paths (any spacing, stamps or a speed) to the model's 0.25 s steps."""

from __future__ import annotations

import numpy as np
import pytest

from nwm_core.data.trajectory import compose_pose, relative_pose
from nwm_core.errors import RequestError
from nwm_core.planning import compose_steps
from nwm_core.planning.paths import path_seconds, path_step_actions, resample_path


def straight(length_m: float, spacing_m: float, yaw: float = 0.0) -> np.ndarray:
    x = np.linspace(0.0, length_m, round(length_m / spacing_m) + 1)
    return np.stack([x * np.cos(yaw), x * np.sin(yaw), np.full_like(x, yaw)], axis=-1)


def test_a_stamped_path_is_sampled_at_its_stamps_and_an_unstamped_one_at_the_speed():
    poses = straight(2.0, 0.05)  # 41 poses, a costmap's spacing
    stamped = resample_path(poses, np.linspace(0.0, 2.0, len(poses)), speed=0.0)  # 1 m/s by the stamps
    assert stamped.shape == (8, 3)
    np.testing.assert_allclose(stamped[:, 0], np.arange(1, 9) * 0.25, atol=1e-12)
    np.testing.assert_allclose(resample_path(poses, np.zeros(len(poses)), speed=1.0), stamped, atol=1e-12)
    slow = resample_path(poses, np.zeros(len(poses)), speed=0.5)
    np.testing.assert_allclose(slow[:, 0], np.arange(1, 17) * 0.125, atol=1e-12)
    # stamps win over the speed when they are there: the same stamped path at "speed 0.5" still takes 2 s
    np.testing.assert_allclose(resample_path(poses, np.linspace(0.0, 2.0, len(poses)), speed=0.5), stamped)


def test_irregular_stamps_are_interpolated_in_time_not_by_pose_index():
    seconds = np.array([0.0, 0.1, 0.7, 0.8, 1.0])  # a robot at 2 m/s whose poses were logged irregularly
    poses = np.stack([2.0 * seconds, np.zeros(5), np.zeros(5)], axis=-1)
    resampled = resample_path(poses, seconds + 1234.5, speed=0.0)  # absolute stamps: only differences count
    np.testing.assert_allclose(resampled[:, 0], [0.5, 1.0, 1.5, 2.0], atol=1e-12)


def test_the_last_step_ends_at_the_path_end_and_yaw_is_interpolated_the_short_way_round():
    poses = np.array([[0.0, 0.0, 3.0], [2.1, 0.0, -3.0]])  # 2.1 s at 1 m/s, turning through pi
    resampled = resample_path(poses, np.zeros(2), speed=1.0)
    assert len(resampled) == 9  # eight full steps and a 0.1 s one
    np.testing.assert_allclose(resampled[-1], [2.1, 0.0, -3.0], atol=1e-12)
    assert np.all(np.abs(resampled[:, 2]) > 3.0 - 1e-9)  # through pi, never through 0


def test_a_turn_in_place_timed_by_speed_takes_the_heading_after_the_turn():
    poses = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, np.pi / 2], [0.0, 1.0, np.pi / 2]])
    resampled = resample_path(poses, np.zeros(3), speed=1.0)
    np.testing.assert_allclose(resampled[:, 1], [0.25, 0.5, 0.75, 1.0], atol=1e-12)
    np.testing.assert_allclose(resampled[:, 2], np.pi / 2, atol=1e-12)


def test_step_actions_drive_through_the_path_from_the_robot_in_either_frame_and_short_paths_wait():
    robot = np.array([1.0, 2.0, 0.7])
    in_robot_frame = resample_path(straight(1.0, 0.1, yaw=0.3), np.zeros(11), speed=1.0)  # 4 steps
    in_odometry_frame = compose_pose(robot, in_robot_frame)
    longer = resample_path(straight(2.0, 0.1), np.zeros(21), speed=1.0)  # 8 steps
    origins = np.stack([robot, np.zeros(3), np.zeros(3)])
    actions = path_step_actions(origins, [in_odometry_frame, in_robot_frame, longer])
    assert actions.shape == (3, 8, 3)
    np.testing.assert_allclose(actions[0], actions[1], atol=1e-12)  # the frame does not change the motion
    np.testing.assert_allclose(compose_steps(actions[0])[:4], in_robot_frame, atol=1e-12)
    np.testing.assert_allclose(actions[0, 4:], 0.0)  # then it waits at its end, for the longest path's horizon
    np.testing.assert_allclose(relative_pose(np.zeros(3), compose_steps(actions[2])), longer, atol=1e-12)


@pytest.mark.parametrize("poses, stamps, speed, message", [
    (np.zeros((1, 3)), np.zeros(1), 1.0, "at least 2"),
    (straight(1.0, 0.5), np.array([0.0, 0.5, 0.5]), 0.0, "pose 2 is stamped 0.500 s, not after pose 1"),
    (straight(1.0, 0.5), np.zeros(3), 0.0, "no stamps"),
    (np.zeros((3, 3)), np.zeros(3), 1.0, "length 0 m"),
    (np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]), np.zeros(2), 1.0, "pose 1 is not finite"),
    (straight(1.0, 0.5), np.zeros(3), -1.0, "speed must be"),
    (straight(1.0, 0.5), np.zeros(3), float("nan"), "speed must be"),
])
def test_bad_paths_are_refused_with_what_to_fix(poses, stamps, speed, message):
    with pytest.raises(RequestError, match=message):
        resample_path(poses, stamps, speed, what="path 3")


def test_a_path_over_max_steps_is_refused_before_it_is_sampled():
    far = np.array([[0.0, 0.0, 0.0], [1e12, 0.0, 0.0]])  # 1e12 steps: refused, never allocated
    with pytest.raises(RequestError, match=r"path 0 lasts .* over max_steps=16 \(4 s\)"):
        resample_path(far, np.zeros(2), speed=1.0, max_steps=16, what="path 0")
    assert len(resample_path(straight(4.0, 0.1), np.zeros(41), speed=1.0, max_steps=16)) == 16  # exactly at it


def test_path_seconds_reports_the_first_stamp_as_zero():
    np.testing.assert_allclose(path_seconds(straight(1.0, 0.5), np.array([5.0, 5.5, 6.0]), 0.0), [0.0, 0.5, 1.0])

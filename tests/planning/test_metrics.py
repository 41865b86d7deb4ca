"""ATE / RPE as NWM computes them, cross-checked against evo on random trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from nwm_core.data.trajectory import relative_pose
from nwm_core.planning import ate, compose_steps, rpe

evo_metrics = pytest.importorskip("evo.core.metrics")
from evo.core.trajectory import PoseTrajectory3D


def evo_trajectory(poses: np.ndarray, headings: bool) -> PoseTrajectory3D:
    """Planar poses (T, 3) as evo SE(3) poses, at z = 0.

    headings=False is what NWM feeds evo: one fixed orientation (its quaternion (0, 0, 0, 1)
    in wxyz) for every pose.
    """
    yaw = poses[:, 2] if headings else np.full(len(poses), np.pi)
    quat_wxyz = np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], -1)
    xyz = np.concatenate([poses[:, :2], np.zeros((len(poses), 1))], -1)
    return PoseTrajectory3D(positions_xyz=xyz, orientations_quat_wxyz=quat_wxyz,
                            timestamps=np.arange(len(poses), dtype=float))


def evo_ape(truth, predicted, headings) -> float:
    metric = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    metric.process_data((evo_trajectory(truth, headings), evo_trajectory(predicted, headings)))
    return metric.get_statistic(evo_metrics.StatisticsType.rmse)


def evo_rpe(truth, predicted) -> float:
    metric = evo_metrics.RPE(evo_metrics.PoseRelation.translation_part, delta=1, delta_unit=evo_metrics.Unit.frames)
    metric.process_data((evo_trajectory(truth, False), evo_trajectory(predicted, False)))
    return metric.get_statistic(evo_metrics.StatisticsType.rmse)


@pytest.fixture
def random_paths():
    """Truth and prediction (50, 8, 3): random 0.25 s steps composed in SE(2)."""
    rng = np.random.default_rng(0)
    steps = rng.normal([0.3, 0.0, 0.0], [0.2, 0.1, 0.4], size=(2, 50, 8, 3))
    return compose_steps(steps[0]), compose_steps(steps[1])


def test_ate_matches_evo_ape_without_alignment(random_paths):
    truth, predicted = random_paths
    # APE's translation part is orientation-free, so real headings and NWM's fixed one agree
    for headings in (True, False):
        expected = [evo_ape(t, p, headings) for t, p in zip(truth, predicted)]
        np.testing.assert_allclose(ate(predicted, truth), expected, rtol=1e-12, atol=1e-12)


def test_rpe_matches_evo_rpe_delta_one_frame(random_paths):
    truth, predicted = random_paths
    expected = [evo_rpe(t, p) for t, p in zip(truth, predicted)]
    np.testing.assert_allclose(rpe(predicted, truth), expected, rtol=1e-12, atol=1e-12)


def test_metrics_by_hand():
    truth = np.stack([np.arange(1, 9) * 0.5, np.zeros(8), np.zeros(8)], -1)  # straight, 0.5 m steps
    shifted = truth + [0.0, 0.3, 0.0]
    assert ate(shifted, truth) == pytest.approx(0.3)
    assert rpe(shifted, truth) == pytest.approx(0.0)  # a constant offset has the right steps
    stopped = np.zeros_like(truth)
    assert ate(stopped, truth) == pytest.approx(np.sqrt(np.mean(truth[:, 0] ** 2)))
    assert rpe(stopped, truth) == pytest.approx(0.5)
    assert ate(truth, truth) == 0.0 and rpe(truth, truth) == 0.0


def test_metrics_are_vectorised_over_leading_axes(random_paths):
    truth, predicted = random_paths
    grid_ate = ate(predicted.reshape(5, 10, 8, 3), truth.reshape(5, 10, 8, 3))
    assert grid_ate.shape == (5, 10)
    np.testing.assert_array_equal(grid_ate.ravel(), ate(predicted, truth))
    assert rpe(predicted[0], truth[0]).shape == ()


def test_compose_steps_is_se2_composition():
    quarter_turns = np.tile([1.0, 0.0, np.pi / 2], (4, 1))  # forward 1 m, then turn left: a square
    np.testing.assert_allclose(
        compose_steps(quarter_turns), [[1, 0, np.pi / 2], [1, 1, -np.pi], [0, 1, -np.pi / 2], [0, 0, 0]], atol=1e-12
    )
    rng = np.random.default_rng(1)
    steps = rng.normal(0.0, 0.5, size=(6, 8, 3))
    poses = compose_steps(steps)  # (6, 8, 3); each step is the next pose in the frame of the last
    starts = np.concatenate([np.zeros((6, 1, 3)), poses[:, :-1]], 1)
    recovered = relative_pose(starts, poses)
    np.testing.assert_allclose(recovered[..., :2], steps[..., :2], atol=1e-12)
    np.testing.assert_allclose(np.cos(recovered[..., 2] - steps[..., 2]), 1.0, atol=1e-12)

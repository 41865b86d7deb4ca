"""CEM with true predictions (`planning.true_forecast.TrueForecast`), the planner's ceiling; the scan filter in CEM."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nwm_core.data.synth.render import Camera, Renderer
from nwm_core.data.trajectory import compose_pose, wrap_angle
from nwm_core.errors import RequestError
from nwm_core.planning.cem import PlanConfig, plan
from nwm_core.planning.poses import metres_to_pose
from nwm_core.planning.safety import scan_points, swept_positions
from nwm_core.representation import load_representation
from nwm_core.sim.scan import ScanConfig, simulated_scan
from nwm_core.sim.tasks import navigation_task
from nwm_core.planning.true_forecast import TrueForecast


@pytest.fixture(scope="module")
def ae():
    return load_representation("ae")


def test_with_true_predictions_cem_picks_a_goal_one_straight_step_ahead(ae):
    world, task = navigation_task(950_003)  # a tuning world with free space ahead of the start
    renderer = Renderer(world, Camera())
    goal_pose = compose_pose(task.start, np.array([1.0, 0.0, 0.0]))  # 2 s at 0.5 m/s straight on
    goal = ae.encode(renderer.render(goal_pose[None]))[0]
    from nwm_core.planning.true_forecast import TrueForecast
    # the robot drives at 0.4 m/s, so keeping its motion ends 0.2 m short: CEM has to find the goal
    result = plan(None, None, goal, PlanConfig(), torch.Generator().manual_seed(0), velocity=(0.4, 0.0),
                  forecast=TrueForecast(renderer, ae.encode, task.start))
    end = result.poses[-1]
    assert np.hypot(end[0] - 1.0, end[1]) < 0.15 and abs(np.degrees(wrap_angle(end[2]))) < 10
    assert result.score < result.stop_score  # the view 1 m on is nearer the goal than standing still
    assert result.score <= np.quantile(result.scores[-1], 0.05)  # and than nearly every sample


def test_cem_never_keeps_a_candidate_that_sweeps_into_a_scanned_wall(ae):
    world, task = navigation_task(950_003)
    renderer = Renderer(world, Camera())
    scan = ScanConfig()
    ranges = simulated_scan(world, task.start, scan)
    points = scan_points(ranges, scan.angle_min, scan.angle_increment, scan.range_min, scan.range_max)
    # a goal far beyond the nearest wall straight ahead: driving at it means hitting that wall
    ahead = ranges[np.argmin(np.abs(scan.angles))]
    goal = ae.encode(renderer.render(compose_pose(task.start, np.array([ahead + 2.0, 0.0, 0.0]))[None]))[0]
    config = PlanConfig(clearance_m=0.4)
    result = plan(None, None, goal, config, torch.Generator().manual_seed(0), velocity=(1.0, 0.0),
                  forecast=TrueForecast(renderer, ae.encode, task.start), obstacles=points)
    assert result.unsafe > 0  # at 1 m/s for 2 s, some candidates would hit it
    swept = swept_positions(torch.as_tensor(result.actions)[None])[0].numpy()
    nearest = np.linalg.norm(swept[:, None] - points[None], axis=-1).min()
    assert nearest >= min(0.4, np.linalg.norm(points, axis=1).min())
    for elite in result.elites:
        swept = swept_positions(torch.as_tensor(elite)[None])[0].numpy()
        assert np.linalg.norm(swept[:, None] - points[None], axis=-1).min() >= 0.4


def test_a_metric_goal_ranks_by_metres_and_the_model_is_asked_only_for_the_plan(ae):
    world, task = navigation_task(950_003)
    renderer = Renderer(world, Camera())
    asked = []
    truth = TrueForecast(renderer, ae.encode, task.start)

    def forecast(actions):
        asked.append(len(actions))
        return truth(actions)

    goal = ae.encode(renderer.render(task.start[None]))[0]  # the view score alone would stand still
    dock = np.array([0.6, 0.3, 0.4])  # the node to dock at, 0.67 m ahead and to the left, turned 23 degrees
    result = plan(None, None, goal, PlanConfig(), torch.Generator().manual_seed(0), velocity=(0.3, 0.0),
                  forecast=forecast, goal_pose=dock)
    assert asked == [1]  # the plan's own endpoint, never the candidates
    distances = metres_to_pose(result.candidates[-1], dock)
    np.testing.assert_allclose(result.scores[-1], distances, rtol=1e-5)
    assert result.score <= np.quantile(distances, 0.05) and result.score < distances[-1]  # beats standing still
    end = result.poses[-1]
    assert np.hypot(*(end[:2] - dock[:2])) < 0.25
    with pytest.raises(RequestError, match="goal_pose"):
        plan(None, None, goal, PlanConfig(), forecast=forecast, goal_pose=np.array([np.nan, 0.0, 0.0]))


def test_metres_to_pose_counts_the_turn_still_to_make():
    straight = np.tile([0.25, 0.0, 0.0], (1, 4, 1))  # 1 m straight on
    assert metres_to_pose(straight, np.array([1.0, 0.0, 0.0]))[0] == pytest.approx(0.0, abs=1e-9)
    assert metres_to_pose(straight, np.array([1.0, 0.0, 1.0]))[0] == pytest.approx(0.5)  # a radian: half a metre
    assert metres_to_pose(straight, np.array([0.0, 0.0, 0.0]))[0] == pytest.approx(1.0)
    assert metres_to_pose(straight, np.array([1.25, 0.0, 1.0]))[0] == pytest.approx(0.25 + 0.5 * 0.5)  # half weight
    assert metres_to_pose(straight, np.array([1.0, 0.8, 1.5]))[0] == pytest.approx(0.8)  # far: position only

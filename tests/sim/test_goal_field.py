"""GoalField: the metres still to go that the learned goal distance is trained on."""

from __future__ import annotations

import numpy as np
import pytest

from nwm_core.sim.goal_field import YAW_METRES, GoalField
from nwm_core.sim.tasks import navigation_task


def test_metres_to_go_is_zero_at_the_goal_and_straight_line_in_the_open():
    world, task = navigation_task(940_001)  # in view: the shortest path is the straight segment
    field = GoalField(world, task.goal)
    assert field.metres_to_go(task.goal) == pytest.approx(0.0, abs=1e-9)
    facing = np.append(task.start[:2], field.first_leg_bearing(task.start[:2]))
    assert field.metres_to_go(facing) == pytest.approx(task.shortest_m, abs=1e-6)
    away = facing + [0, 0, np.pi]  # the same place facing away: half a turn more to make
    assert field.metres_to_go(away) == pytest.approx(task.shortest_m + YAW_METRES * np.pi, abs=1e-6)
    turned = task.goal + [0, 0, np.pi / 2]  # at the goal, a quarter turn off its yaw
    assert field.metres_to_go(turned) == pytest.approx(YAW_METRES * np.pi / 2, abs=1e-6)


def test_around_a_corner_the_path_length_follows_the_free_space_not_the_straight_line():
    world, task = navigation_task(940_005)  # around a corner: the shortest path has 5 waypoints
    assert not task.in_view
    field = GoalField(world, task.goal)
    path = field.path_m(task.start[:2])
    straight = np.linalg.norm(task.goal[:2] - task.start[:2])
    assert path > straight + 0.2
    assert path == pytest.approx(task.shortest_m, rel=0.1)  # the grid's path is within 10% of the pulled one
    leg = task.waypoints[1] - task.waypoints[0]
    bearing = field.first_leg_bearing(task.start[:2])
    assert abs(np.angle(np.exp(1j * (bearing - np.arctan2(leg[1], leg[0]))))) < np.radians(20)

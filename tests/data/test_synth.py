import dataclasses
import time

import numpy as np
import pytest

from nwm_core.cli import main
from nwm_core.data.gnm import read_gnm_dataset, read_gnm_trajectory
from nwm_core.data.recon import read_recon_trajectory
from nwm_core.data.rosbag import read_bag_trajectory
from nwm_core.data.synth.generate import synthetic_trajectory
from nwm_core.data.synth.paths import CLEARANCE_METRES, is_free
from nwm_core.data.synth.render import Camera, Renderer, cast_rays
from nwm_core.data.synth.world import COUNTED_AREA, NEAR_PATH_METRES, assemble_world, random_world, rectangle_corners
from nwm_core.data.trajectory import relative_pose


@pytest.fixture(scope="module")
def corridor():
    """A 2 m wide corridor along +x, closed at x = 20, with a landmark pillar on its axis at x = 10."""
    rng = np.random.default_rng(0)
    walls = np.array([[-2, -1], [20, -1], [20, 1], [-2, 1]], dtype=float)[::-1]
    return assemble_world(rng, [walls], [rectangle_corners((10.0, 0.0), 0.3)])


def _landmark_pixels(world, pose):
    """Pixels showing the landmark: those that change when only its texture changes."""
    landmark = world.texture_ids.max()
    dark, bright = world.textures.copy(), world.textures.copy()
    dark[landmark], bright[landmark] = 0, 255
    frames = [Renderer(dataclasses.replace(world, textures=t)).render(pose)[0] for t in (dark, bright)]
    return np.any(frames[0] != frames[1], axis=-1)


def test_moving_forward_along_a_corridor_enlarges_the_landmark(corridor):
    far, near = _landmark_pixels(corridor, [0, 0, 0]), _landmark_pixels(corridor, [6, 0, 0])
    assert far.sum() > 0
    assert near.sum() > 3 * far.sum()  # 10 m -> 4 m away: about (10/4)^2 times the area
    def columns(mask):
        return np.flatnonzero(mask.any(axis=0))

    assert abs(columns(far).mean() - 63.5) < 2 and abs(columns(near).mean() - 63.5) < 2  # straight ahead, centred


def test_turning_left_shifts_the_image_right():
    world, camera = random_world(3), Camera()
    yaw = 0.1
    straight, turned = Renderer(world, camera).render(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, yaw]])).astype(float)
    band = slice(40, 88)  # central columns, where a small rotation is close to a pure shift

    def error(shift):
        return np.mean((turned[:, band.start + shift : band.stop + shift] - straight[:, band]) ** 2)

    best = min(range(-12, 13), key=error)
    # a rotation shifts the image centre by f tan(yaw) = 6.4 px, a little more off centre
    assert 0 <= best - camera.focal * np.tan(yaw) < 1
    assert error(best) < 0.2 * error(-best)


def test_rays_hit_walls_at_the_right_distance(corridor):
    distance, _, _ = cast_rays(corridor, np.array([[0.0, 0.0]]), np.array([[np.pi / 2, 0.0, np.pi]]))
    np.testing.assert_allclose(distance[0], [1.0, 9.7, 2.0])  # side wall, landmark face, back wall


def test_rendering_is_deterministic_by_seed():
    first, again, other = (synthetic_trajectory(seed, 20) for seed in (11, 11, 12))
    np.testing.assert_array_equal(first.frames, again.frames)
    np.testing.assert_array_equal(first.poses, again.poses)
    assert not np.array_equal(first.poses, other.poses)


def test_renders_at_least_300_frames_per_second_at_128x96():
    renderer = Renderer(random_world(0), Camera(width=128, height=96))
    poses = np.column_stack([np.linspace(-3, 3, 64), np.zeros(64), np.linspace(0, 6, 64)])
    renderer.render(poses[:4])
    best = min(_timed(renderer.render, poses) for _ in range(3))
    assert 64 / best >= 300, f"{64 / best:.0f} frames/s"


def _timed(function, *args):
    start = time.perf_counter()
    function(*args)
    return time.perf_counter() - start


def test_controller_keeps_the_robot_in_free_space_and_moving():
    run = synthetic_trajectory(21, 200)
    world = random_world(21)
    assert all(is_free(world, pose[:2], clearance=CLEARANCE_METRES) for pose in run.poses)
    travelled = np.linalg.norm(np.diff(run.poses[:, :2], axis=0), axis=1)
    assert travelled.max() <= 0.25 + 1e-9 and travelled.sum() > 20  # 1 m/s at most, mostly driving


def test_real_scand_odometry_drives_the_camera(shared_data):
    odometry = read_gnm_trajectory(shared_data / "scand_odom" / "SCAND_sac2gdc_0", frames=False)
    run = synthetic_trajectory(4, 40, odometry=odometry.poses)
    np.testing.assert_allclose(run.poses[0], [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(relative_pose(run.poses[3], run.poses[9]),
                               relative_pose(odometry.poses[3], odometry.poses[9]), atol=1e-9)
    world = random_world(4, keep_clear=run.poses[:, :2])
    assert all(is_free(world, pose[:2], clearance=0.5) for pose in run.poses)


@pytest.mark.parametrize(
    "fmt, read",
    [
        ("gnm", lambda out: read_gnm_dataset(out)),
        ("recon", lambda out: [read_recon_trajectory(p) for p in sorted(out.glob("*.h5"))]),
        ("rosbag2", lambda out: [read_bag_trajectory(p) for p in sorted(out.iterdir())]),
    ],
)
def test_synth_command_writes_datasets_the_readers_accept(tmp_path, fmt, read, capsys):
    out = tmp_path / fmt
    assert main(["data", "synth", "--out", str(out), "--trajectories", "2", "--steps", "6", "--format", fmt,
                 "--width", "64", "--height", "48", "--seed", "3"]) == 0
    runs = read(out)
    assert [len(r) for r in runs] == [6, 6]
    assert runs[0].frames.shape[1:] == (48, 64, 3)
    np.testing.assert_allclose(runs[1].poses, synthetic_trajectory(4, 6, Camera(64, 48)).poses, atol=1e-9)
    assert "wrote 2 trajectories" in capsys.readouterr().out


def test_synth_from_odometry_skips_short_paths_with_a_count(tmp_path, shared_data, capsys):
    with pytest.warns(UserWarning, match=r"skipped \d+ of 120 trajectories shorter than 200 steps"):
        code = main(["data", "synth", "--out", str(tmp_path), "--trajectories", "1", "--steps", "200",
                     "--width", "32", "--height", "24", "--odometry", str(shared_data / "scand_odom")])
    assert code == 0 and len(read_gnm_dataset(tmp_path)) == 1


def test_synth_command_reports_bad_arguments_in_one_line(tmp_path, capsys):
    assert main(["data", "synth", "--out", str(tmp_path), "--steps", "0"]) == 2
    assert capsys.readouterr().err.strip() == "nwm data: error: --trajectories and --steps must be at least 1"


def test_long_real_paths_get_a_bounded_world_with_obstacles_near_the_path(shared_data):
    longest = max(read_gnm_dataset(shared_data / "scand_odom", frames=False), key=len)
    path = longest.poses[:, :2]
    world = random_world(9, keep_clear=path)
    counted = COUNTED_AREA / 30 + COUNTED_AREA / 80 + COUNTED_AREA / 60  # boxes, partitions, landmarks
    assert len(world.starts) <= 4 * (1 + counted)
    corners = world.starts[4:]  # every obstacle corner (the first four segments are the arena)
    nearest = np.min(np.linalg.norm(corners[:, None] - path[None], axis=-1), axis=1)
    assert nearest.max() < NEAR_PATH_METRES * np.sqrt(2) + 3  # placed around the path, where the camera looks
    assert nearest.min() > 1.0 - 1e-9  # and never on it


def test_counterfactual_targets_are_the_rendered_views_of_free_actions_of_both_signs():
    from nwm_core.data.synth.counterfactual import counterfactual_run, horizon_weights
    from nwm_core.data.synth.generate import synthetic_run
    from nwm_core.data.synth.paths import arc_is_free
    from nwm_core.data.synth.render import Renderer
    from nwm_core.data.trajectory import compose_pose

    weights = horizon_weights(8, 4)
    run = counterfactual_run(31, 16, 3, 1, weights)
    again = counterfactual_run(31, 16, 3, 1, weights)
    np.testing.assert_array_equal(run.targets, again.targets)  # a pure function of its arguments
    world, poses = synthetic_run(31, 16)
    np.testing.assert_allclose(run.poses, poses)
    assert len(run.anchors) == 3 * 15 and run.anchors.min() == 1
    np.testing.assert_array_equal(run.targets, Renderer(world).render(compose_pose(poses[run.anchors], run.actions)))
    assert (run.actions[:, 2] > 0.2).any() and (run.actions[:, 2] < -0.2).any()  # left and right, not the path's
    for anchor, (dx, dy, turn), horizon in zip(run.anchors, run.actions, run.horizons):
        seconds, chord = horizon * 0.25, np.hypot(dx, dy)
        if chord > 1e-6:  # the arc's speed from its chord: chord = 2 (v / w) sin(w t / 2)
            speed = chord / seconds * (turn / 2 / np.sin(turn / 2) if abs(turn) > 1e-6 else 1.0)
            assert arc_is_free(world, poses[anchor], speed, turn / seconds, seconds)
    twice = run.mirrored().mirrored()
    np.testing.assert_array_equal(twice.targets, run.targets)
    np.testing.assert_allclose(twice.actions, run.actions)
    np.testing.assert_allclose(run.mirrored().actions[:, 1:], -run.actions[:, 1:])


def test_the_sharp_share_of_the_action_prior_draws_hard_forward_turns_of_both_signs():
    from nwm_core.data.synth.counterfactual import ActionPrior

    rng = np.random.default_rng(5)
    speed, yaw = np.array([ActionPrior(max_yaw_rate=0.9, sharp=1.0).draw(rng) for _ in range(400)]).T
    assert (speed >= 0.4 - 1e-12).all() and (speed <= 1.2).all()  # always moving: U(max_speed / 3, max_speed)
    assert (np.abs(yaw) >= 0.3 - 1e-12).all() and (np.abs(yaw) <= 0.9).all()
    assert 0.4 < (yaw > 0).mean() < 0.6  # left and right alike
    broad, half = ActionPrior(max_yaw_rate=0.9), ActionPrior(max_yaw_rate=0.9, sharp=0.5)
    rng = np.random.default_rng(6)
    draws = [half.draw(rng) for _ in range(2000)]
    hard = np.mean([s >= 0.4 and abs(w) >= 0.3 for s, w in draws])
    assert 0.5 + 0.5 * 0.75 * (2 / 3) * (2 / 3) - 0.05 < hard < 0.5 + 0.5 * 0.75 * (2 / 3) * (2 / 3) + 0.05
    rng = np.random.default_rng(7)  # sharp 0 draws exactly the broad prior's stream, no extra number
    kind, yaw_rate, speed = rng.random(), rng.uniform(-0.9, 0.9), rng.uniform(0, 1.2)
    assert kind > broad.stop + broad.spin and broad.draw(np.random.default_rng(7)) == (speed, yaw_rate)

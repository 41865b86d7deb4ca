import numpy as np
import pytest
import torch

from nwm_core.data.gnm import read_gnm_dataset
from nwm_core.data.samples import (
    EncodedTrajectory, InterleavedSamples, SampleSpec, TrajectorySamples, encode_trajectory,
)
from nwm_core.data.synth.generate import synthetic_trajectory
from nwm_core.data.trajectory import relative_pose
from nwm_core.representation.pixel import PixelRepresentation


def _encoded(name: str, steps: int, channels: int = 2) -> EncodedTrajectory:
    """Latents whose every value is the step index, so a sample reveals which steps it took."""
    latents = torch.arange(steps, dtype=torch.float32).view(steps, 1, 1, 1).expand(steps, channels, 16, 16)
    poses = np.column_stack([np.arange(steps) * 0.3, np.sin(np.arange(steps)), np.linspace(0, 2, steps)])
    return EncodedTrajectory(name, latents, poses)


def test_sample_holds_history_then_targets_with_relative_actions():
    spec = SampleSpec(history=3, targets=4, max_horizon=8)
    samples = TrajectorySamples([_encoded("a", 20)], spec, seed=1)
    assert len(samples) == 20 - 8 - 3 + 1  # t from 2 to 11
    for item in range(len(samples)):
        sample = samples[item]
        now = int(sample["history"][-1, 0, 0, 0])
        np.testing.assert_array_equal(sample["history"][:, 0, 0, 0], [now - 2, now - 1, now])
        horizons = sample["horizons"].numpy()
        assert len(set(horizons)) == 4 and horizons.min() >= 1 and horizons.max() <= 8
        assert np.all(np.diff(horizons) > 0)
        np.testing.assert_array_equal(sample["targets"][:, 0, 0, 0], now + horizons)
        poses = samples.trajectories[0].poses
        np.testing.assert_allclose(sample["actions"], relative_pose(poses[now], poses[now + horizons]), atol=1e-6)


def test_samples_are_deterministic_by_seed():
    trajectories = [_encoded("a", 40)]
    def horizons(seed):
        return [TrajectorySamples(trajectories, seed=seed)[i]["horizons"].tolist() for i in range(10)]

    assert horizons(5) == horizons(5)
    assert horizons(5) != horizons(6)


def test_short_trajectories_are_skipped_with_a_count():
    with pytest.warns(UserWarning, match=r"skipped 2 of 3 trajectories shorter than 20 steps"):
        samples = TrajectorySamples([_encoded("short", 5), _encoded("long", 30), _encoded("shorter", 19)],
                                    SampleSpec(4, 4, 16))
    assert [t.name for t in samples.trajectories] == ["long"]


def test_real_scand_odometry_yields_samples_after_skipping_short_runs(shared_data):
    runs = read_gnm_dataset(shared_data / "scand_odom", frames=False)
    encoded = [EncodedTrajectory(r.source, torch.zeros(len(r), 1, 16, 16), r.poses) for r in runs]
    with pytest.warns(UserWarning, match=r"skipped \d+ of 120 trajectories shorter than 20 steps"):
        samples = TrajectorySamples(encoded)
    assert 0 < len(samples.trajectories) < 120
    actions = torch.stack([samples[i]["actions"] for i in range(0, len(samples), 97)])
    assert actions[:, :, 0].mean() > 0  # robots mostly drive forward
    assert torch.isfinite(actions).all()


def test_interleaving_gives_every_dataset_equal_weight_deterministically():
    small = TrajectorySamples([_encoded("small", 25, channels=1)])  # 6 samples
    large = TrajectorySamples([_encoded("large", 80, channels=3)])  # 61 samples
    mixed = InterleavedSamples([small, large], seed=0)
    assert len(mixed) == 2 * 61
    channels = [mixed[i]["history"].shape[1] for i in range(len(mixed))]
    assert channels.count(1) == channels.count(3) == 61
    drawn_small = {int(mixed[i]["history"][-1, 0, 0, 0]) for i in range(0, len(mixed), 2)}
    assert drawn_small == set(range(3, 9))  # every small sample used, wrapping around
    again = InterleavedSamples([small, large], seed=0)
    assert all(torch.equal(mixed[i]["targets"], again[i]["targets"]) for i in range(0, 40, 3))


def test_encode_trajectory_encodes_every_frame_once_in_batches():
    run = synthetic_trajectory(2, 10)
    pixel = PixelRepresentation()
    encoded = encode_trajectory(run, pixel, batch_size=3)
    assert encoded.latents.shape == (10, 48, 16, 16)
    torch.testing.assert_close(encoded.latents, pixel.encode(run.frames))
    np.testing.assert_array_equal(encoded.poses, run.poses)


def test_mirror_is_exact_flip_twice_is_identity_and_actions_mirror():
    from nwm_core.data.samples import mirror_trajectory
    from nwm_core.data.trajectory import mirror_action

    run = synthetic_trajectory(3, 12)
    mirrored = mirror_trajectory(run)
    np.testing.assert_array_equal(mirrored.frames, run.frames[:, :, ::-1])
    twice = mirror_trajectory(mirrored)
    np.testing.assert_array_equal(twice.frames, run.frames)
    np.testing.assert_allclose(twice.poses, run.poses)
    pixel = PixelRepresentation()
    spec = SampleSpec(history=2, targets=3, max_horizon=6)
    original, flipped = (TrajectorySamples([encode_trajectory(t, pixel)], spec, seed=4) for t in (run, mirrored))
    for item in range(len(original)):
        a, b = original[item], flipped[item]
        np.testing.assert_allclose(b["actions"], mirror_action(a["actions"].numpy()), atol=1e-6)
        np.testing.assert_array_equal(b["horizons"], a["horizons"])
        assert not torch.equal(a["targets"], b["targets"])
    now = flipped.index[3][1]  # the mirrored sample sees the flipped camera frame of the same step
    torch.testing.assert_close(flipped[3]["history"][-1],
                               pixel.encode(np.ascontiguousarray(run.frames[now][None, :, ::-1]))[0])


def test_focus_horizon_draws_near_horizons_four_times_as_often():
    spec = SampleSpec(history=1, targets=1, max_horizon=16, focus_horizon=8)
    weights = spec.horizon_weights
    assert weights.sum() == pytest.approx(1.0) and weights[0] == pytest.approx(4 * weights[-1])
    samples = TrajectorySamples([_encoded("a", 400)], spec, seed=0)
    drawn = np.array([int(samples[i]["horizons"][0]) for i in range(len(samples))])
    assert 0.7 < np.mean(drawn <= 8) < 0.9  # expected 0.8
    with pytest.raises(Exception, match="focus_horizon"):
        SampleSpec(max_horizon=4, targets=1, focus_horizon=5)


def test_turn_weight_lists_the_steps_that_turn_that_many_times():
    from nwm_core.data.samples import SampleSpec
    from nwm_core.errors import DataError

    poses = np.zeros((30, 3))
    poses[:, 0] = np.arange(30) * 0.1
    poses[20:, 2] = 0.5  # one 29-degree turn between steps 19 and 20
    trajectory = EncodedTrajectory("t", torch.zeros(30, 1, 16, 16), poses)
    spec = SampleSpec(history=2, targets=1, max_horizon=4)
    plain, weighted = TrajectorySamples([trajectory], spec), TrajectorySamples([trajectory], spec, turn_weight=3)
    turning = [t for t in range(1, 26) if 12 <= t <= 19]  # the steps whose next 2 s hold the turn
    assert len(weighted) == len(plain) + 2 * len(turning)
    assert [t for _, t in weighted.index].count(15) == 3 and [t for _, t in weighted.index].count(5) == 1
    with pytest.raises(DataError, match="turn weight"):
        TrajectorySamples([trajectory], spec, turn_weight=0)

"""Cameras: the field of view from intrinsics and crops, measured from a dataset's own turns, carried by samples."""

import math

import numpy as np
import pytest
import torch

from nwm_core.data.camera import (check_fov_degrees, estimate_fov, focal_from_fov, fov_from_focal, square_crop_fov,
                                  turned_view)
from nwm_core.data.gnm import read_gnm_dataset
from nwm_core.data.samples import EncodedTrajectory, TrajectorySamples, encode_trajectory, mirror_trajectory
from nwm_core.data.sources import DataSource
from nwm_core.data.splits import CAMERA_FOV_DEGREES, real_sources
from nwm_core.data.synth.render import Camera, Renderer
from nwm_core.data.synth.world import random_world
from nwm_core.data.trajectory import Trajectory, steady_timestamps
from nwm_core.errors import DataError
from nwm_core.representation import load_representation


def turning_in_place(fov: float, worlds: int = 3, steps: int = 30, seed: int = 0) -> list[Trajectory]:
    """Frames of a robot turning on the spot by random steps of up to 8.6 degrees, rendered at `fov`."""
    rng = np.random.default_rng(seed)
    runs = []
    for world in range(worlds):
        yaw = np.cumsum(rng.uniform(-0.15, 0.15, steps))
        poses = np.stack([np.zeros(steps), np.zeros(steps), yaw], 1)
        frames = Renderer(random_world(world), Camera(fov_degrees=fov)).render(poses)
        runs.append(Trajectory(f"turn{world}", poses, steady_timestamps(steps), frames))
    return runs


def test_intrinsics_and_the_centre_crop():
    assert square_crop_fov(90.0, 128, 96) == pytest.approx(Camera().square_fov_degrees, abs=1e-9)
    assert square_crop_fov(90.0, 128, 96) == pytest.approx(73.7398, abs=1e-4)
    assert square_crop_fov(101.5, 96, 96) == pytest.approx(101.5)  # a square frame is its own crop
    assert fov_from_focal(focal_from_fov(67.0, 640), 640) == pytest.approx(67.0)
    assert fov_from_focal(320.0, 640) == pytest.approx(90.0)
    for bad in (float("nan"), 0.0, 180.0, -5, "wide", None):
        with pytest.raises(DataError, match="field of view"):
            check_fov_degrees(bad)
    with pytest.raises(DataError, match="positive focal"):
        fov_from_focal(0.0, 640)


def test_a_turned_view_moves_the_centre_by_focal_times_tan():
    image = np.tile(np.arange(64, dtype=float), (4, 1))  # the value is the column index
    view, valid = turned_view(image, math.radians(10), 32.0)
    assert view[0, 32] == pytest.approx(32 - 32 * math.tan(math.radians(10)), abs=0.02)
    assert not valid[:5].any() and valid[-20:].all()  # a left turn brings new columns in on the left


@pytest.mark.parametrize("fov", [60.0, 90.0, 120.0])
def test_the_estimate_recovers_the_field_of_view_frames_were_rendered_at(fov):
    estimate = estimate_fov(turning_in_place(fov))
    assert estimate.fov_degrees == pytest.approx(fov, abs=1.5)
    assert estimate.square_fov_degrees == pytest.approx(square_crop_fov(fov, 128, 96), abs=1.5)
    low, high = estimate.square_fov_quartiles
    assert low <= estimate.square_fov_degrees <= high and high - low < 5
    assert estimate.pairs >= 40 and estimate.episodes == 3


def test_a_camera_that_does_not_turn_is_too_few_pairs_not_a_number():
    still = [Trajectory(t.source, t.poses * [1, 1, 0], t.timestamps, t.frames) for t in turning_in_place(90.0, 1)]
    with pytest.raises(DataError, match="too few"):
        estimate_fov(still)
    with pytest.raises(DataError, match="no frames"):
        estimate_fov([Trajectory("blind", np.zeros((3, 3)), steady_timestamps(3))])


def test_the_recorded_real_cameras_are_what_their_turns_measure(shared_data):
    for name, fov in CAMERA_FOV_DEGREES.items():
        estimate = estimate_fov(read_gnm_dataset(shared_data / name))
        assert estimate.fov_degrees == pytest.approx(fov, abs=0.05), name


def test_a_source_names_its_camera_and_trajectories_samples_carry_it(tmp_path):
    source = DataSource.parse("gnm?@10,fov=101.5:/data/go2:a,b")
    assert (source.fov_degrees, source.rate_hz, source.select, source.optional) == (101.5, 10.0, ("a", "b"), True)
    assert DataSource.parse(source.spec()) == source
    assert DataSource.parse("gnm:/x").fov_degrees is None
    for spec, match in (("gnm,fov=nan:/x", "finite"), ("gnm,fov=190:/x", "finite"), ("gnm,fov=:/x", "option"),
                        ("gnm,zoom=2:/x", "option"), ("recon,fov=90:/x.h5", "only gnm")):
        with pytest.raises(DataError, match=match):
            DataSource.parse(spec)
    with pytest.raises(DataError, match="field of view"):
        Trajectory("t", np.zeros((2, 3)), steady_timestamps(2), fov_degrees=float("inf"))

    run = turning_in_place(90.0, worlds=1, steps=24)[0]
    run = Trajectory(run.source, run.poses, run.timestamps, run.frames, 90.0)
    assert mirror_trajectory(run).fov_degrees == 90.0
    encoded = encode_trajectory(run, load_representation("pixel"))
    assert encoded.fov_degrees == pytest.approx(73.7398, abs=1e-4)  # across the 96 x 96 centre the latents see
    item = TrajectorySamples([encoded])[0]
    assert item["fov_degrees"].item() == pytest.approx(73.7398, abs=1e-4)
    unknown = EncodedTrajectory("u", encoded.latents, encoded.poses)
    assert "fov_degrees" not in TrajectorySamples([unknown])[0]  # no camera anywhere: as before
    mixed = TrajectorySamples([encoded, unknown], default_fov_degrees=73.74)
    assert {round(mixed[i]["fov_degrees"].item(), 2) for i in range(len(mixed))} == {73.74}
    with pytest.raises(DataError, match="default_fov_degrees"):
        TrajectorySamples([encoded, unknown])
    assert isinstance(item["fov_degrees"], torch.Tensor) and item["fov_degrees"].dtype == torch.float32


def test_the_real_sources_state_their_cameras():
    specs = real_sources()
    assert DataSource.parse(specs["go2"]).fov_degrees == CAMERA_FOV_DEGREES["go2"]
    assert DataSource.parse(specs["go_stanford"]).fov_degrees == CAMERA_FOV_DEGREES["go_stanford"]
    assert DataSource.parse(real_sources(cameras=False)["go2"]).fov_degrees is None


def test_the_command_prints_the_estimate_of_a_written_dataset(tmp_path, capsys):
    from nwm_core.cli import main
    from nwm_core.data.gnm import write_gnm_trajectory

    for run in turning_in_place(100.0, worlds=2):
        write_gnm_trajectory(run, tmp_path / run.name)
    assert main(["data", "camera-fov", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    measured = float(printed.split("horizontal field of view ")[1].split(" deg")[0])
    assert measured == pytest.approx(100.0, abs=2.0)  # through JPEG
    assert "95% episode bootstrap" in printed

import re

import numpy as np
import pytest

from nwm_core.data.gnm import write_gnm_trajectory
from nwm_core.data.trajectory import Trajectory, steady_timestamps
from nwm_core.errors import DataError
from nwm_core.data.sources import DataSource, load_trajectories


def test_specs_parse_with_selection_and_optional_marker():
    source = DataSource.parse("gnm?:/data/go_stanford:no1vc_10_1,no1vc_7_0")
    assert (source.kind, source.where, source.select, source.optional) == ("gnm", "/data/go_stanford",
                                                                           ("no1vc_10_1", "no1vc_7_0"), True)
    assert source.name == "go_stanford" and DataSource.parse(source.spec()) == source
    assert DataSource.parse("synth:3@5@20").name == "synthetic"
    for bad in ("nope:1", "gnm", "synth:"):
        with pytest.raises(DataError):
            DataSource.parse(bad)


def test_synthetic_source_renders_count_trajectories_from_the_first_seed():
    trajectories = load_trajectories([DataSource.parse("synth:2@7@12")])["synthetic"]
    assert [t.name for t in trajectories] == ["synth_00007", "synth_00008"] and len(trajectories[0]) == 12


def test_a_missing_optional_source_is_skipped_with_a_message_and_a_required_one_fails(tmp_path, capsys):
    sets = load_trajectories([DataSource.parse("synth:1@0@8"), DataSource.parse(f"gnm?:{tmp_path}/absent:a")])
    assert list(sets) == ["synthetic"]
    assert "skipping optional data source" in capsys.readouterr().err
    with pytest.raises(DataError, match="not found"):
        load_trajectories([DataSource.parse(f"gnm:{tmp_path}/absent")])


def test_real_gnm_selection(shared_data):
    sets = load_trajectories([DataSource.parse(f"gnm:{shared_data / 'go_stanford'}:no1vc_7_0")])
    assert [t.name for t in sets["go_stanford"]] == ["no1vc_7_0"] and len(sets["go_stanford"][0]) == 60


def test_a_gnm_source_takes_its_frame_rate_and_round_trips():
    source = DataSource.parse("gnm?@10:/data/go2:a,b")
    assert (source.where, source.select, source.optional, source.rate_hz) == ("/data/go2", ("a", "b"), True, 10.0)
    assert source.spec() == "gnm?@10:/data/go2:a,b" and DataSource.parse("gnm@12.5:/x").spec() == "gnm@12.5:/x"
    assert DataSource.parse("gnm:/x").rate_hz == 4.0
    for bad, why in (("gnm@:/x", "not a number"), ("gnm@0:/x", "at least 4 Hz"), ("gnm?@nan:/x", "finite"),
                     ("synth@10:3", "only gnm takes a frame rate")):
        with pytest.raises(DataError, match=rf"data source '{re.escape(bad)}': .*{why}"):
            DataSource.parse(bad)


def test_a_10hz_gnm_source_is_resampled(tmp_path):
    frames = np.zeros((21, 8, 8, 3), np.uint8)
    poses = np.column_stack([np.arange(21) * 0.03, np.zeros(21), np.zeros(21)])
    write_gnm_trajectory(Trajectory("run", poses, steady_timestamps(21), frames), tmp_path / "go2" / "run")
    (run,) = load_trajectories([DataSource.parse(f"gnm@10:{tmp_path / 'go2'}")])["go2"]
    assert len(run) == 9  # 2 s of 10 Hz frames at 0.25 s steps

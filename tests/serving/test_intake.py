"""Camera/odometry intake: 4 Hz sampling and time pairing, without ROS."""

from __future__ import annotations

import numpy as np
import pytest

from nwm_core.errors import DataError
from nwm_core.serving.intake import FrameSampler, OdometryBuffer, StreamCopies

MS = 1_000_000


def test_sampler_keeps_one_frame_per_quarter_second_of_a_30hz_stream():
    sampler = FrameSampler(rate_hz=4.0)
    stamps = [round(i * 1000 / 30) * MS for i in range(90)]  # 3 s at 30 Hz
    kept = [s for s in stamps if sampler.offer(s)]
    assert len(kept) == 12
    assert np.diff(kept).min() >= 0.225e9 and np.diff(kept).max() <= 0.27e9


def test_sampler_tolerates_jitter_but_not_time_going_backwards():
    sampler = FrameSampler(rate_hz=4.0)
    assert sampler.offer(0) and sampler.offer(240 * MS)  # 10 ms early still counts
    assert not sampler.offer(300 * MS)
    with pytest.raises(DataError, match="backwards"):
        sampler.offer(100 * MS)


def test_odometry_pairs_the_nearest_pose_within_the_gap():
    buffer = OdometryBuffer(max_gap_s=0.05)
    for i in range(10):
        buffer.add(i * 20 * MS, np.array([i, 0.0, 0.0]))
    assert buffer.pose_at(61 * MS)[0] == 3
    assert buffer.pose_at(69 * MS)[0] == 3
    assert buffer.pose_at(71 * MS)[0] == 4
    assert buffer.pose_at(500 * MS) is None  # 320 ms after the last pose


def test_odometry_rejects_nan_and_backwards_time_and_forgets_old_poses():
    buffer = OdometryBuffer(horizon_s=1.0)
    buffer.add(0, np.zeros(3))
    with pytest.raises(DataError, match="not finite"):
        buffer.add(MS, np.array([np.nan, 0, 0]))
    with pytest.raises(DataError, match="backwards"):
        buffer.add(-MS, np.zeros(3))
    for i in range(1, 30):
        buffer.add(i * 100 * MS, np.zeros(3))
    assert len(buffer) == 11  # 1 s of 10 Hz odometry, both ends included


def test_a_frame_stamped_like_one_from_the_other_stream_is_its_copy_even_when_late():
    copies = StreamCopies()
    seen = []
    for stream, stamp in (("raw", 0), ("raw", 1), ("compressed", 0), ("raw", 2), ("compressed", 1), ("compressed", 2)):
        seen.append(copies.is_copy(stream, stamp))
        copies.taken(stream, stamp)
    assert seen == [False, False, True, False, True, True]  # each compressed copy after the next raw frame
    assert not copies.is_copy("raw", 3)  # a new frame
    assert not copies.is_copy("raw", 1)  # back on its own stream: time going backwards, not a copy
    assert not copies.is_copy("compressed", 3) and not copies.is_copy("raw", 2.5)  # stamps the other never had

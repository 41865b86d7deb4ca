"""nwm_node's scan intake without a ROS graph: malformed scans refused by reason, returns placed in the newest
frame's robot frame, stale scans and missing poses reported, diagnostics."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import LaserScan

from nwm_core.errors import NwmError
from nwm_core.serving.predictor import HistorySnapshot
from nwm_core.sim.scan import ScanConfig
from nwm_ros.conversions import ns_to_stamp
from nwm_core.planning.safety import MAX_BEAMS, scan_returns
from nwm_ros.scan_intake import NOT_CHECKED, ScanIntake
from nwm_ros.sim import laser_scan

T0 = 100 * 10**9


class Logger:
    def __init__(self):
        self.warnings: list[str] = []

    def warning(self, text: str, **_) -> None:
        self.warnings.append(text)


def make_intake(poses: dict[int, np.ndarray] | None = None, **parameters) -> tuple[ScanIntake, dict, list[float]]:
    values = {"scan_topic": "scan", "robot_radius": 0.3, "safety_margin": 0.1, "scan_timeout_s": 0.5, **parameters}
    now = [0.0]

    def stamp_ns(header, last_ns):
        if header.stamp.sec == 0 and header.stamp.nanosec == 0:
            raise NwmError("scan has header.stamp 0 (unset)")
        return header.stamp.sec * 10**9 + header.stamp.nanosec

    intake = ScanIntake(values.__getitem__, lambda ns: (poses or {}).get(ns), stamp_ns, lambda: now[0], Logger())
    return intake, values, now


def snapshot(stamp_ns: int, pose, pose_known: bool = True) -> HistorySnapshot:
    return HistorySnapshot(cache=None, length=1, stamp_ns=stamp_ns, pose=np.asarray(pose, dtype=np.float64),
                           frame_id="camera", frame_shape=(48, 64, 3), pose_known=pose_known)


def one_return(stamp_ns: int, angle: float, distance: float, beams: int = 360) -> LaserScan:
    """A full-turn scan (nwm_sim's layout) with a single return, in the beam nearest `angle`."""
    config = ScanConfig(beams=beams)
    ranges = np.full(beams, np.inf)
    ranges[np.argmin(np.abs(config.angles - angle))] = distance
    return laser_scan(ranges, config, ns_to_stamp(stamp_ns), "base_scan")


def test_returns_of_each_common_layout():
    scan = one_return(T0, 0.0, 2.0)
    np.testing.assert_allclose(scan_returns(scan), [[2.0, 0.0]], atol=1e-6)
    scan.angle_max = np.pi  # the other common layout: angle_max one increment past the last beam
    assert len(scan_returns(scan)) == 1
    clockwise = LaserScan(angle_min=0.5, angle_max=-0.5, angle_increment=-0.5, range_min=0.1, range_max=5.0,
                          ranges=[1.0, 1.0, 1.0])
    np.testing.assert_allclose(scan_returns(clockwise)[:, 1], np.sin([0.5, 0.0, -0.5]), atol=1e-6)


def malformed(**fields) -> LaserScan:
    scan = one_return(T0 + 10**8, 0.0, 1.0, beams=8)
    for name, value in fields.items():
        setattr(scan, name, value)
    return scan


@pytest.mark.parametrize("scan, reason", [
    (malformed(ranges=[]), "empty"),
    (malformed(angle_min=float("nan")), "non_finite_limits"),
    (malformed(range_max=float("inf")), "non_finite_limits"),
    (malformed(range_min=9.0), "range_limits"),
    (malformed(range_min=-0.1), "range_limits"),
    (malformed(angle_increment=0.0), "angle_increment"),
    (malformed(angle_increment=-np.pi / 4), "angle_increment"),
    (malformed(angle_min=-10.0, angle_max=10.0, angle_increment=20.0 / 7), "angle_increment"),  # over a turn
    (malformed(ranges=[1.0] * 20), "ranges_length"),
    (malformed(ranges=[1.0] * (MAX_BEAMS + 1)), "ranges_length"),
    (malformed(intensities=[1.0, 2.0]), "intensities_length"),
    (malformed(header=LaserScan().header), "stamp"),
], ids=lambda value: value if isinstance(value, str) else None)
def test_a_malformed_scan_is_refused_by_reason_and_the_last_valid_one_kept(scan, reason):
    intake, _, _ = make_intake()
    good = one_return(T0, 0.0, 1.0)
    intake.on_scan(good)
    kept = intake.latest
    intake.on_scan(scan)  # never raises
    assert intake.latest is kept
    assert intake.rejections == {reason: 1} and intake.last_rejection.startswith(f"{reason}: ")
    values = intake.values(0.0)
    assert values["scans_received"] == 2 and values["scans_rejected"] == 1
    assert values["scan_rejections"] == f"{reason}=1"
    assert intake.logger.warnings and intake.logger.warnings[0].startswith("rejected scan: ")


def test_returns_move_into_the_newest_frame_of_a_robot_that_moved_and_turned():
    # the scan is taken at (1, 2) facing +y; a return 2 m ahead and 0.5 m left is at (0.5, 4) in the odometry frame
    scan_pose = np.array([1.0, 2.0, np.pi / 2])
    intake, _, _ = make_intake({T0: scan_pose})
    message = LaserScan(angle_min=float(np.arctan2(0.5, 2.0)), angle_max=float(np.arctan2(0.5, 2.0)),
                        angle_increment=0.0, range_min=0.05, range_max=8.0, ranges=[float(np.hypot(2.0, 0.5))])
    message.header.stamp = ns_to_stamp(T0)
    intake.on_scan(message)
    # 0.25 s later the robot stands at (0, 3) facing +x: the return is 0.5 m ahead and 1 m to its left
    check = intake.check(snapshot(T0 + 250_000_000, [0.0, 3.0, 0.0]))
    assert check.reason == ""
    np.testing.assert_allclose(check.obstacles, [[0.5, 1.0]], atol=1e-6)
    # facing -y there instead: 1 m ahead, 0.5 m to its left
    np.testing.assert_allclose(intake.check(snapshot(T0, [0.0, 3.0, -np.pi / 2])).obstacles, [[-1.0, 0.5]],
                               atol=1e-6)
    assert check.clearance_m == pytest.approx(0.4)


def test_a_scan_too_far_from_the_newest_frame_or_without_a_pose_is_not_used():
    intake, values, _ = make_intake({T0: np.zeros(3)})
    assert NOT_CHECKED in intake.check(snapshot(T0, np.zeros(3))).reason  # nothing received yet
    intake.on_scan(one_return(T0, 0.0, 1.0))
    assert intake.check(snapshot(T0 + 500_000_000, np.zeros(3))).obstacles is not None  # at the limit: used
    older = intake.check(snapshot(T0 + 750_000_000, np.zeros(3)))
    assert older.obstacles is None and older.clearance_m == pytest.approx(0.4)
    assert older.reason.startswith(f"no scan within scan_timeout_s: {NOT_CHECKED}") and "0.75 s older" in older.reason
    assert "0.75 s newer" in intake.check(snapshot(T0 - 750_000_000, np.zeros(3))).reason
    values["scan_timeout_s"] = 1.0
    assert intake.check(snapshot(T0 + 750_000_000, np.zeros(3))).obstacles is not None
    assert "newest frame" in intake.check(snapshot(T0, np.zeros(3), pose_known=False)).reason
    intake.on_scan(one_return(T0 + 10**8, 0.0, 1.0))  # no odometry at this stamp
    assert intake.check(snapshot(T0, np.zeros(3))).reason == f"no odometry pose for the scan: {NOT_CHECKED}"


def test_reports_and_diagnostics_follow_the_plans_and_the_scans():
    intake, values, now = make_intake({T0: np.zeros(3)})
    level, message = intake.health(now[0])
    assert level == DiagnosticStatus.WARN and "no valid scan on 'scan' yet" in message
    intake.on_scan(one_return(T0, 0.0, 1.0))
    assert intake.health(now[0]) is None
    check = intake.check(snapshot(T0, np.zeros(3)))
    note = intake.report(check, SimpleNamespace(unsafe=7))
    assert note.startswith("; obstacles: 7 candidates") and "0.40 m of one of 1 scan returns" in note
    stale = intake.check(snapshot(T0 + 10**9, np.zeros(3)))
    assert intake.report(stale, SimpleNamespace(unsafe=0)) == f"; {stale.reason}"
    level, message = intake.health(now[0])
    assert level == DiagnosticStatus.WARN and message.endswith(stale.reason)
    assert intake.values(now[0])["plans_checked"] == 1 and intake.values(now[0])["plans_unchecked"] == 1
    now[0] = 0.6  # beyond scan_timeout_s since the last valid scan arrived
    assert "for 0.6 s" in intake.health(now[0])[1]

    values["scan_topic"] = ""  # off: no obstacles, nothing reported, nothing in diagnostics
    off = intake.check(snapshot(T0, np.zeros(3)))
    assert (off.obstacles, off.clearance_m, off.reason) == (None, None, "")
    assert intake.report(off, SimpleNamespace(unsafe=0)) == ""
    assert intake.health(now[0]) is None and intake.values(now[0]) == {}

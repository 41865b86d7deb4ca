"""nwm_node's range-scan intake: the newest valid `sensor_msgs/LaserScan`, placed where the robot was when it was
taken, and handed to CEM as obstacles in the robot's frame at the newest history frame.

A scan is taken as mounted at the robot's base (REP-103 `base_scan` coincides with `base_link`): the node has
no TF. Each scan is checked (limits finite, 0 <= range_min < range_max, an increment that steps from angle_min
to angle_max in as many beams as there are ranges, intensities empty or one per range, a usable stamp); a
malformed one is refused and counted by reason, never raised. The odometry pose at the scan's stamp is looked up
on arrival, as it is for camera frames, so both carry the same odometry. At plan time a return p becomes
compose(scan_pose, p) in the odometry frame, then relative to the newest history frame's pose: the frame
`Predictor.plan` checks `obstacles` in. A plan uses the scan only when its stamp lies within scan_timeout_s of
the newest frame's and both poses are known; otherwise it plans unchecked and its result says why.
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import ParameterDescriptor
from sensor_msgs.msg import LaserScan

from nwm_core.data.trajectory import compose_pose, relative_pose
from nwm_core.errors import NwmError
from nwm_core.planning.safety import ScanRejected, scan_returns
from nwm_core.serving.predictor import HistorySnapshot, Plan
from nwm_core.sim.robot import ROBOT_RADIUS
from nwm_ros.parameters import float_range

NOT_CHECKED = "candidates were not checked for obstacles"

# robot_radius + safety_margin = 0.4 m, PlanConfig's default clearance
PARAMETERS = {
    "scan_topic": ("", ParameterDescriptor(description="sensor_msgs/LaserScan topic whose returns plans keep clear "
                                                       "of, taken as mounted at base_frame (no TF); empty = off; set "
                                                       "while unconfigured (read at activate)")),
    "robot_radius": (ROBOT_RADIUS, float_range("radius of the robot's footprint (m) swept along each candidate",
                                               0.0, 5.0)),
    "safety_margin": (0.1, float_range("extra distance (m) a candidate's footprint keeps from every scan return",
                                       0.0, 5.0)),
    "scan_timeout_s": (0.5, float_range("a scan stamped further than this from the newest history frame is not used "
                                        "(the plan says so); diagnostics WARN when no valid scan arrived for this "
                                        "long", 0.01, 60.0)),
}


@dataclass(frozen=True)
class Scan:
    stamp_ns: int
    pose: np.ndarray | None  # (3,) odometry pose at the stamp; None when no odometry lay within 0.5 s
    points: np.ndarray  # (P, 2) returns in the scan's (the robot's) frame
    arrived: float  # monotonic seconds


@dataclass(frozen=True)
class ScanCheck:
    """What one plan gets: obstacles in the newest frame's robot frame, or None and why not."""

    obstacles: np.ndarray | None
    clearance_m: float | None
    reason: str = ""  # why the plan is not checked; "" when it is, or when scans are off


class ScanIntake:
    """Latest valid scan, its rejections, and the obstacles of each plan.

    `param(name)`: the node's parameter values; `pose_at(stamp_ns)`: its odometry pose at a stamp or None;
    `stamp_ns(header, last_ns)`: the node's stamp policy (stamp 0, receive time); `clock()`: monotonic seconds.
    `on_scan` runs in the node's input callback group, beside the odometry it reads.
    """

    def __init__(self, param: Callable[[str], object], pose_at: Callable[[int], np.ndarray | None],
                 stamp_ns: Callable[[object, int | None], int], clock: Callable[[], float], logger):
        self.param, self.pose_at, self.stamp_ns, self.clock, self.logger = param, pose_at, stamp_ns, clock, logger
        self.latest: Scan | None = None
        self.received = 0
        self.rejections: Counter[str] = Counter()
        self.last_rejection = ""
        self.plans = Counter()  # "checked" / "unchecked"
        self.last_unchecked = ""  # why the newest plan was not checked; "" once a checked one follows
        self._lock = threading.Lock()  # counters are read by diagnostics and written by inputs and plans

    @property
    def enabled(self) -> bool:
        return bool(self.param("scan_topic"))

    def on_scan(self, message: LaserScan) -> None:
        self.received += 1
        try:
            latest = self.latest
            stamp_ns = self.stamp_ns(message.header, None if latest is None else latest.stamp_ns)
            points = scan_returns(message)
        except NwmError as error:
            reason = error.reason if isinstance(error, ScanRejected) else "stamp"
            with self._lock:
                self.rejections[reason] += 1
                self.last_rejection = f"{reason}: {error}"
            self.logger.warning(f"rejected scan: {error}", throttle_duration_sec=1.0)
            return
        self.latest = Scan(stamp_ns, self.pose_at(stamp_ns), points, self.clock())

    def check(self, snapshot: HistorySnapshot) -> ScanCheck:
        """The obstacles for a plan over `snapshot`: returns relative to its newest frame's pose."""
        if not self.enabled:
            return ScanCheck(None, None)
        clearance = float(self.param("robot_radius")) + float(self.param("safety_margin"))
        timeout_s, scan = self.param("scan_timeout_s"), self.latest

        def unchecked(reason: str) -> ScanCheck:
            return ScanCheck(None, clearance, reason)

        if scan is None:
            return unchecked(f"no scan within scan_timeout_s: {NOT_CHECKED} (no valid scan on "
                             f"'{self.param('scan_topic')}' yet)")
        offset_s = (snapshot.stamp_ns - scan.stamp_ns) / 1e9
        if abs(offset_s) > timeout_s:
            side = "older" if offset_s > 0 else "newer"
            return unchecked(f"no scan within scan_timeout_s: {NOT_CHECKED} (the newest valid scan is "
                             f"{abs(offset_s):.2f} s {side} than the newest frame; scan_timeout_s={timeout_s:g})")
        if scan.pose is None or not snapshot.pose_known:
            which = "the scan" if scan.pose is None else "the newest frame"
            return unchecked(f"no odometry pose for {which}: {NOT_CHECKED}")
        world = compose_pose(scan.pose, np.pad(scan.points, ((0, 0), (0, 1))))  # (P, 3), odometry frame
        return ScanCheck(relative_pose(snapshot.pose, world)[:, :2], clearance)

    def report(self, check: ScanCheck, plan: Plan) -> str:
        """What the plan's result message adds about obstacles; counted for diagnostics."""
        if not self.enabled:
            return ""
        with self._lock:
            self.plans["unchecked" if check.reason else "checked"] += 1
            self.last_unchecked = check.reason
        if check.reason:
            self.logger.warning(f"plan made without obstacles: {check.reason}", throttle_duration_sec=5.0)
            return f"; {check.reason}"
        return (f"; obstacles: {plan.unsafe} candidates of the last CEM round dropped for coming within "
                f"{check.clearance_m:.2f} m of one of {len(check.obstacles)} scan returns")

    def health(self, now: float) -> tuple[int, str] | None:
        """A WARN for /diagnostics while plans go unchecked, else None (also when scans are off)."""
        if not self.enabled:
            return None
        scan, timeout_s = self.latest, self.param("scan_timeout_s")
        with self._lock:
            rejected = f"; last rejected: {self.last_rejection}" if self.rejections else ""
            last_unchecked = self.last_unchecked
        if scan is None or now - scan.arrived > timeout_s:
            silent = "yet" if scan is None else f"for {now - scan.arrived:.1f} s"
            return DiagnosticStatus.WARN, (f"no valid scan on '{self.param('scan_topic')}' {silent}: plans are "
                                           f"not checked for obstacles{rejected}")
        if last_unchecked:
            return DiagnosticStatus.WARN, f"the last plan was made without obstacles: {last_unchecked}"
        return None

    def values(self, now: float) -> dict[str, object]:
        """Diagnostics key-values (none when scans are off)."""
        if not self.enabled:
            return {}
        scan = self.latest
        with self._lock:
            return {"scans_received": self.received, "scans_rejected": sum(self.rejections.values()),
                    "scan_rejections": ", ".join(f"{k}={v}" for k, v in sorted(self.rejections.items())),
                    "last_scan_rejection": self.last_rejection,
                    "scan_age_s": "nan" if scan is None else f"{now - scan.arrived:.2f}",
                    "plans_checked": self.plans["checked"], "plans_unchecked": self.plans["unchecked"]}

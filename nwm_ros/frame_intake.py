"""nwm_node's camera and odometry intake: stamps, time jumps, the 4 Hz sampler and one history append per frame.

A mixin of `NwmNode` (it reads the node's parameters, counters, arrival windows and predictor): frames of
either transport are decoded only when the sampler keeps them, paired with the odometry pose at their stamp,
and added to the history once; bad frames and odometry are rejected, counted and logged, never raised.
"""

from __future__ import annotations

from nav_msgs.msg import Odometry
from sensor_msgs.msg import CompressedImage, Image

from nwm_core.errors import NwmError
from nwm_core.serving import FrameSampler, OdometryBuffer, StreamCopies
from nwm_ros.conversions import compressed_to_rgb, image_to_rgb, odometry_pose, stamp_to_ns


class FrameIntake:
    def _reset_inputs(self) -> None:
        self.sampler = FrameSampler(rate_hz=self.param("sample_rate_hz"))
        self.odometry = OdometryBuffer()
        self.copies = StreamCopies()
        for window in self.arrivals.values():
            window.clear()

    def _input_stamp(self, header, what: str, last_ns: int | None) -> int:
        """The stamp of an input in ns. Stamp 0 is ROS's "unset": with zero_stamp:=receive_time it becomes the
        receive time; otherwise it counts as a time only as the first message of a stream (a bag or a sim
        starting at t = 0) and is rejected after that (a source that never stamps)."""
        stamp_ns = stamp_to_ns(header.stamp)
        if stamp_ns == 0:
            if self.param("zero_stamp") == "receive_time":
                return self.get_clock().now().nanoseconds
            if last_ns is not None:
                raise NwmError(f"{what} has header.stamp 0 (unset) after stamped input; stamp it at the source, "
                               "or set zero_stamp:=receive_time")
        return stamp_ns

    def _check_time_jump(self, stamp_ns: int, last_ns: int | None, what: str) -> None:
        """A stamp far behind the newest one (bag --loop, sim reset) starts a new history instead of freezing it."""
        threshold_ns = int(self.param("time_jump_threshold_s") * 1e9)
        if last_ns is None or stamp_ns >= last_ns - threshold_ns:
            return
        reason = (f"{what} stamp jumped back {(last_ns - stamp_ns) / 1e9:.3f} s "
                  f"({last_ns / 1e9:.3f} -> {stamp_ns / 1e9:.3f} s, "
                  f"time_jump_threshold_s={self.param('time_jump_threshold_s')})")
        if self.predictor is not None:
            self.predictor.reset()
        self._reset_inputs()
        self.counters["history_resets"] += 1
        self.last_history_reset = reason
        self.get_logger().warning(f"history reset: {reason}")

    def on_image(self, message: Image) -> None:
        self._take_frame(message, "raw", lambda: image_to_rgb(message, self.param("max_image_bytes")))

    def on_compressed_image(self, message: CompressedImage) -> None:
        self._take_frame(message, "compressed", lambda: compressed_to_rgb(message, self.param("max_image_bytes")))

    def _take_frame(self, message, transport: str, decode) -> None:
        """Decode, sample to 4 Hz, pair with odometry, and add to the history once; reject bad frames. With both
        transports, a frame stamped like one just taken from the other is its copy: skipped (`StreamCopies`)."""
        self.counters["images_received"] += 1
        self.arrivals["image"].add(self.monotonic())
        try:  # both camera callbacks and odometry share one exclusive group
            stamp_ns = self._input_stamp(message.header, "image", self.sampler.last_stamp_ns)
            self._check_time_jump(stamp_ns, self.sampler.last_stamp_ns, "image")
            copy = self.copies.is_copy(transport, stamp_ns)
            kept = not copy and self.sampler.offer(stamp_ns)
            self.copies.taken(transport, stamp_ns)
            if not kept:
                self.counters["images_skipped"] += 1
                return
            rgb = decode()
            self.predictor.set_camera_fov(self.camera_intake.fov_for(rgb.shape))  # this stream's own camera
            pose = self.odometry.pose_at(stamp_ns)
            latent = self.predictor.add_frame(rgb, stamp_ns, pose, frame_id=message.header.frame_id)
            self.route_views.add(latent, pose)  # localised on the route being followed, if any
        except NwmError as error:
            self.counters["images_rejected"] += 1
            self.get_logger().warning(f"rejected image: {error}", throttle_duration_sec=1.0)
            return
        self.counters["frames_kept"] += 1
        self.arrivals["kept"].add(self.monotonic())

    def on_odometry(self, message: Odometry) -> None:
        self.counters["odometry_received"] += 1
        try:
            stamp_ns = self._input_stamp(message.header, "odometry", self.odometry.last_stamp_ns)
            base, child = self.param("base_frame").lstrip("/"), message.child_frame_id.lstrip("/")
            if base and child and child != base:
                raise NwmError(f"odometry child_frame_id '{message.child_frame_id}' is not base_frame '{base}' "
                               "(set base_frame, or publish the odometry of the robot's base)")
            if base and not child and not self._warned_child_frame:
                self._warned_child_frame = True
                self.get_logger().warning(f"odometry has no child_frame_id; taking it as base_frame '{base}'")
            self._check_time_jump(stamp_ns, self.odometry.last_stamp_ns, "odometry")
            self.odometry.add(stamp_ns, odometry_pose(message))
            self.odometry_twist = (message.twist.twist.linear.x, message.twist.twist.angular.z)  # in child_frame_id
        except NwmError as error:
            self.counters["odometry_rejected"] += 1
            self.get_logger().warning(f"rejected odometry: {error}", throttle_duration_sec=1.0)
            return
        self.arrivals["odometry"].add(self.monotonic())
        self.odometry_frame = message.header.frame_id or self.odometry_frame

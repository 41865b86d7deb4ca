"""`nwm_route_recorder`: teach a route by driving it; the camera and odometry become a route folder.

It subscribes to what nwm_node reads, with the same names and QoS (`image` and/or `image/compressed`, `odom`,
and the `camera_info` beside the image topic unless `camera_info_topic` names one), pairs and thins the frames
as `nwm route from-bag` does (`nwm_core.route.recording.RouteRecording`: the nearest odometry pose within
0.5 s, a node every `spacing_m` driven or `spacing_deg` turned, the newest frame as the goal) and logs one line
per node. With `scan_topic` set, each node also keeps the `sensor_msgs/LaserScan` stamped nearest its frame
(within 0.5 s): the follower then stops at the final node by scan matching. The folder `out` is written on
`~/save` (std_srvs/Trigger; recording goes on after it) and at shutdown (SIGINT / SIGTERM).

Frames are recorded only once a field of view is known, from a CameraInfo that describes the frames' size or
from `camera_fov_degrees`: a route without its camera could not be followed. Inputs that cannot be used (a
frame that does not decode, a non-finite or backwards odometry pose) are counted and logged, never raised.
"""

from __future__ import annotations

import sys
from collections import Counter

from nav_msgs.msg import Odometry
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, LaserScan
from std_srvs.srv import Trigger

from nwm_core.errors import NwmError
from nwm_core.route.folder import SPACING_DEG, SPACING_M
from nwm_core.route.recording import RouteRecording, checkpoint_representation
from nwm_core.serving import StreamCopies
from nwm_ros.camera_intake import CameraInfoRejected, CameraModel, camera_info_topic, camera_model
from nwm_ros.conversions import compressed_to_rgb, image_to_rgb, odometry_pose, stamp_to_ns
from nwm_ros.executor import run_node
from nwm_ros.node import IMAGE_TOPIC_TYPES, ODOMETRY_QOS, NwmNode
from nwm_ros.parameter_rules import declare_parameters
from nwm_ros.parameters import float_range, int_range, read_only
from nwm_core.planning.safety import ScanRejected, scan_returns

PARAMETERS = {
    "out": ("", read_only("route folder to write (on ~/save and at shutdown); required")),
    "checkpoint": ("", read_only("world-model checkpoint the route is taught for: its representation is recorded "
                                 "and a follower must match it; empty = the embedded default")),
    "spacing_m": (SPACING_M, float_range("a node every this many metres driven", 0.05, 100.0, read_only=True)),
    "spacing_deg": (SPACING_DEG, float_range("or every this many degrees turned", 1.0, 360.0, read_only=True)),
    "image_topic_type": ("both", read_only("camera input: raw (image), compressed (image/compressed) or both")),
    "camera_info_topic": ("", read_only("sensor_msgs/CameraInfo topic giving the camera's field of view; empty = "
                                        "the camera_info sibling of the image topic")),
    "camera_fov_degrees": (0.0, float_range("horizontal field of view (degrees, across the full image width) used "
                                            "while no CameraInfo of the frames' size has arrived; 0 = none (frames "
                                            "wait for a CameraInfo)", 0.0, 179.0)),
    "scan_topic": ("", read_only("sensor_msgs/LaserScan topic recorded with each node (taken as mounted at the "
                                 "robot's base, as nwm_node takes it); empty = no scans")),
    "max_image_bytes": (8 * 1024 * 1024, int_range("largest image (raw or compressed, bytes) accepted", 1024,
                                                   1 << 30, read_only=True)),
}


class RouteRecorderNode(Node):
    def __init__(self, **kwargs):
        super().__init__("nwm_route_recorder", **kwargs)
        problems = declare_parameters(self, PARAMETERS)
        if problems:
            raise NwmError("; ".join(problems.values()))
        self.out = self.param("out")
        if not self.out:
            raise NwmError("nwm_route_recorder needs out:=FOLDER, where the route is written")
        kind = self.param("image_topic_type")
        if kind not in IMAGE_TOPIC_TYPES:
            raise NwmError(f"image_topic_type '{kind}': use one of {', '.join(IMAGE_TOPIC_TYPES)}")
        self.representation = checkpoint_representation(self.param("checkpoint"))
        self.recording = RouteRecording(self.param("spacing_m"), self.param("spacing_deg"))
        self.copies = StreamCopies()
        self.camera: CameraModel | None = None
        self.frame_id = "odom"
        self.rejected: Counter[str] = Counter()  # reason -> inputs refused
        self.saves = 0
        group = MutuallyExclusiveCallbackGroup()  # inputs and ~/save one at a time: the recording needs no lock
        if kind in ("raw", "both"):
            self.create_subscription(Image, "image", self.on_image, qos_profile_sensor_data, callback_group=group)
        if kind in ("compressed", "both"):
            self.create_subscription(CompressedImage, self.compressed_topic(), self.on_compressed_image,
                                     qos_profile_sensor_data, callback_group=group)
        self.create_subscription(Odometry, "odom", self.on_odometry, ODOMETRY_QOS, callback_group=group)
        self.info_topic = camera_info_topic(self.param("camera_info_topic"), self.resolve_topic_name("image"))
        self.create_subscription(CameraInfo, self.info_topic, self.on_camera_info, qos_profile_sensor_data,
                                 callback_group=group)
        if self.param("scan_topic"):
            self.create_subscription(LaserScan, self.param("scan_topic"), self.on_scan, qos_profile_sensor_data,
                                     callback_group=group)
        self.create_service(Trigger, "~/save", self.on_save, callback_group=group)
        self.get_logger().info(f"recording a route into {self.out} for representation '{self.representation}': a "
                               f"node every {self.recording.spacing.spacing_m:g} m or "
                               f"{self.recording.spacing.spacing_deg:g} deg; ~/save or Ctrl-C writes it")

    def param(self, name: str):
        return self.get_parameter(name).value

    compressed_topic = NwmNode.compressed_topic  # the same topic nwm_node reads

    def _stamp_ns(self, header) -> int:
        """The header stamp; an unset one (0) is the receive time."""
        return stamp_to_ns(header.stamp) or self.get_clock().now().nanoseconds

    def _reject(self, reason: str, error: Exception) -> None:
        self.rejected[reason] += 1
        self.get_logger().warning(f"rejected {reason}: {error}", throttle_duration_sec=1.0)

    def on_camera_info(self, message: CameraInfo) -> None:
        try:
            self.camera = camera_model(message)
        except CameraInfoRejected as error:
            self._reject("camera_info", error)

    def fov_degrees(self, size: tuple[int, int] | None) -> float | None:
        """Across the full width of frames of `size` (width, height): the CameraInfo's when it describes that size
        (or no frame has come yet), else `camera_fov_degrees`, else None."""
        camera = self.camera
        if camera is not None and (size is None or (camera.width, camera.height) == tuple(size)):
            return camera.fov_degrees
        fallback = float(self.param("camera_fov_degrees"))
        return fallback if fallback > 0 else None

    def on_odometry(self, message: Odometry) -> None:
        try:
            self.recording.add_odometry(self._stamp_ns(message.header), odometry_pose(message))
        except NwmError as error:
            self._reject("odometry", error)
            return
        self.frame_id = message.header.frame_id or self.frame_id

    def on_scan(self, message: LaserScan) -> None:
        try:
            self.recording.add_scan(self._stamp_ns(message.header), scan_returns(message))
        except ScanRejected as error:
            self._reject("scan", error)

    def on_image(self, message: Image) -> None:
        self._take_frame(message, "raw", lambda: image_to_rgb(message, self.param("max_image_bytes")))

    def on_compressed_image(self, message: CompressedImage) -> None:
        self._take_frame(message, "compressed", lambda: compressed_to_rgb(message, self.param("max_image_bytes")))

    def _take_frame(self, message, transport: str, decode) -> None:
        stamp_ns = self._stamp_ns(message.header)
        copy = self.copies.is_copy(transport, stamp_ns)  # the same frame on the other transport
        self.copies.taken(transport, stamp_ns)
        if copy:
            return
        if self.fov_degrees(self.recording.image_size) is None:
            self.rejected["no_camera"] += 1
            self.get_logger().warning(f"frame not recorded: no CameraInfo of the frames' size on {self.info_topic} "
                                      "and camera_fov_degrees is 0", throttle_duration_sec=5.0)
            return
        try:
            kept = self.recording.add_frame(stamp_ns, decode)
        except NwmError as error:
            self._reject("image", error)
            return
        if kept is None:
            self.get_logger().warning("frame not recorded: no odometry pose within 0.5 s of its stamp",
                                      throttle_duration_sec=5.0)
        elif kept:
            x, y, yaw = self.recording.poses[-1]
            self.get_logger().info(f"node {len(self.recording) - 1}: x={x:.2f} y={y:.2f} yaw={yaw:.2f} rad, "
                                   f"{self.recording.along_m:.1f} m along the route")

    def save(self) -> str:
        """Write the route recorded so far to `out`; what was written, or a NwmError saying why nothing was."""
        fov = self.fov_degrees(self.recording.image_size)
        if fov is None:
            raise NwmError(f"no field of view for {self.recording.image_size} frames: no CameraInfo of their size on "
                           f"{self.info_topic} and camera_fov_degrees is 0")
        route = self.recording.route(fov, self.representation, self.frame_id, self.out)
        route.save(self.out)
        self.saves += 1
        return (f"saved {len(route)} nodes ({route.length_m:.1f} m, {route.camera.width}x{route.camera.height} "
                f"frames at {fov:.1f} deg) to {self.out}")

    def on_save(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        try:
            response.message, response.success = self.save(), True
            self.get_logger().info(response.message)
        except NwmError as error:
            response.message, response.success = str(error), False
            self.get_logger().error(f"route not saved: {error}")
        return response

    def save_at_exit(self) -> None:
        """At shutdown: the route as recorded (again, after a ~/save: the drive may have gone on)."""
        self.on_save(Trigger.Request(), Trigger.Response())


def main(args: list[str] | None = None) -> int:
    """Run nwm_route_recorder until Ctrl-C, then write the route."""
    try:
        return run_node(RouteRecorderNode, args, interrupt=RouteRecorderNode.save_at_exit)
    except NwmError as error:
        print(f"nwm_route_recorder: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv))

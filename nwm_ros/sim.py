"""`nwm_sim` (`nwm sim`): the synthetic world as a robot, so nwm_node can drive in closed loop.

It publishes the rendered camera (`image` and `image/compressed`), `odom` (frame `odom`,
child `base_link`, pose and twist) and a planar range scan `scan` (sensor_msgs/LaserScan from the
camera's ray caster, `nwm_core.sim.scan`, in frame `base_scan`, which coincides with base_link);
it takes `cmd_vel` (geometry_msgs/Twist) or drives the steps of a `~/path` (nav_msgs/Path, e.g.
nwm_node's `~/plan`), and publishes the view at the task's goal pose on `~/goal_image` (latched)
for a follower. Motion is `nwm_core.sim.SimRobot`:
exact unicycle arcs per physics tick, a blocked move stops the robot. With `publish_clock`
every stamp is simulated time and `/clock` is published, so other nodes can use sim time;
without it stamps are the node clock while motion still integrates exactly per tick.

    nwm sim -- --ros-args -p world_seed:=940003 -p publish_clock:=true     # or: nwm_sim --ros-args ...
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CompressedImage, Image, LaserScan

from nwm_core.data.image_codecs import encode_jpeg
from nwm_core.data.splits import NAV_SEED
from nwm_core.data.synth.render import Camera
from nwm_core.errors import NwmError
from nwm_core.sim.follower import PlanFollower, path_actions
from nwm_core.sim.robot import ROBOT_RADIUS, Limits, SimRobot
from nwm_core.sim.scan import ScanConfig, simulated_scan
from nwm_core.sim.tasks import navigation_task
from nwm_ros.conversions import ns_to_stamp, path_poses, planar_odometry, rgb_to_image
from nwm_ros.executor import run_node
from nwm_ros.parameters import float_range, int_range, read_only

LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)  # a late follower still gets the goal


POSE = "(x, y, yaw) in metres and radians; unset = the task drawn for world_seed"
PARAMETERS = {
    "world_seed": (NAV_SEED, int_range(f"synthetic world (and task) seed; nav-eval's held-out worlds start at "
                                       f"{NAV_SEED}", 0, 2**31 - 1, read_only=True)),
    "start_pose": (Parameter.Type.DOUBLE_ARRAY, read_only(f"start pose {POSE}")),
    "goal_pose": (Parameter.Type.DOUBLE_ARRAY, read_only(f"goal pose {POSE}")),
    "min_goal_m": (2.0, float_range("nearest goal the task draw may pick", 0.5, 20.0, read_only=True)),
    "max_goal_m": (6.0, float_range("farthest goal the task draw may pick", 0.5, 20.0, read_only=True)),
    "camera_width": (128, int_range("camera image width (pixels)", 16, 1024, read_only=True)),
    "camera_height": (96, int_range("camera image height (pixels)", 16, 1024, read_only=True)),
    "camera_rate_hz": (10.0, float_range("camera publishing rate in simulated time", 0.5, 60.0, read_only=True)),
    "odom_rate_hz": (20.0, float_range("odometry publishing rate in simulated time", 1.0, 200.0, read_only=True)),
    "scan_rate_hz": (10.0, float_range("scan publishing rate in simulated time", 0.5, 60.0, read_only=True)),
    "scan_beams": (ScanConfig.beams, int_range("scan beams, evenly spaced over the full turn from -pi (behind), "
                                               "counter-clockwise", 4, 4096, read_only=True)),
    "scan_range_min": (ScanConfig.range_min, float_range("nearest valid scan reading (m); nearer reads -inf",
                                                         0.0, 10.0, read_only=True)),
    "scan_range_max": (ScanConfig.range_max, float_range("farthest valid scan reading (m); no wall within it reads "
                                                         "+inf", 0.1, 100.0, read_only=True)),
    "scan_frame_id": ("base_scan", read_only("frame id of the scan; the sensor sits at base_link's origin")),
    "physics_rate_hz": (50.0, float_range("integration steps per second; at least the other rates", 5.0, 1000.0,
                                          read_only=True)),
    "max_linear_speed": (1.0, float_range("cmd_vel linear.x is clipped to +-this (m/s)", 0.0, 5.0, read_only=True)),
    "max_angular_speed": (1.5, float_range("cmd_vel angular.z is clipped to +-this (rad/s)", 0.0, 6.0, read_only=True)),
    "robot_radius": (ROBOT_RADIUS, float_range("collision radius (m)", 0.05, 1.0, read_only=True)),
    "cmd_vel_timeout_s": (0.5, float_range("stop when no cmd_vel came for this long; 0 = hold the last one",
                                           0.0, 10.0)),
    "publish_clock": (False, read_only("stamp in simulated time and publish /clock")),
}


class SimNode(Node):
    def __init__(self, **kwargs):
        super().__init__("nwm_sim", **kwargs)
        for name, (default, descriptor) in PARAMETERS.items():
            self.declare_parameter(name, default, descriptor)
        def p(name):
            return self.get_parameter(name).value
        if p("min_goal_m") > p("max_goal_m"):
            raise NwmError(f"min_goal_m {p('min_goal_m')} is above max_goal_m {p('max_goal_m')}")
        if p("scan_range_min") >= p("scan_range_max"):
            raise NwmError(f"scan_range_min {p('scan_range_min')} must be below scan_range_max {p('scan_range_max')}")
        rates = {name: p(name) for name in ("camera_rate_hz", "odom_rate_hz", "scan_rate_hz")}
        if max(rates.values()) > p("physics_rate_hz"):
            raise NwmError(f"physics_rate_hz {p('physics_rate_hz')} is below {rates}: raise it")
        self.world, self.task = navigation_task(p("world_seed"), p("min_goal_m"), p("max_goal_m"))
        self.goal = self._pose_parameter("goal_pose", self.task.goal)
        self.camera = Camera(width=p("camera_width"), height=p("camera_height"))
        self.robot = SimRobot(self.world, self._pose_parameter("start_pose", self.task.start),
                              Limits(p("max_linear_speed"), p("max_angular_speed")), p("robot_radius"), self.camera)
        self.scan_config = ScanConfig(beams=p("scan_beams"), range_min=p("scan_range_min"),
                                      range_max=p("scan_range_max"))
        self.publish_clock = p("publish_clock")
        self.tick_ns = int(round(1e9 / p("physics_rate_hz")))
        self.periods_ns = {name: int(round(1e9 / rate)) for name, rate in rates.items()}
        self.due_ns = dict.fromkeys(self.periods_ns, 0)
        self.sim_ns = 0
        self.command, self.command_ns = (0.0, 0.0), None  # the last cmd_vel and when (sim time) it came
        self.path_follower = PlanFollower(execute_steps=10_000)  # a path runs to its end

        self.image_publisher = self.create_publisher(Image, "image", qos_profile_sensor_data)
        self.compressed_publisher = self.create_publisher(CompressedImage, "image/compressed", qos_profile_sensor_data)
        self.odom_publisher = self.create_publisher(Odometry, "odom", 50)
        self.scan_publisher = self.create_publisher(LaserScan, "scan", qos_profile_sensor_data)
        self.goal_publisher = self.create_publisher(Image, "~/goal_image", LATCHED)
        self.clock_publisher = self.create_publisher(Clock, "/clock", 10) if self.publish_clock else None
        self.create_subscription(Twist, "cmd_vel", self.on_cmd_vel, 10)
        self.create_subscription(Path, "~/path", self.on_path, 10)
        self.goal_publisher.publish(rgb_to_image(self.robot.renderer.render(self.goal)[0], self.stamp(), "camera"))
        self.timer = self.create_timer(self.tick_ns / 1e9, self.tick)
        self.get_logger().info(f"world {p('world_seed')}: start {np.round(self.robot.pose, 2).tolist()}, goal "
                               f"{np.round(self.goal, 2).tolist()} "
                               f"({np.linalg.norm(self.goal[:2] - self.robot.pose[:2]):.1f} m away)")

    def _pose_parameter(self, name: str, default: np.ndarray) -> np.ndarray:
        """The pose parameter if set (it must be 3 finite numbers), else the task's."""
        value = self.get_parameter_or(name, Parameter(name, Parameter.Type.NOT_SET)).value
        if value is None:
            return np.asarray(default, dtype=np.float64)
        pose = np.asarray(value, dtype=np.float64)
        if pose.shape != (3,) or not np.isfinite(pose).all():
            raise NwmError(f"{name} must be [x, y, yaw] (3 finite numbers), got {list(value)}")
        return pose

    def stamp(self):
        return ns_to_stamp(self.sim_ns) if self.publish_clock else self.get_clock().now().to_msg()

    @property
    def sim_s(self) -> float:
        return self.sim_ns / 1e9

    def on_cmd_vel(self, message: Twist) -> None:
        """A cmd_vel replaces any path being driven."""
        self.command, self.command_ns = (message.linear.x, message.angular.z), self.sim_ns
        self.path_follower.stop()

    def on_path(self, message: Path) -> None:
        """Drive the path's poses in turn, one 0.25 s step each, from wherever the robot is now."""
        try:
            poses = path_poses(message)
        except NwmError as error:
            self.get_logger().warning(f"rejected path: {error}")
            return
        self.path_follower.accept(path_actions(self.robot.pose, poses), self.sim_s)
        self.command_ns = None

    def current_command(self) -> tuple[float, float]:
        timeout_s = self.get_parameter("cmd_vel_timeout_s").value
        if self.command_ns is None:
            return self.path_follower.command(self.sim_s)
        if timeout_s and self.sim_ns - self.command_ns > timeout_s * 1e9:
            return 0.0, 0.0
        return self.command

    def tick(self) -> None:
        """Publish what is due at the current simulated time, then integrate one physics step."""
        stamp = self.stamp()
        if self.clock_publisher is not None:
            self.clock_publisher.publish(Clock(clock=stamp))
        if self.sim_ns >= self.due_ns["odom_rate_hz"]:
            self.due_ns["odom_rate_hz"] += self.periods_ns["odom_rate_hz"]
            self.odom_publisher.publish(planar_odometry(self.robot.pose, self.robot.twist, stamp))
        if self.sim_ns >= self.due_ns["camera_rate_hz"]:
            self.due_ns["camera_rate_hz"] += self.periods_ns["camera_rate_hz"]
            frame = self.robot.render()
            self.image_publisher.publish(rgb_to_image(frame, stamp, "camera"))
            compressed = CompressedImage(format="jpeg", data=encode_jpeg(frame))
            compressed.header.stamp, compressed.header.frame_id = stamp, "camera"
            self.compressed_publisher.publish(compressed)
        if self.sim_ns >= self.due_ns["scan_rate_hz"]:
            self.due_ns["scan_rate_hz"] += self.periods_ns["scan_rate_hz"]
            ranges = simulated_scan(self.world, self.robot.pose, self.scan_config)
            self.scan_publisher.publish(laser_scan(ranges, self.scan_config, stamp, self.get_parameter(
                "scan_frame_id").value, self.periods_ns["scan_rate_hz"] / 1e9))
        if not self.robot.step(*self.current_command(), self.tick_ns / 1e9):
            self.get_logger().warning("blocked: the move would hit a wall; stopped", throttle_duration_sec=1.0)
        self.sim_ns += self.tick_ns


def laser_scan(ranges: np.ndarray, config: ScanConfig, stamp, frame_id: str, scan_time_s: float = 0.0) -> LaserScan:
    """sensor_msgs/LaserScan of `simulated_scan` ranges: all beams at once (time_increment 0), angle_max the
    last beam's angle, as drivers write it (the beam count is (angle_max - angle_min) / angle_increment + 1)."""
    message = LaserScan(angle_min=float(config.angle_min), angle_max=float(config.angles[-1]),
                        angle_increment=float(config.angle_increment), time_increment=0.0,
                        scan_time=float(scan_time_s), range_min=float(config.range_min),
                        range_max=float(config.range_max), ranges=np.asarray(ranges, dtype=np.float32).tolist())
    message.header.stamp, message.header.frame_id = stamp, frame_id
    return message


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("ros_args", nargs=argparse.REMAINDER,
                        help="after --: --ros-args -p world_seed:=N ... (the node's parameters)")


def run(args: argparse.Namespace) -> int:
    return main(args.ros_args)


def main(args: list[str] | None = None) -> int:
    """Run nwm_sim until Ctrl-C."""
    return run_node(SimNode, args)


if __name__ == "__main__":
    sys.exit(main(sys.argv))

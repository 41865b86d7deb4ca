"""Teaching a route in a synthetic world: the oracle drives it while the camera is recorded.

What a person does with a joystick on a real robot (`nwm route record`), done by `OracleSteering` along a
`RouteTask`'s taught path: frames and poses at the camera's 4 Hz, thinned to route nodes by
`route.folder.select_nodes`, each node with the simulated range scan taken with its frame (what a robot with a
lidar records beside its camera). `nwm nav-eval --task route` teaches every route this way before repeating it.
"""

from __future__ import annotations

import numpy as np

from nwm_core.data.synth.render import Camera
from nwm_core.data.synth.world import World
from nwm_core.data.trajectory import STEP_SECONDS
from nwm_core.planning.safety import scan_points
from nwm_core.route.folder import SPACING_DEG, SPACING_M, Route, RouteCamera, select_nodes
from nwm_core.sim.follower import OracleSteering
from nwm_core.sim.robot import Limits, SimRobot
from nwm_core.sim.scan import ScanConfig, simulated_scan
from nwm_core.sim.tasks import RouteTask

CONTROL_DT = 0.05


def simulated_scan_points(world: World, pose: np.ndarray, scan: ScanConfig = ScanConfig()) -> np.ndarray:
    """(P, 2) the returns of the simulated scan at `pose` in the robot's frame, as nwm_node reads `scan`."""
    return scan_points(simulated_scan(world, pose, scan), scan.angle_min, scan.angle_increment, scan.range_min,
                       scan.range_max)


def teach_route(world: World, task: RouteTask, camera: Camera, representation: str, spacing_m: float = SPACING_M,
                spacing_deg: float = SPACING_DEG, time_limit_s: float = 120.0) -> Route:
    """The route the oracle records driving `task`'s taught path (4 Hz frames and scans thinned to nodes)."""
    robot = SimRobot(world, task.teach_start, camera=camera)
    steering = OracleSteering(task.teach_waypoints, task.goal, Limits())
    frames_every = max(1, round(STEP_SECONDS / CONTROL_DT))
    frames, poses, stamps, scans = [], [], [], []
    for tick in range(int(round(time_limit_s / CONTROL_DT))):
        speed, yaw_rate, arrived = steering.command(robot.pose)
        if tick % frames_every == 0 or arrived:
            frames.append(robot.render())
            poses.append(robot.pose.copy())
            stamps.append(int(round(robot.time_s * 1e9)))
            scans.append(simulated_scan_points(world, robot.pose))
        if arrived:
            break
        robot.step(speed, yaw_rate, CONTROL_DT)
    keep = select_nodes(np.array(poses), spacing_m, spacing_deg)
    return Route(np.stack(frames)[keep], np.array(poses)[keep], np.array(stamps, dtype=np.int64)[keep],
                 RouteCamera(camera.width, camera.height, camera.fov_degrees), representation, spacing_m, spacing_deg,
                 frame_id="map", scans=[scans[i] for i in keep])

"""`nwm navigate`: nwm_node, nwm_sim and nwm_follower in one process, driving to a goal image.

    nwm navigate --seed 940003                 # a held-out nav-eval world, the embedded model
    nwm navigate --seed 940003 --time-limit 90 --candidates 60 --out out/navigate
    nwm navigate --seed 950031 --scan --goal-score learned   # around a corner, kept clear of the scan's returns

The three are ordinary nodes on one ServingExecutor over real DDS (loopback only), with the
names they have when run as three processes: the follower's defaults point at nwm_node's
action and service and nwm_sim's goal image; the sim and nwm_node share `image` and `odom`. It prints
the distance to the goal every few seconds, stops on arrival or at the time limit, and
draws the episode like `nwm nav-eval` does (real time here, so planning latency counts).
With `--scan` nwm_node subscribes to the sim's `scan` (its `scan_topic`) and drops candidates that
sweep into a return; `--goal-score` sets nwm_node's and the follower's `goal_score` together, so
planning and arrival read one score.
"""

from __future__ import annotations

import argparse
import os
import threading
import time
from pathlib import Path

import numpy as np

from nwm_core.data.splits import NAV_SEED
from nwm_core.data.trajectory import STEP_SECONDS
from nwm_core.planning.cem import GOAL_SCORES, PlanConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=NAV_SEED, help="world and task seed (nav-eval's are NAV_SEED on)")
    parser.add_argument("--checkpoint", default="", help="world-model checkpoint (default: the embedded model)")
    parser.add_argument("--time-limit", type=float, default=60.0, help="seconds of driving before giving up")
    parser.add_argument("--replan-period", type=float, default=1.0, help="seconds between plan requests")
    parser.add_argument("--execute-steps", type=int, default=4, help="0.25 s plan steps executed per plan")
    parser.add_argument("--candidates", type=int, default=0, help="CEM candidates (0 = nwm_node's default)")
    parser.add_argument("--goal-score", choices=GOAL_SCORES, default=PlanConfig().goal_score,
                        help="nwm_node's and nwm_follower's goal_score: the pooled cosine or the learned goal "
                             "distance (metres to go)")
    parser.add_argument("--scan", action="store_true",
                        help="nwm_node plans clear of the sim's LaserScan (scan_topic:=scan); off: no obstacle check")
    parser.add_argument("--stop-threshold", type=float, default=0.0,
                        help="arrive when the view's goal score is at most this (nav-eval's rule; 0 = the score's "
                             "calibrated threshold, 0.04 for cosine, the goal distance's arrival_m; -1 = never)")
    parser.add_argument("--success-m", type=float, default=0.5)
    parser.add_argument("--success-deg", type=float, default=30.0)
    parser.add_argument("--out", type=Path, default=Path("out/navigate"), help="folder for the episode picture")
    parser.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", 43)))


class Navigation:
    """The three nodes in one rclpy context on one executor thread; `close()` tears them down.

    `goal_score`: nwm_node's and the follower's `goal_score` (None: their default). `scan`: nwm_node's
    `scan_topic` is the sim's `scan`. `node_parameters` override nwm_node's others (e.g. `safety_margin`).
    The sim's robot (`self.sim.robot`) counts its collisions.
    """

    def __init__(self, context, seed: int, checkpoint: str = "", follower_parameters: dict | None = None,
                 sim_parameters: dict | None = None, node_parameters: dict | None = None,
                 goal_score: str | None = None, scan: bool = False):
        from rclpy.lifecycle import TransitionCallbackReturn
        from rclpy.parameter import Parameter

        from nwm_core.errors import NwmError
        from nwm_ros.executor import ServingExecutor
        from nwm_ros.follower import FollowerNode
        from nwm_ros.node import NwmNode
        from nwm_ros.sim import SimNode

        def overrides(values):
            return [Parameter(k, value=v) for k, v in (values or {}).items()]
        score = {} if goal_score is None else {"goal_score": goal_score}
        self.executor = ServingExecutor(context=context)
        self.nodes, self.follower, self.thread = [], None, None
        try:
            self.sim = SimNode(context=context,
                               parameter_overrides=overrides({"world_seed": seed, **(sim_parameters or {})}))
            self.nodes.append(self.sim)
            self.model = NwmNode(context=context, parameter_overrides=overrides(
                {"checkpoint": checkpoint, "image_topic_type": "raw", "scan_topic": "scan" if scan else "",
                 **score, **(node_parameters or {})}))
            self.nodes.append(self.model)
            self.follower = FollowerNode(context=context, parameter_overrides=overrides(  # nwm_node's encoder
                {"checkpoint": checkpoint, **score, **(follower_parameters or {})}))  # scores the view
            self.nodes.append(self.follower)
            for node in self.nodes:
                self.executor.add_node(node)
            if self.model.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise NwmError("nwm_node failed to configure; see the error above")
            self.model.trigger_activate()
        except BaseException:
            self.close()
            raise
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def close(self) -> None:
        if self.follower is not None:
            self.follower.halt()  # a request still computing in nwm_node must finish before the nodes go
        self.executor.shutdown(timeout_sec=2.0)
        if self.thread is not None:
            self.thread.join(timeout=5.0)
        for node in self.nodes:
            node.destroy_node()


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from rclpy.context import Context

    from nwm_core.checkpoint import read_checkpoint
    from nwm_core.sim.pictures import plot_episode
    from nwm_core.sim.tasks import pose_error
    from nwm_core.trained_model import DEFAULT_CHECKPOINT

    read_checkpoint(args.checkpoint or DEFAULT_CHECKPOINT)  # a bad checkpoint is one clear line, before ROS starts
    context = Context()
    rclpy.init(context=context, domain_id=args.domain_id)
    follower = {"replan_period_s": args.replan_period, "execute_steps": args.execute_steps,
                "num_candidates": args.candidates, "stop_threshold": args.stop_threshold}
    try:
        navigation = Navigation(context, args.seed, args.checkpoint, follower, goal_score=args.goal_score,
                                scan=args.scan)
        sim, task = navigation.sim, navigation.sim.task
        print(f"nwm navigate: world {args.seed}, goal {task.shortest_m:.1f} m away "
              f"({'in view' if task.in_view else 'around a corner'}); goal score {args.goal_score}, arrival at "
              f"{args.stop_threshold or navigation.follower.default_threshold:g}, scan {'on' if args.scan else 'off'}; "
              f"{navigation.model.predictor.describe()}", flush=True)
        poses, reached_s, started = [], None, time.monotonic()
        tick = threading.Event()
        try:
            while sim.sim_s < args.time_limit and not navigation.follower.arrived:
                tick.wait(STEP_SECONDS)  # the executor thread drives; this thread only watches
                pose = sim.robot.pose.copy()
                poses.append(pose)
                metres, degrees = pose_error(pose, sim.goal)
                if reached_s is None and metres <= args.success_m and degrees <= args.success_deg:
                    reached_s = sim.sim_s
                if len(poses) % 12 == 0:
                    print(f"  t={sim.sim_s:5.1f} s  {metres:4.2f} m / {degrees:3.0f}° from the goal, "
                          f"{navigation.follower.plans} plans, {sim.robot.collisions} collisions", flush=True)
        finally:
            navigation.close()
        metres, degrees = pose_error(sim.robot.pose, sim.goal)
        success = metres <= args.success_m and degrees <= args.success_deg
        record = {"method": "cem", "poses": np.array(poses).tolist(), "success": success, "final_m": metres}
        picture = plot_episode(args.out / f"navigate_{args.seed}.png", sim.world, task, {"cem": record}, sim.camera)
        outcome = "arrived" if navigation.follower.arrived else "time limit"
        print(f"nwm navigate: {outcome} after {sim.sim_s:.1f} s ({time.monotonic() - started:.0f} s wall): "
              f"{metres:.2f} m and {degrees:.0f}° from the goal, {'success' if success else 'no success'}; "
              f"reached {'never' if reached_s is None else f'at {reached_s:.1f} s'}; "
              f"driven {sim.robot.distance_m:.1f} m, "
              f"{sim.robot.collisions} collisions, {navigation.follower.plans} plans. Picture: {picture}")
    finally:
        context.try_shutdown()
    return 0

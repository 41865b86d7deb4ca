"""`nwm demo`: the whole product in one run, on the embedded default model.

It starts `nwm_node` in-process, replays the sample bag into it over real DDS (loopback
only), then asks it what the camera would see for a batch of candidate actions, and plans
toward a goal frame from later in the bag. It writes three pictures and prints latencies.
"""

from __future__ import annotations

import argparse
import os
import threading
import time
from pathlib import Path

import numpy as np

from nwm_core.checkpoint import read_checkpoint
from nwm_core.data.sources import read_trajectory
from nwm_core.data.trajectory import STEP_SECONDS, relative_pose
from nwm_core.trained_model import DEFAULT_CHECKPOINT

SAMPLE_BAG = Path(__file__).resolve().parents[1] / "bags" / "sample_synthetic"
BAG_IMAGE_TOPIC = "/image_raw/compressed"  # the SCAND layout the synthetic bag is written in


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bag", type=Path, default=SAMPLE_BAG, help="rosbag2 to replay (default: the sample bag)")
    parser.add_argument("--checkpoint", default="", help="world-model checkpoint (default: the embedded model)")
    parser.add_argument("--history-steps", type=int, default=24, help="bag steps (0.25 s) replayed before asking")
    parser.add_argument("--goal-steps", type=int, default=8, help="the goal frame is this many steps later (8 = 2 s)")
    parser.add_argument("--candidates", type=int, default=120, help="candidate batch size for predict_futures")
    parser.add_argument("--rate", type=float, default=4.0, help="bag playback speed factor")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="folder for the pictures")
    parser.add_argument("--eager", action="store_true",
                        help="serve eagerly: no compile at start-up (starts sooner, answers slower)")
    parser.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", 42)))


def candidate_actions(truth: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """(count, S, 3): the true steps first, then straight / left / right / stop, then random spreads.

    Left and right turn 0.1 rad a step (46 degrees over 2 s): enough to see the view swing
    the right way while about half of the current view stays in sight.
    """
    steps = len(truth)
    forward = max(float(np.linalg.norm(truth[:, :2], axis=1).mean()), 0.05)
    named = [truth,
             np.tile([forward, 0.0, 0.0], (steps, 1)),
             np.tile([forward, 0.0, 0.1], (steps, 1)),
             np.tile([forward, 0.0, -0.1], (steps, 1)),
             np.zeros((steps, 3))]
    rng = np.random.default_rng(seed)
    spread = [np.tile(rng.normal([forward, 0.0, 0.0], [0.5 * forward, 0.02, 0.2]), (steps, 1))
              for _ in range(max(0, count - 5))]
    return np.stack((named + spread)[:count]).astype(np.float32)


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from rclpy.action import ActionClient
    from rclpy.context import Context
    from rclpy.lifecycle import TransitionCallbackReturn
    from rclpy.parameter import Parameter

    from nwm_core.errors import NwmError
    from nwm_core.serving.memory import retain_freed_memory
    from nwm_msgs.action import PlanTrajectory
    from nwm_msgs.srv import PredictFutures
    from nwm_ros.conversions import array_to_action_sequence, image_to_rgb, rgb_to_image
    from nwm_ros.executor import ServingExecutor
    from nwm_ros.demo_pictures import save_candidates, save_history, save_plan
    from nwm_ros.node import PLANNER_CANDIDATES, NwmNode
    from nwm_ros.replay import BagPlayer

    started = time.perf_counter()
    read_checkpoint(args.checkpoint or DEFAULT_CHECKPOINT)  # a bad checkpoint is one clear line, before ROS starts
    trajectory = read_trajectory(args.bag)
    now, goal_step = args.history_steps - 1, args.history_steps - 1 + args.goal_steps
    if goal_step >= len(trajectory):
        raise NwmError(f"{args.bag} has {len(trajectory)} steps; --history-steps + --goal-steps must fit")
    true_steps = relative_pose(trajectory.poses[now:goal_step], trajectory.poses[now + 1 : goal_step + 1])
    actions = candidate_actions(true_steps, args.candidates)

    retain_freed_memory()  # as nwm_node's own process does (executor.run_node)
    context = Context()
    rclpy.init(context=context, domain_id=args.domain_id)
    # the node compiles what the demo asks for: the planner's candidates and its predict_futures batch
    compiled = [0] if args.eager else list(dict.fromkeys([PLANNER_CANDIDATES, args.candidates]))
    node = NwmNode(context=context, parameter_overrides=[Parameter("checkpoint", value=args.checkpoint),
                                                         Parameter("compile_candidates", value=compiled)])
    client = rclpy.create_node("nwm_demo_client", context=context)
    executor = ServingExecutor(context=context)
    executor.add_node(node)
    executor.add_node(client)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise NwmError("nwm_node failed to configure; see the error above")
        node.trigger_activate()
        background = node.predictor.background_compile
        if background is not None and not background.wait(background.counts, 300.0):  # time steady serving
            print(f"nwm demo: still compiling after 300 s ({background.describe()}); timing eager requests")
        print(f"nwm demo: node up with {node.predictor.describe()}")

        player = BagPlayer(client, args.bag, args.rate, {BAG_IMAGE_TOPIC: "/image/compressed"})
        replay_started = time.perf_counter()
        player.play(until_ns=int(now * STEP_SECONDS * 1e9) + 1)
        replay_s = time.perf_counter() - replay_started
        deadline = time.monotonic() + 10
        while node.counters["frames_kept"] < args.history_steps and time.monotonic() < deadline:
            threading.Event().wait(0.05)  # the executor thread drains the last messages
        print(f"nwm demo: replayed {args.history_steps} steps ({player.published} messages) in {replay_s:.1f} s; "
              f"{node.counters['frames_kept']} frames entered the history")

        service = client.create_client(PredictFutures, "/nwm_node/predict_futures")
        service.wait_for_service(timeout_sec=10)
        goal_image = rgb_to_image(trajectory.frames[goal_step], node.get_clock().now().to_msg(), "camera")
        request = PredictFutures.Request(candidates=[array_to_action_sequence(a) for a in actions],
                                         mode=PredictFutures.Request.MODE_DIRECT, return_frames=True, goal=goal_image)
        call_started = time.perf_counter()
        response = wait(service.call_async(request))
        predict_round_trip = (time.perf_counter() - call_started) * 1e3
        if not response.success:
            raise NwmError(f"predict_futures failed: {response.message}")

        action = ActionClient(client, PlanTrajectory, "/nwm_node/plan_trajectory")
        action.wait_for_server(timeout_sec=10)
        plan_started = time.perf_counter()
        handle = wait(action.send_goal_async(PlanTrajectory.Goal(goal_image=goal_image)))
        plan = wait(handle.get_result_async()).result
        plan_round_trip = (time.perf_counter() - plan_started) * 1e3
        if not plan.success:
            raise NwmError(f"plan_trajectory failed: {plan.message}")

        args.out.mkdir(parents=True, exist_ok=True)
        frames = [image_to_rgb(f, 1 << 30) for f in response.frames]
        history = save_history(args.out / "history.png", trajectory.frames[now - 7 : now + 1])
        candidates = save_candidates(args.out / "candidates.png", frames[:8], np.asarray(response.scores[:8]),
                                     ["true action", "straight", "left", "right", "stop"], trajectory.frames[goal_step])
        planned = np.array([(p.pose.position.x, p.pose.position.y) for p in plan.path.poses])
        path_png = save_plan(args.out / "plan.png", trajectory.poses[now - 7 : now + 1, :2],
                             trajectory.poses[now + 1 : goal_step + 1, :2], planned,
                             image_to_rgb(plan.predicted_goal, 1 << 30), trajectory.frames[goal_step])
        best = int(np.argmin(response.scores))
        print(f"nwm demo: predict_futures, {len(actions)} candidates -> {len(response.frames)} frames: "
              f"round trip {predict_round_trip:.0f} ms, model {response.compute_ms:.0f} ms; "
              f"best score {response.scores[best]:.3f} (candidate {best}), true action {response.scores[0]:.3f}")
        end_error = float(np.linalg.norm(planned[-1] - trajectory.poses[goal_step, :2]))
        print(f"nwm demo: plan_trajectory -> {len(plan.path.poses)} poses, score {plan.score:.3f}, "
              f"round trip {plan_round_trip:.0f} ms; plan ends {end_error:.2f} m from the true 2 s position")
        print(f"nwm demo: done in {time.perf_counter() - started:.0f} s. Pictures: {history}, {candidates}, {path_png}")
    finally:
        executor.shutdown(timeout_sec=2.0)
        client.destroy_node()
        node.destroy_node()
        context.try_shutdown()
    return 0


def wait(future, timeout_s: float = 300.0):
    """The result of a future that the background executor completes."""
    done = threading.Event()
    future.add_done_callback(lambda _: done.set())
    if not done.wait(timeout_s):
        raise TimeoutError(f"no answer from nwm_node within {timeout_s:.0f} s")
    return future.result()

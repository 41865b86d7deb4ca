"""`nwm bench node`: the round trips a ROS client sees, split into their parts.

nwm_node (its defaults, the embedded model unless --checkpoint) runs in this process beside a client node
on one `ServingExecutor`, while a camera thread publishes frames and odometry at 30 Hz throughout. After
the history fills, the client times the first predict_futures (120 candidates with frames and a goal) and
the first plan_trajectory after activation, then, once the node's background compile has finished (the steady
state), --rounds rounds of every request kind, alternating so that
machine noise hits them alike: predict_futures with and without frames for each --counts, score_paths of
32 paths and plan_trajectory, each toward one goal image as a re-planning robot sends it.

Each round trip is split by timers around the node's own functions, on the thread serving the request:
request conversion (candidates, paths and goal image to arrays), goal encoding, the model, decoding the
predicted frames, building the reply's messages, and transport (the rest: DDS, serialisation, executor
hand-off). `--during-compile` also times a predict of an uncompiled count while the node compiles in the
background, against the same request with compiling off.

The file runs as a script too (`python nwm_ros/bench_node.py --json out.json` with another tree first on
PYTHONPATH): it only wraps what exists, so it measures an older nwm_node the same way.
"""

from __future__ import annotations

import argparse
import json
import os
import threading
import time
from collections import defaultdict
from contextlib import contextmanager
from pathlib import Path

import numpy as np

TIMEOUT_S = 300.0
START_NS = 10**9 * 100
FIRST = "predict 120 + frames"  # the demo's request, and the kind reported first-after-activation
PARTS = ("conversion", "goal_encode", "model", "decode", "message", "transport")


def add_arguments(parser) -> None:
    parser.add_argument("--checkpoint", default="", help="world-model checkpoint (default: the embedded model)")
    parser.add_argument("--counts", type=int, nargs="+", default=[1, 8, 32, 120], help="predict_futures sizes")
    parser.add_argument("--rounds", type=int, default=7, help="rounds of every request kind after the first calls")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's default)")
    parser.add_argument("--during-compile", action="store_true",
                        help="also time a predict of 8 while the node compiles, against compiling off")
    parser.add_argument("--node-parameters", nargs="*", default=[], metavar="NAME:=VALUE",
                        help="nwm_node parameters (YAML values), e.g. compile_candidates:=[0]")
    parser.add_argument("--domain-id", type=int, default=92)
    parser.add_argument("--label", default="", help="a name for this tree in the report")
    parser.add_argument("--json", type=Path, help="also write the figures here")


class Parts:
    """Seconds spent in named parts, per request, on the thread that serves it."""

    def __init__(self):
        self._local = threading.local()

    @contextmanager
    def request(self):
        parts = self._local.parts = defaultdict(float)
        try:
            yield parts
        finally:
            self._local.parts = None

    def timed(self, name: str, function):
        """`function`, adding its seconds to `name` when it runs inside a request on this thread."""
        def wrapper(*args, **kwargs):
            parts = getattr(self._local, "parts", None)
            if parts is None:
                return function(*args, **kwargs)
            started = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                parts[name] += time.perf_counter() - started
        return wrapper

    def handler(self, function, sink: list):
        """A service or action callback whose parts and own seconds are appended to `sink`."""
        def wrapper(*args, **kwargs):
            with self.request() as parts:
                started = time.perf_counter()
                try:
                    return function(*args, **kwargs)
                finally:
                    sink.append({**parts, "handler": time.perf_counter() - started})
        return wrapper


@contextmanager
def instrumented(parts: Parts, sink: list):
    """nwm_node's functions wrapped with `parts` timers (on the classes, so before a node exists), and put
    back as they were afterwards."""
    import importlib

    from nwm_core.representation.base import Representation
    from nwm_core.serving import Predictor
    from nwm_ros import node as node_module

    # the tree as issue 40 was filed had no encode_goal, and converted requests in node.py itself
    goal = "encode_goal" if hasattr(Predictor, "encode_goal") else "encode"
    services = importlib.import_module("nwm_ros.services" if hasattr(node_module, "PredictionServices")
                                       else "nwm_ros.node")
    wraps = [*((services, name, "conversion") for name in ("candidates_to_array", "path_poses", "resample_path")),
             (node_module.NwmNode, "_decode_goal", "conversion"), (node_module.NwmNode, "_predicted_frame", "message"),
             *((Predictor, name, f"predictor_{name}") for name in ("predict", "predict_paths", "plan")),
             (Predictor, goal, "goal_encode"), (Representation, "decode", "decode")]
    handlers = [(node_module.NwmNode, name) for name in ("on_predict_futures", "on_score_paths", "on_plan")]
    # what each owner itself held (None: inherited from a mixin), to put back or remove afterwards
    originals = [(owner, name, vars(owner).get(name)) for owner, name, *_ in (*wraps, *handlers)]
    try:
        for owner, name, part in wraps:
            setattr(owner, name, parts.timed(part, getattr(owner, name)))
        for owner, name in handlers:
            setattr(owner, name, parts.handler(getattr(owner, name), sink))
        yield
    finally:
        for owner, name, original in reversed(originals):
            if original is None:
                delattr(owner, name)
            else:
                setattr(owner, name, original)


def split(round_trip_s: float, served: dict) -> dict:
    """A round trip's parts in ms: the model is the predictor's time less its goal encoding and decoding."""
    # a predict_paths call runs predict inside it: count the outer call once
    predictor = served["predictor_predict_paths"] if "predictor_predict_paths" in served else \
        sum(v for k, v in served.items() if k.startswith("predictor_"))
    model = predictor - served.get("goal_encode", 0.0) - served.get("decode", 0.0)
    parts = {"conversion": served.get("conversion", 0.0), "goal_encode": served.get("goal_encode", 0.0),
             "model": model, "decode": served.get("decode", 0.0), "message": served.get("message", 0.0),
             "transport": round_trip_s - served["handler"]}
    return {name: seconds * 1e3 for name, seconds in parts.items()} | {"round_trip": round_trip_s * 1e3}


class Camera30Hz:
    """Frames and odometry at 30 Hz from a thread of the client, the robot driving 0.3 m/s along x."""

    def __init__(self, client, frames: np.ndarray):
        from nav_msgs.msg import Odometry
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import Image

        self.images = client.create_publisher(Image, "image", qos_profile_sensor_data)
        self.odometry = client.create_publisher(Odometry, "odom", 50)
        self.frames, self._stop, self.sent = frames, threading.Event(), 0
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        from nwm_ros.conversions import ns_to_stamp, planar_odometry, rgb_to_image

        started = time.perf_counter()
        while not self._stop.is_set():
            stamp_ns = START_NS + int(self.sent / 30 * 1e9)
            stamp = ns_to_stamp(stamp_ns)
            self.odometry.publish(planar_odometry(np.array([0.01 * self.sent, 0.0, 0.0]), np.array([0.3, 0.0]), stamp))
            self.images.publish(rgb_to_image(self.frames[self.sent % len(self.frames)], stamp, "camera"))
            self.sent += 1
            time.sleep(max(0.0, started + self.sent / 30 - time.perf_counter()))

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5.0)


def parse_parameters(items: list[str]):
    import yaml
    from rclpy.parameter import Parameter

    parameters = []
    for item in items:
        name, _, value = item.partition(":=")
        parameters.append(Parameter(name, value=yaml.safe_load(value)))
    return parameters


class Session:
    """One nwm_node and its client, spinning, with the camera streaming; requests go through `call`."""

    def __init__(self, args, overrides, sink):
        import rclpy
        from rclpy.context import Context
        from rclpy.lifecycle import TransitionCallbackReturn
        from rclpy.parameter import Parameter

        from nwm_ros.executor import ServingExecutor
        from nwm_ros.node import NwmNode

        self.context = Context()
        rclpy.init(context=self.context, domain_id=args.domain_id)
        self.executor = ServingExecutor(context=self.context)
        self.sink = sink
        started = time.perf_counter()
        self.node = NwmNode(context=self.context, parameter_overrides=[
            Parameter("checkpoint", value=args.checkpoint), Parameter("autostart", value=False), *overrides])
        self.client = rclpy.create_node("bench_node_client", context=self.context)
        for node in (self.node, self.client):
            self.executor.add_node(node)
        self._spinner = threading.Thread(target=self.executor.spin, daemon=True)
        self._spinner.start()
        if self.node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise SystemExit("nwm_node did not configure; see its log")
        self.configure_s = time.perf_counter() - started
        started = time.perf_counter()
        if self.node.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            raise SystemExit("nwm_node did not activate; see its log")
        self.activated_at = time.perf_counter()
        self.activate_s = self.activated_at - started

    def wait_for_history(self, frames: int) -> None:
        deadline = time.monotonic() + TIMEOUT_S
        while (self.node.predictor.history_length < frames) and time.monotonic() < deadline:
            time.sleep(0.01)
        if self.node.predictor.history_length < frames:
            raise SystemExit(f"only {self.node.predictor.history_length} of {frames} frames entered the history")

    def wait_for_compile(self) -> float | None:
        """Seconds from activation until the node's background compile finished (None: it compiles nothing)."""
        background = getattr(self.node.predictor, "background_compile", None)
        if background is None:
            return None
        if not background.wait(background.counts, TIMEOUT_S):
            raise SystemExit(f"the background compile did not finish in {TIMEOUT_S:.0f} s: {background.describe()}")
        return time.perf_counter() - self.activated_at

    def call(self, request) -> dict:
        """One round trip of `request` (a service request, or a plan goal), split into parts."""
        done = threading.Event()
        started = time.perf_counter()
        kind, message = request
        if kind == "plan":
            handle_future = self.plan.send_goal_async(message)
            handle_future.add_done_callback(lambda _: done.set())
            done.wait(TIMEOUT_S)
            handle = handle_future.result()
            if handle is None or not handle.accepted:
                raise SystemExit("the plan goal was not accepted")
            done.clear()
            result_future = handle.get_result_async()
            result_future.add_done_callback(lambda _: done.set())
            done.wait(TIMEOUT_S)
            response = result_future.result().result
        else:
            future = self.services[kind].call_async(message)
            future.add_done_callback(lambda _: done.set())
            done.wait(TIMEOUT_S)
            response = future.result()
        round_trip = time.perf_counter() - started
        if response is None or not response.success:
            raise SystemExit(f"{kind} failed: {'timeout' if response is None else response.message}")
        return split(round_trip, self.sink[-1])

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self.client.destroy_node()
        self.node.destroy_node()
        self.context.try_shutdown()


def requests(session, counts: list[int], goal_rgb: np.ndarray) -> dict:
    """name -> (kind, message): each predict size with and without frames, score_paths of 32, the plan."""
    from rclpy.action import ActionClient

    from nwm_core.data.trajectory import arc_action
    from nwm_msgs.action import PlanTrajectory
    from nwm_msgs.srv import PredictFutures, ScorePaths
    from nwm_ros.conversions import array_to_action_sequence, ns_to_stamp, poses_to_path, rgb_to_image

    goal = rgb_to_image(goal_rgb, ns_to_stamp(0), "camera")
    session.services = {"predict": session.client.create_client(PredictFutures, "/nwm_node/predict_futures"),
                        "score_paths": session.client.create_client(ScorePaths, "/nwm_node/score_paths")}
    session.plan = ActionClient(session.client, PlanTrajectory, "/nwm_node/plan_trajectory")
    for service in session.services.values():
        if not service.wait_for_service(timeout_sec=30.0):
            raise SystemExit("nwm_node's services did not appear")
    if not session.plan.wait_for_server(timeout_sec=30.0):
        raise SystemExit("nwm_node's plan action did not appear")

    def candidates(n: int):
        yaw_rates = np.linspace(-0.5, 0.5, n)
        return [array_to_action_sequence(np.diff(arc_action(0.3, w, np.arange(9) * 0.25), axis=0))
                for w in yaw_rates]

    made = {}
    for n in sorted({*counts, 120}):  # 120 with frames is the first call timed
        for frames in (True, False):
            made[f"predict {n}{' + frames' if frames else ''}"] = (
                "predict", PredictFutures.Request(candidates=candidates(n), goal=goal, return_frames=frames))
    paths = [poses_to_path(np.array([[0.0, 0.0, 0.0], [0.3 * np.cos(a), 0.3 * np.sin(a), a]]), ns_to_stamp(0),
                           "base_link", step_ns=0) for a in np.linspace(-0.6, 0.6, 32)]  # in the robot's frame
    made["score_paths 32"] = ("score_paths", ScorePaths.Request(paths=paths, goal=goal, speed=0.3))
    made["plan"] = ("plan", PlanTrajectory.Goal(goal_image=goal))
    return made


def summary(samples: list[dict]) -> dict:
    return {part: {"median": float(np.median([s[part] for s in samples])),
                   "p95": float(np.percentile([s[part] for s in samples], 95))}
            for part in (*PARTS, "round_trip")}


def run(args) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    sink: list = []
    with instrumented(Parts(), sink):
        return measure(args, sink)


def measure(args, sink: list) -> int:
    import torch

    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (8, 96, 128, 3), dtype=np.uint8)
    goal_rgb = rng.integers(0, 256, (96, 128, 3), dtype=np.uint8)
    report = {"label": args.label, "cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(),
              "load_average_start": os.getloadavg()[0], "node_parameters": args.node_parameters}
    session = Session(args, parse_parameters(args.node_parameters), sink)
    try:
        report |= {"configure_s": session.configure_s, "activate_s": session.activate_s,
                   "model": session.node.predictor.describe()}
        with Camera30Hz(session.client, frames):
            session.wait_for_history(session.node.predictor.history_frames)
            made = requests(session, args.counts, goal_rgb)
            first = {name: session.call(made[name]) for name in (FIRST, "plan")}
            print(f"first after activation: {FIRST} {first[FIRST]['round_trip']:.0f} ms, "
                  f"plan {first['plan']['round_trip']:.0f} ms")
            report["compiled_after_s"] = session.wait_for_compile()  # steady state: every count compiled
            rounds = defaultdict(list)
            for round_ in range(args.rounds):
                for name, request in made.items():
                    rounds[name].append(session.call(request))
                print(f"  round {round_ + 1}/{args.rounds}: " + ", ".join(
                    f"{name} {rounds[name][-1]['round_trip']:.0f}" for name in (FIRST, "plan")) + " ms")
            report["compile"] = getattr(session.node.predictor, "background_compile", None)
            report["compile"] = report["compile"].describe() if report["compile"] else "off"
    finally:
        session.close()
    report["first"] = first
    report["steady"] = {name: summary(samples) for name, samples in rounds.items()}
    report["first_over_steady"] = {name: first[name]["round_trip"] / report["steady"][name]["round_trip"]["median"]
                                   for name in first}
    if args.during_compile:
        report["during_compile"] = during_compile(args, sink, frames, goal_rgb)
    report["load_average_end"] = os.getloadavg()[0]
    print(markdown(report))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def during_compile(args, sink: list, frames: np.ndarray, goal_rgb: np.ndarray) -> dict:
    """A predict of 8 candidates with frames: eager with compiling off, then while the node compiles 120 in the
    background (compile_wait_s 0), alternating nodes is impossible (one process, one model), so eager first."""
    from rclpy.parameter import Parameter

    timed = {}
    for name, overrides in (("eager", [Parameter("compile_candidates", value=[0])]),
                            ("during compile", [Parameter("compile_candidates", value=[120, 8]),
                                                Parameter("compile_wait_s", value=0.0)])):
        session = Session(args, overrides, sink)
        try:
            with Camera30Hz(session.client, frames):
                session.wait_for_history(session.node.predictor.history_frames)
                request = requests(session, [8], goal_rgb)["predict 8 + frames"]
                background = session.node.predictor.background_compile
                samples = []
                while len(samples) < args.rounds:
                    compiling = background is not None and background.states[120] == "compiling"
                    sample = session.call(request)
                    if background is None or (compiling and background.states[120] == "compiling"):
                        samples.append(sample["round_trip"])
                    elif background.states[120] != "queued":
                        break  # the compile ended before enough samples: report what came
                timed[name] = samples
        finally:
            session.close()
    ratio = float(np.median(timed["during compile"]) / np.median(timed["eager"])) if timed["during compile"] else None
    print(f"predict 8 + frames: eager {np.median(timed['eager']):.0f} ms, during the background compile "
          f"{np.median(timed['during compile']) if timed['during compile'] else float('nan'):.0f} ms "
          f"({len(timed['during compile'])} calls), ratio {ratio}")
    return {"eager_ms": timed["eager"], "during_compile_ms": timed["during compile"], "ratio_of_medians": ratio}


def markdown(report: dict) -> str:
    lines = [f"nwm_node round trips ({report['label'] or 'this tree'}; {report['model']}; compile: "
             f"{report['compile']}; {report['torch_threads']} torch threads; load average "
             f"{report['load_average_start']:.2f})", "",
             "| request | round trip median (p95) ms | " + " | ".join(PARTS) + " |",
             "|---|---|" + "---|" * len(PARTS)]
    for name, parts in report["steady"].items():
        lines.append(f"| {name} | {parts['round_trip']['median']:.0f} ({parts['round_trip']['p95']:.0f}) | "
                     + " | ".join(f"{parts[p]['median']:.1f}" for p in PARTS) + " |")
    lines += ["", "first after activation: " + ", ".join(
        f"{name} {report['first'][name]['round_trip']:.0f} ms ({report['first_over_steady'][name]:.2f}x steady)"
        for name in report["first"]) + f"; configure {report['configure_s']:.1f} s, activate "
        f"{report['activate_s']:.1f} s" + (f", every count compiled {report['compiled_after_s']:.0f} s after "
                                          "activation" if report.get("compiled_after_s") else "")]
    return "\n".join(lines)


if __name__ == "__main__":  # another tree's nwm_node, that tree first on PYTHONPATH
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    raise SystemExit(run(parser.parse_args()))

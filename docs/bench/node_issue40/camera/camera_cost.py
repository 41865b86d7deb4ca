"""What the 30 Hz camera and odometry stream of `nwm bench node` costs a request: the node's own
`predictor.predict` of 120 candidates (no frames, compiled), called directly in the bench's ROS session, with the
stream off and on in alternating rounds; then the CPU each thread of the process spends on the stream alone.

    .venv/bin/python docs/bench/node_issue40/camera/camera_cost.py > docs/bench/node_issue40/camera/camera_cost.log
"""
import os
import threading
import time
import types

import numpy as np

from nwm_ros import bench_node

frames = np.random.default_rng(0).integers(0, 256, (8, 96, 128, 3), dtype=np.uint8)
session = bench_node.Session(types.SimpleNamespace(checkpoint="", domain_id=77), [], [])


def thread_cpu_s() -> dict:
    ticks = os.sysconf("SC_CLK_TCK")
    out = {}
    for tid in os.listdir("/proc/self/task"):
        stat = open(f"/proc/self/task/{tid}/stat").read().rsplit(")", 1)[1].split()
        out[int(tid)] = (int(stat[11]) + int(stat[12])) / ticks  # utime + stime
    return out


try:
    with bench_node.Camera30Hz(session.client, frames):
        session.wait_for_history(session.node.predictor.history_frames)
    predictor = session.node.predictor
    actions = np.zeros((120, 8, 3), np.float32)
    actions[..., 0] = 0.1
    for _ in range(3):
        predictor.predict(actions, return_frames=False)
    timed = {"stream off": [], "stream on": []}
    for _ in range(7):
        for name in timed:
            camera = bench_node.Camera30Hz(session.client, frames) if name == "stream on" else None
            if camera:
                camera.__enter__()
                time.sleep(0.3)
            started = time.perf_counter()
            predictor.predict(actions, return_frames=False)
            timed[name].append((time.perf_counter() - started) * 1e3)
            if camera:
                camera.__exit__()
    print(predictor.describe())
    for name, samples in timed.items():
        print(f"predict 120, {name}: median {np.median(samples):.0f} ms ({', '.join(f'{s:.0f}' for s in samples)})")
    with bench_node.Camera30Hz(session.client, frames):
        time.sleep(1.0)
        before, started = thread_cpu_s(), time.perf_counter()
        time.sleep(5.0)
        after, seconds = thread_cpu_s(), time.perf_counter() - started
        names = {thread.native_id: thread.name for thread in threading.enumerate()}
    used = {tid: (after[tid] - before.get(tid, 0.0)) / seconds for tid in after}
    print(f"the stream alone, no request: {sum(used.values()) * 100:.1f}% of one core in this process")
    for tid in sorted(used, key=used.get, reverse=True)[:6]:
        print(f"  {names.get(tid, 'a thread rclpy or DDS started')}: {used[tid] * 100:.1f}%")
finally:
    session.close()

"""nwm_node's two services: ~/predict_futures (candidate actions) and ~/score_paths (nav_msgs/Path candidates).

A mixin of `NwmNode`. Each request is validated and converted outside the compute lock (cheap, and a bad
request is answered at once), then computes under `_compute`, one request at a time; every `NwmError` becomes
`success=false` with its message, and the node keeps serving.
"""

from __future__ import annotations

import time

import numpy as np
from nav_msgs.msg import Path
from sensor_msgs.msg import Image

from nwm_core.data.trajectory import STEP_SECONDS
from nwm_core.errors import NwmError
from nwm_core.planning.paths import resample_path
from nwm_core.serving import Predictor
from nwm_msgs.srv import PredictFutures, ScorePaths
from nwm_ros.conversions import (
    candidates_to_array,
    image_to_rgb,
    ns_to_stamp,
    path_poses,
    path_stamps_s,
    rgb_to_image,
)

MODES = {PredictFutures.Request.MODE_DIRECT: "direct", PredictFutures.Request.MODE_ROLLOUT: "rollout"}
STEP_NS = int(STEP_SECONDS * 1e9)
NOT_READY = "not ready:"  # what a request made before activation or the first frame is answered with: it passes


class PredictionServices:
    def _ready_predictor(self) -> Predictor:
        predictor = self.predictor
        if self.state_label in ("finalized", "shutting down"):
            raise NwmError(f"not serving: node is {self.state_label} and takes no more requests; start it again")
        if predictor is None or self.state_label != "active":
            raise NwmError(f"{NOT_READY} node is {self.state_label}; configure and activate it first")
        if predictor.history_length == 0:
            raise NwmError(f"{NOT_READY} no camera frame has entered the history yet (topics image or "
                           "image/compressed)")
        return predictor

    def _decode_goal(self, image: Image):
        return None if image.height == 0 else image_to_rgb(image, self.param("max_image_bytes"), "goal image")

    def _euler_steps(self, predictor: Predictor, requested: int) -> int:
        steps = requested or predictor.euler_steps
        if not 1 <= steps <= 200:
            raise NwmError(f"euler_steps {steps} out of range 1..200")
        return steps

    def _predicted_frame(self, rgb, history_stamp_ns: int, steps: int, camera_frame_id: str) -> Image:
        """A predicted frame stamped with the time it shows (history stamp + its horizon)."""
        return rgb_to_image(rgb, ns_to_stamp(history_stamp_ns + steps * STEP_NS),
                            self.param("predicted_frame_id") or camera_frame_id)

    def on_predict_futures(self, request: PredictFutures.Request, response: PredictFutures.Response):
        started = time.perf_counter()
        self.counters["requests"] += 1
        try:
            self._ready_predictor()  # answer "not ready" without waiting for a running plan
            if request.mode not in MODES:
                raise NwmError(f"mode {request.mode} unknown (MODE_DIRECT=0, MODE_ROLLOUT=1)")
            actions = candidates_to_array(request.candidates, self.param("max_candidates"), self.param("max_steps"))
            goal_rgb = self._decode_goal(request.goal)
            with self._compute:  # waits for a running plan
                predictor = self._ready_predictor()
                prediction = predictor.predict(actions, mode=MODES[request.mode],
                                               euler_steps=self._euler_steps(predictor, request.euler_steps),
                                               goal_rgb=goal_rgb, return_frames=request.return_frames)
        except NwmError as error:
            self.counters["requests_failed"] += 1
            response.success, response.message = False, str(error)
            return response
        response.success = True
        response.message = f"{len(actions)} candidates, {prediction.euler_steps} Euler steps, {MODES[request.mode]}"
        frames = prediction.frames if request.return_frames else []
        response.frames = [self._predicted_frame(frame, prediction.history_stamp_ns, actions.shape[1],
                                                 prediction.frame_id)
                           for frame in frames]
        response.scores = [] if prediction.scores is None else prediction.scores.astype(np.float32).tolist()
        response.history_length = prediction.history_length
        response.history_stamp = ns_to_stamp(prediction.history_stamp_ns)
        response.compute_ms = float(prediction.compute_ms)
        self.latency.add((time.perf_counter() - started) * 1e3)
        return response

    def _path_in_odometry_frame(self, index: int, path: Path) -> bool:
        """True for a path in the odometry frame, False for one in base_frame; without TF nothing else is accepted."""
        odometry_frame, base = self.odometry_frame.lstrip("/"), self.param("base_frame").lstrip("/")
        frame = path.header.frame_id.lstrip("/")
        stray = next((p.header.frame_id for p in path.poses if p.header.frame_id.lstrip("/") not in ("", frame)), None)
        if stray is not None:
            raise NwmError(f"path {index} is in frame '{path.header.frame_id}' but one of its poses is in '{stray}'")
        if not frame or frame not in (odometry_frame, base):
            raise NwmError(f"path {index} is in frame '{path.header.frame_id}'; accepted are '{odometry_frame}' (the "
                           f"odometry frame) and '{base}' (base_frame: the robot at the history stamp). The node has "
                           "no TF: transform the path into one of them first")
        return frame == odometry_frame

    def on_score_paths(self, request: ScorePaths.Request, response: ScorePaths.Response):
        """Resample each path to 0.25 s steps (outside the lock: it is cheap) and score all in one direct prediction."""
        started = time.perf_counter()
        self.counters["requests"] += 1
        try:
            self._ready_predictor()  # answer "not ready" without waiting for a running plan
            if not request.paths:
                raise NwmError("no paths: send at least one nav_msgs/Path")
            if len(request.paths) > self.param("max_candidates"):
                raise NwmError(f"{len(request.paths)} paths exceeds max_candidates={self.param('max_candidates')}")
            goal_rgb = self._decode_goal(request.goal)
            if goal_rgb is None and not request.return_frames:
                raise NwmError("nothing to return: send a goal image to score the paths against, or set return_frames")
            in_odometry_frame = [self._path_in_odometry_frame(i, path) for i, path in enumerate(request.paths)]
            paths = [resample_path(path_poses(path, f"path {i}"), path_stamps_s(path), request.speed,
                                   self.param("max_steps"), what=f"path {i}") for i, path in enumerate(request.paths)]
            with self._compute:  # waits for a running plan or prediction
                predictor = self._ready_predictor()
                prediction = predictor.predict_paths(paths, in_odometry_frame,
                                                     self._euler_steps(predictor, request.euler_steps), goal_rgb,
                                                     request.return_frames)
        except NwmError as error:
            self.counters["requests_failed"] += 1
            response.success, response.message = False, str(error)
            return response
        steps = sorted({len(path) for path in paths})
        counts = f"{steps[0]}" if len(steps) == 1 else f"{steps[0]}..{steps[-1]}"
        response.success = True
        response.message = (f"{len(paths)} paths of {counts} steps, predicted at {steps[-1] * STEP_SECONDS:g} s, "
                            f"{prediction.euler_steps} Euler steps, direct")
        frames = prediction.frames if request.return_frames else []
        response.frames = [self._predicted_frame(frame, prediction.history_stamp_ns, steps[-1], prediction.frame_id)
                           for frame in frames]
        response.scores = [] if prediction.scores is None else prediction.scores.astype(np.float32).tolist()
        response.history_stamp = ns_to_stamp(prediction.history_stamp_ns)
        response.compute_ms = float(prediction.compute_ms)
        self.latency.add((time.perf_counter() - started) * 1e3)
        return response

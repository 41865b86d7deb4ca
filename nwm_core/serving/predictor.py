"""Predictor: the serving core behind the node, the demo and `nwm bag predict`.

It owns the rolling history: each kept camera frame is encoded once and appended to the
HistoryCache once. Requests work on a snapshot taken under a lock: `HistoryCache.append`
replaces its tensors instead of writing into them, so a shallow copy stays exactly the
history the request started with while new frames keep arriving. Until H frames have been
seen, the window is filled by repeating the first frame (as NWM does at episode starts).
"""

from __future__ import annotations

import copy
import functools
import hashlib
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import torch

from nwm_core.data.trajectory import STEP_SECONDS, compose_pose
from nwm_core.errors import RequestError
from nwm_core.planning import PRIORS, PlanConfig, compose_steps, goal_distance, plan, predict
from nwm_core.planning.learned_distance import GoalDistance, load_goal_distance
from nwm_core.planning.paths import path_step_actions
from nwm_core.serving.compiled import BackgroundCompile, CompiledQueries, RequestGate
from nwm_core.trained_model import TrainedModel, describe, load_trained_model


@dataclass(frozen=True)
class HistorySnapshot:
    cache: object  # HistoryCache, batch 1
    length: int  # real frames in the window (<= history_frames)
    stamp_ns: int  # stamp of the newest frame
    pose: np.ndarray  # (3,) odometry pose of the newest frame
    frame_id: str
    frame_shape: tuple[int, int, int]  # (H, W, 3) of the camera; goals must match it
    pose_known: bool = True  # False when the newest frame had no odometry: `pose` is then a stand-in

    def check_goal(self, goal_rgb: np.ndarray) -> None:
        """A goal from another camera (another size) would be cropped differently: refuse it."""
        if goal_rgb.shape != self.frame_shape:
            raise RequestError(f"goal image is {goal_rgb.shape[1]}x{goal_rgb.shape[0]} but the camera frames are "
                               f"{self.frame_shape[1]}x{self.frame_shape[0]}; send a goal from the same camera")


@dataclass(frozen=True)
class Prediction:
    latents: torch.Tensor  # (N, C, 16, 16)
    frames: np.ndarray | None  # (N, S, S, 3) uint8 decoded, when asked
    scores: np.ndarray | None  # (N,) 1 - cos to the goal, when a goal was given
    euler_steps: int
    history_length: int
    history_stamp_ns: int
    frame_id: str
    compute_ms: float


@dataclass(frozen=True)
class Plan:
    actions: np.ndarray  # (S, 3) per-step relative actions
    poses: np.ndarray  # (S, 3) world (odometry-frame) poses after each step
    score: float
    predicted_goal: np.ndarray  # (S, S, 3) uint8 decoded endpoint
    elite_poses: np.ndarray  # (top_k, S, 3) world poses of the last round's elites
    history_stamp_ns: int
    frame_id: str
    compute_ms: float
    timings: dict
    in_odometry_frame: bool = True  # False without odometry: poses are relative to the robot at the history stamp
    stop_score: float = float("nan")  # the plan's score of standing still (the candidate CEM always scores)
    unsafe: int = 0  # candidates the obstacle filter dropped in the last CEM round


def _pauses_compile(method):
    """A prediction, a plan or a history update: the predictor's background compile pauses while it runs
    (`RequestGate`), so that the GIL stays with what a client waits for."""
    @functools.wraps(method)
    def served(self, *args, **kwargs):
        with self.requests.request():
            return method(self, *args, **kwargs)
    return served


class Predictor:
    def __init__(self, trained: TrainedModel, history_frames: int | None = None, euler_steps: int | None = None,
                 device: str = "cpu", seed: int = 0, dtype: str = "auto", hide_unseen: bool | None = None,
                 goal_distance: GoalDistance | None = None):
        """`dtype`: 'float32', 'bfloat16' (a bfloat16 copy of the weights, `model.precision`) or 'auto'
        (bfloat16 where the hardware runs it natively). Latents in and out stay float32 either way.
        `hide_unseen`: predicted latents and frames show the latents' mean in the columns each candidate's turn
        brings into view (`flow`); None = the checkpoint's serving choice. Goal scores and plans always read the
        model's whole prediction: its guess at the new columns ranks candidates better (docs/results.md, Planning).
        `goal_distance`: the learned goal distance for plans with goal_score "learned" (None: the embedded one,
        loaded on first use)."""
        self.trained = trained
        self._goal_distance = goal_distance
        self.model = trained.in_dtype(dtype).model
        self.representation = trained.representation.serving_copy(self.model.dtype)  # decodes in the model's dtype
        self.history_frames = history_frames or trained.serving["history_frames"]
        self.euler_steps = euler_steps or trained.serving["euler_steps"]
        self.set_hide_unseen(hide_unseen)
        self.action_prior = PRIORS[trained.serving["action_prior"]]
        self.device, self.seed = torch.device(device), seed
        self._lock = threading.Lock()
        self._snapshot: HistorySnapshot | None = None
        # (1,) degrees across the latents, the model's configured camera until a stream says otherwise: always a
        # tensor, so the compiled query path has one graph per shape for every camera
        self._camera_fov = self._camera_tensor(None)
        self.compiled_candidates: list[int] = []
        self.background_compile: BackgroundCompile | None = None
        self.requests = RequestGate()  # predictions, plans and frames in flight, which a background compile waits out
        self._goals: OrderedDict[tuple, torch.Tensor] = OrderedDict()  # goal image digest -> latent, newest last
        self._stop = threading.Event()

    @property
    def dtype(self) -> torch.dtype:
        return self.model.dtype

    @property
    def goal_distance(self) -> GoalDistance:
        """The learned goal distance (`planning.learned_distance`), checked against this model's representation."""
        if self._goal_distance is None:
            self._goal_distance = load_goal_distance(representation=self.trained.representation_name).to(self.device)
        return self._goal_distance

    @classmethod
    def load(cls, checkpoint: str | None = None, device: str = "cpu", **kwargs) -> Predictor:
        return cls(load_trained_model(checkpoint, device), device=device, **kwargs)

    def describe(self) -> str:
        compiled = (f", compiled for {', '.join(map(str, self.compiled_candidates))} candidates"
                    if self.compiled_candidates else "")
        return (f"{describe(self.trained)}; history {self.history_frames} frames, {self.euler_steps} Euler steps, "
                f"{str(self.dtype).removeprefix('torch.')}{compiled}"
                f"{', unseen columns hidden' if self.hide_unseen else ''}")

    # --- history -------------------------------------------------------------------------------
    @torch.inference_mode()
    def encode(self, rgb: np.ndarray) -> torch.Tensor:
        """(C, 16, 16) latent of one uint8 (H, W, 3) frame."""
        return self.representation.encode(rgb[None])[0].to(self.device)

    GOALS_KEPT = 8

    def encode_goal(self, goal_rgb: np.ndarray) -> torch.Tensor:
        """`encode` for goal images, remembered for the last `GOALS_KEPT` goals: a robot re-planning toward one
        goal sends the same image every time, and hashing it (~20 us) is cheaper than encoding it."""
        key = (goal_rgb.shape, hashlib.blake2b(np.ascontiguousarray(goal_rgb).data, digest_size=16).digest())
        with self._lock:
            latent = self._goals.get(key)
            if latent is not None:
                self._goals.move_to_end(key)
                return latent
        latent = self.encode(goal_rgb)
        with self._lock:
            self._goals[key] = latent
            while len(self._goals) > self.GOALS_KEPT:
                self._goals.popitem(last=False)
        return latent

    @_pauses_compile
    @torch.inference_mode()
    def add_frame(self, rgb: np.ndarray, stamp_ns: int, pose: np.ndarray | None = None,
                  frame_id: str = "camera") -> torch.Tensor:
        """Encode one frame and slide the history window by it (the only cache update per frame); its latent
        (C, 16, 16), for callers that compare the view too (route localisation)."""
        latent = self.encode(rgb)
        with self._lock:
            previous = self._snapshot
            if previous is None:
                window = latent.expand(self.history_frames, *latent.shape)[None]  # (1, H, C, 16, 16)
                cache = self.model.build_cache(window, self._camera_fov)
            else:
                cache = copy.copy(previous.cache).append(latent[None])
            pose_known = pose is not None
            if pose is None:
                pose = previous.pose if previous is not None else np.zeros(3)
            length = min(self.history_frames, (previous.length if previous else 0) + 1)
            self._snapshot = HistorySnapshot(cache, length, stamp_ns, np.asarray(pose, dtype=np.float64), frame_id,
                                             rgb.shape, pose_known)
        return latent

    def set_camera_fov(self, fov_degrees: float | None) -> None:
        """The stream's camera: the horizontal field of view (degrees) across the central square the representation
        encodes (`nwm_core.data.camera.square_crop_fov`), which every prediction and plan warps by from now on,
        the history already held included; None = the model's configured camera (`ModelConfig.fov_degrees`).
        Setting the value it already has changes nothing, so a caller may set it on every frame; the compiled query
        path (`compile_queries`) serves every camera."""
        camera = self._camera_tensor(fov_degrees)
        with self._lock:
            if torch.equal(camera, self._camera_fov):
                return
            self._camera_fov = camera
            if self._snapshot is not None:
                self._snapshot = replace(self._snapshot, cache=self._snapshot.cache.with_fov(camera))

    def _camera_tensor(self, fov_degrees: float | None) -> torch.Tensor:
        fov = self.model.cfg.fov_degrees if fov_degrees is None else float(fov_degrees)
        if not math.isfinite(fov) or not 0 < fov < 180:
            raise RequestError(f"camera field of view {fov_degrees!r} must be finite degrees in (0, 180)")
        return torch.tensor([fov], device=self.device)

    def reset(self) -> None:
        """Forget the history (e.g. after time jumped back); the next frame starts a new window."""
        with self._lock:
            self._snapshot = None

    def set_default_euler_steps(self, steps: int) -> None:
        """Euler steps for requests that give none; 0 = the checkpoint's serving default."""
        self.euler_steps = steps or self.trained.serving["euler_steps"]

    def set_hide_unseen(self, hide: bool | None) -> None:
        """Whether predictions hide the newly seen columns; None = the checkpoint's serving choice."""
        self.hide_unseen = bool(self.trained.serving["hide_unseen"] if hide is None else hide)

    @torch.inference_mode()
    def compile_queries(self, candidates: int) -> float:
        """Compile the query path (`serving.compiled`) for requests of `candidates` candidates, such as the
        planner's; other counts keep running eagerly. Returns the compile seconds, paid here and not by a request
        (12-17 s for the embedded default in bfloat16 on a 2-core CPU; one graph serves every camera), so call it
        before serving."""
        if candidates < 1:
            raise RequestError(f"candidates to compile for must be >= 1, got {candidates}")
        compiled = self._compiled_queries()
        latent, _ = self._blank_history()
        queries = (torch.zeros(candidates, *latent.shape, device=self.device),
                   torch.ones(candidates, device=self.device), torch.zeros(candidates, 3, device=self.device),
                   torch.ones(candidates, device=self.device))
        # a compiled graph reads the field of view as an input: the (1,) camera tensor every history holds warms
        # every camera a stream may get later (`set_camera_fov`)
        _, first = self._blank_history()
        later = copy.copy(first).append(latent[None])  # the window once it slides: its tensors are laid out anew
        seconds = sum(compiled.warm(*queries, cache.anchor, cache.states, cache.fov_degrees)
                      for cache in (first, later))
        if candidates not in self.compiled_candidates:
            self.compiled_candidates.append(candidates)
        return seconds

    def _blank_history(self) -> tuple[torch.Tensor, object]:
        """A zero latent (C, 16, 16) and a cache of a window of it, built as `add_frame` builds the first window:
        what compiling and warming up run on, never the live history."""
        cfg = self.model.cfg
        latent = torch.zeros(cfg.latent_channels, cfg.grid, cfg.grid, device=self.device)
        return latent, self.model.build_cache(latent.expand(self.history_frames, *latent.shape)[None],
                                              self._camera_fov)

    def _compiled_queries(self) -> CompiledQueries:
        if self.model is self.trained.model:  # freezing copies the weights in: compile a private copy
            self.model = copy.deepcopy(self.model)
        self.model.compiled_queries = self.model.compiled_queries or CompiledQueries(self.model)
        return self.model.compiled_queries

    def compile_in_background(self, counts: list[int], on_done=None,
                              before_serving: Sequence[int] = ()) -> BackgroundCompile:
        """`compile_queries` for each of `counts` in turn on a background thread (`BackgroundCompile`), while
        requests are served: eagerly until their count is ready, then compiled, the compile pausing while one
        runs. A server's start-up path. `on_done(count, state, seconds, error)` is called on the compile thread
        as each count finishes; `before_serving`: counts the server waits for before it takes requests, which
        need no pausing and compile 2.6x sooner without it."""
        if not counts or min(counts) < 1:
            raise RequestError(f"candidate counts to compile for must be >= 1, got {list(counts)}")
        self._compiled_queries()  # the private copy, made here and not under a request
        self.background_compile = BackgroundCompile(self.compile_queries, counts, on_done, self.requests,
                                                   before_serving).start()
        return self.background_compile

    @torch.inference_mode()
    def warm_up(self, counts: list[int], steps: int = 8) -> float:
        """Run one eager prediction per candidate count, with frames and a goal score, on a history of zeros
        (not the live one), so that a server's first requests do not pay the one-off costs: oneDNN's kernels
        for each shape, the decoder's, allocator growth. Returns the seconds it took."""
        started = time.perf_counter()
        latent, cache = self._blank_history()
        for count in dict.fromkeys(counts):
            actions = torch.zeros(count, steps, 3, device=self.device)
            latents = predict(self.model, cache, actions, "direct", self.euler_steps, self._generator(), STEP_SECONDS)
            goal_distance(latents, latent)
            self.representation.decode(latents)
        return time.perf_counter() - started

    def snapshot(self) -> HistorySnapshot:
        with self._lock:
            if self._snapshot is None:
                raise RequestError("not ready: no camera frame has entered the history yet")
            return self._snapshot

    @property
    def history_length(self) -> int:
        snapshot = self._snapshot
        return 0 if snapshot is None else snapshot.length

    @property
    def fov_degrees(self) -> float:
        """Horizontal field of view of a predicted frame: the stream's camera's across the latents
        (`set_camera_fov`), else the model's configured one."""
        return float(self._camera_fov[0])

    def cache_nbytes(self) -> int:
        snapshot = self._snapshot
        return 0 if snapshot is None else snapshot.cache.nbytes()

    def stop(self) -> None:
        """End the model calls in flight (predictions and plans) at their next Euler step with `Interrupted`, and
        refuse new ones: at shutdown, a request of 120 candidates x 50 Euler steps need not be waited out. Compiles
        not yet started are skipped."""
        self._stop.set()
        if self.background_compile is not None:
            self.background_compile.cancel()

    # --- requests ------------------------------------------------------------------------------
    def _generator(self) -> torch.Generator:
        return torch.Generator(self.device).manual_seed(self.seed)  # same noise for every call: paired comparisons

    @_pauses_compile
    @torch.inference_mode()
    def predict(self, actions: np.ndarray, mode: str = "direct", euler_steps: int | None = None,
                goal_rgb: np.ndarray | None = None, return_frames: bool = True, snapshot: HistorySnapshot | None = None,
                shared_noise: bool = False) -> Prediction:
        """Predicted endpoint latents for candidates (N, S, 3) of 0.25 s steps from the current history (or from
        `snapshot`, when the actions were made relative to its pose)."""
        started = time.perf_counter()
        actions = np.asarray(actions, dtype=np.float32)
        if actions.ndim != 3 or actions.shape[-1] != 3 or 0 in actions.shape:
            raise RequestError(f"actions must be (N, S, 3) with N, S >= 1, got {actions.shape}")
        if not np.isfinite(actions).all():
            raise RequestError("actions contain NaN or inf")
        snapshot = snapshot or self.snapshot()
        if goal_rgb is not None:
            snapshot.check_goal(goal_rgb)
        goal = None if goal_rgb is None else self.encode_goal(goal_rgb)
        steps = euler_steps or self.euler_steps
        actions = torch.from_numpy(actions).to(self.device)
        latents = predict(self.model, snapshot.cache, actions, mode, steps, self._generator(), STEP_SECONDS,
                          shared_noise, stop=self._stop)
        scores = None if goal is None else goal_distance(latents, goal).cpu().numpy()  # the whole guess ranks
        if self.hide_unseen:
            latents = self.model.hide_unseen(latents, actions[..., 2].sum(1), snapshot.cache.fov_degrees)
        frames = self.representation.decode(latents) if return_frames else None
        return Prediction(latents, frames, scores, steps, snapshot.length, snapshot.stamp_ns, snapshot.frame_id,
                          (time.perf_counter() - started) * 1e3)

    def predict_paths(self, paths: list[np.ndarray], in_odometry_frame: list[bool], euler_steps: int | None = None,
                      goal_rgb: np.ndarray | None = None, return_frames: bool = True) -> Prediction:
        """Direct-mode predictions for paths resampled to 0.25 s steps ((S_i, 3) poses each, `resample_path`).

        Odometry-frame paths start from the newest frame's odometry pose and robot-frame ones from the origin; the
        snapshot is taken once, so the pose and the history the actions are relative to belong together. Every path
        gets the same flow noise: its score depends on the path alone, not on its row or the other paths.
        """
        snapshot = self.snapshot()
        if not snapshot.pose_known and any(in_odometry_frame):
            raise RequestError(f"path {in_odometry_frame.index(True)} is in the odometry frame, but the newest history "
                               "frame has no odometry pose: publish odometry, or send paths in the robot frame")
        origins = np.where(np.asarray(in_odometry_frame, dtype=bool)[:, None], snapshot.pose, 0.0)
        return self.predict(path_step_actions(origins, paths), "direct", euler_steps, goal_rgb, return_frames,
                            snapshot=snapshot, shared_noise=True)

    @_pauses_compile
    @torch.inference_mode()
    def plan(self, goal_rgb: np.ndarray, num_candidates: int | None = None, num_steps: int | None = None,
             top_k: int | None = None, iterations: int | None = None, euler_steps: int | None = None,
             mode: str = "direct", on_iteration=None, velocity: tuple[float, float] | None = None,
             motion_prior_weight: float | None = None, goal_score: str | None = None,
             obstacles: np.ndarray | None = None, clearance_m: float | None = None,
             forecast: Callable[[torch.Tensor], torch.Tensor] | None = None,
             snapshot: HistorySnapshot | None = None, goal_pose: np.ndarray | None = None) -> Plan:
        """CEM toward a goal frame over the current history; poses come back in the odometry frame.

        `velocity`: the robot's current (speed m/s, yaw rate rad/s) from odometry, the centre of CEM's samples.
        `motion_prior_weight`, `goal_score`, `clearance_m`: see `PlanConfig` (None: its default).
        `obstacles`: (P, 2) scan returns in the robot's frame at the newest history frame (`planning.safety`).
        `forecast`: candidates -> endpoint latents in place of the world model (`planning.plan`), e.g. true views.
        `snapshot`: the history to plan over (default: the current one), e.g. the one `obstacles` were placed in.
        `goal_pose`: the goal's (x, y, yaw) in the robot's frame at the newest history frame, where it is known
        metrically (a route node located by scan matching): CEM ranks by the metres to it (`planning.plan`)."""
        started = time.perf_counter()
        snapshot = snapshot or self.snapshot()
        snapshot.check_goal(goal_rgb)
        defaults = PlanConfig()
        candidates = num_candidates or defaults.candidates
        # top_k 0 / None: the default number of elites, at most the candidates asked for
        config = PlanConfig(candidates=candidates, top_k=top_k or min(defaults.top_k, candidates),
                            iterations=iterations or defaults.iterations, steps=num_steps or defaults.steps,
                            euler_steps=euler_steps or self.euler_steps, mode=mode, prior=self.action_prior,
                            motion_prior_weight=(defaults.motion_prior_weight if motion_prior_weight is None
                                                 else motion_prior_weight),
                            goal_score=goal_score or defaults.goal_score,
                            clearance_m=defaults.clearance_m if clearance_m is None else clearance_m)
        distance = self.goal_distance if config.goal_score == "learned" else None
        result = plan(self.model, snapshot.cache, self.encode_goal(goal_rgb), config, self._generator(), on_iteration,
                      velocity, stop=self._stop, distance=distance, forecast=forecast, obstacles=obstacles,
                      goal_pose=goal_pose)
        # relative (start frame) -> odom frame; without odometry the poses stay in the robot's frame
        origin = snapshot.pose if snapshot.pose_known else np.zeros(3)
        def to_world(poses):
            return compose_pose(origin, poses)
        return Plan(result.actions, to_world(result.poses), result.score,
                    self.representation.decode(result.predicted_goal_latent[None])[0],
                    to_world(compose_steps(result.elites)),
                    snapshot.stamp_ns, snapshot.frame_id, (time.perf_counter() - started) * 1e3, result.timings,
                    snapshot.pose_known, result.stop_score, result.unsafe)

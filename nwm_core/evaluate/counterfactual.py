"""Counterfactual actions: does a prediction change with the action the way the world would?

Average errors reward a model that ignores the action (most futures are near the present), so
here one history is asked about many actions. Synthetic fan: in held-out worlds, from one
start pose and its rendered history, every action of `FAN` is predicted and scored against its
own rendered truth. Discrimination: an action's prediction must be nearer (latent distance,
the planner's score) its own truth than every other action's truth; a mirrored pair (left vs
right at one yaw rate) must not be confused. Ties count as wrong, so copy-last-frame (the same
prediction for every action) gets exactly one of each pair's two checks right: pair accuracy
0.5, and at most one action per start right: fan accuracy <= 1 / len(FAN). Real mirror test:
only one future exists, so at real starts that turn the true endpoint action competes with its
mirror image (dx, -dy, -dtheta). Every condition of one start shares the flow noise, so
predictions differ by the action alone. Intervals resample worlds / trajectories (episodes).

A second reading scores only the columns the last frame still shows after each action's turn
(`ops.warp.seen_columns`). The rest of a turned view is new, and the mirrored turn's true view is made of
content the history showed, so a prediction that fills new columns with anything familiar leans
toward the mirrored truth there whatever it knows about the action; at +-64 degrees that is most
of the view. The seen reading asks only what the history can vouch for.
The worlds are `splits.COUNTERFACTUAL_SEED` onwards, a range no training or tuning draws from. Their
starts are drawn for `TEST_START_HISTORY` frames whatever a model serves, so every model is reported
on the same starts.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from itertools import islice
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import torch
from tqdm import tqdm

from nwm_core.data.splits import COUNTERFACTUAL_SEED
from nwm_core.data.synth.generate import render_along, synthetic_run
from nwm_core.data.synth.paths import arc_is_free
from nwm_core.data.synth.render import Camera, Renderer
from nwm_core.data.synth.world import World
from nwm_core.data.trajectory import STEP_SECONDS, arc_action, compose_pose, mirror_action, relative_pose
from nwm_core.errors import DataError
from nwm_core.evaluate.bootstrap import interval
from nwm_core.evaluate.metrics import all_metrics, sharpness
from nwm_core.evaluate.protocol import EvalSet
from nwm_core.evaluate.report import METRICS, _fmt, framed
from nwm_core.flow import sample
from nwm_core.ops.warp import seen_columns
from nwm_core.planning.scoring import goal_distance
from nwm_core.representation.base import centre_square

PATH_STEPS = 48  # controller path per world; starts are drawn on it
HORIZONS = (1.0, 2.0)
TEST_WORLDS, TEST_START_HISTORY = 96, 8  # `nwm eval`'s fan: at 24 worlds the +-64 deg interval was 0.10 wide
MIN_TURN_DEGREES = {1.0: 8.0, 2.0: 15.0}  # real mirror test: |dtheta| of the true endpoint at each horizon

# (history (1, H, C, G, G), actions (K, 3), horizon seconds) -> predicted latents (K, C, G, G); a history that
# states its camera adds fov_degrees=(1,) tensor (`mirror_gains`), so predictors of real data take that keyword
Predictor = Callable[..., torch.Tensor]


@dataclass(frozen=True)
class FanAction:
    """A unicycle command held for the whole horizon; its action is the exact arc it drives."""

    name: str
    speed: float  # m/s
    yaw_degrees: float  # deg/s, positive turns left

    def action(self, seconds: float) -> np.ndarray:  # (3,)
        return arc_action(self.speed, np.radians(self.yaw_degrees), seconds)


FAN_SPEED, ARC_YAW_RATES, SPIN_YAW_RATE = 0.75, (10, 20, 32), 32  # at 2 s the arcs turn +-20, 40, 64 degrees
FAN = (FanAction("straight", FAN_SPEED, 0), FanAction("stop", 0, 0),
       *(FanAction(f"{side}_{rate}", FAN_SPEED, sign * rate) for rate in ARC_YAW_RATES
         for side, sign in (("left", 1), ("right", -1))),
       FanAction("spin_left", 0, SPIN_YAW_RATE), FanAction("spin_right", 0, -SPIN_YAW_RATE))
# mirrored pairs as (left index, right index) into FAN, named "left/right"
PAIRS = {f"{FAN[i].name}/{FAN[j].name}": (i, j) for i in range(len(FAN)) for j in range(len(FAN))
         if FAN[i].yaw_degrees > 0 and FAN[j].speed == FAN[i].speed and FAN[j].yaw_degrees == -FAN[i].yaw_degrees}


def fan_actions(seconds: float) -> torch.Tensor:
    return torch.as_tensor(np.stack([a.action(seconds) for a in FAN]), dtype=torch.float32)  # (K, 3)


@dataclass
class FanStart:
    """One start on a held-out world's path: its history and, per horizon, every fan action's truth."""

    episode: str  # the world, the bootstrap's resampling unit
    world: World
    pose: np.ndarray  # (3,) world pose of the last history frame
    history: torch.Tensor  # (H, C, G, G)
    image: np.ndarray  # (S, S, 3) the current view as the representation sees it
    truth: dict[float, torch.Tensor]  # seconds -> (K, C, G, G)
    truth_images: dict[float, np.ndarray]  # seconds -> (K, S, S, 3)


def fan_starts(representation, worlds: int, history: int, horizons=HORIZONS, per_world: int = 2, seed: int = 0,
               camera: Camera = Camera(), first_seed: int = COUNTERFACTUAL_SEED) -> list[FanStart]:
    """Up to `per_world` starts per world, at seeded path indices where every fan action is collision free.

    A truth from inside a box is no view the robot could reach, so such starts are skipped. The indices
    drawn depend on `history` (a start needs that many frames), so models that read different histories
    are compared on starts drawn for the longest, the others reading their last frames (`accuracy_scores`).
    """
    starts = []
    for seed_ in range(first_seed, first_seed + worlds):
        world, path = synthetic_run(seed_, PATH_STEPS)
        order = np.random.default_rng([seed, seed_]).permutation(np.arange(history - 1, PATH_STEPS))
        free = (now for now in order if all(arc_is_free(world, path[now], a.speed, np.radians(a.yaw_degrees), h)
                                            for h in sorted(horizons, reverse=True) for a in FAN))
        chosen = list(islice(free, per_world))
        if not chosen:
            continue
        # per start one block of poses: its history, then the fan's targets horizon after horizon
        poses = np.concatenate([np.concatenate([path[now - history + 1 : now + 1]] + [
            compose_pose(path[now], fan_actions(h).double().numpy()) for h in horizons]) for now in chosen])
        frames = render_along(Renderer(world, camera), poses)
        latents, images = representation.encode(frames), centre_square(frames, representation.image_size)
        block, k = history + len(horizons) * len(FAN), len(FAN)
        for s, now in enumerate(chosen):
            first = s * block + history
            truths = {h: slice(first + i * k, first + (i + 1) * k) for i, h in enumerate(horizons)}
            starts.append(FanStart(f"synth_{seed_}", world, path[now], latents[s * block : first], images[first - 1],
                                   {h: latents[r] for h, r in truths.items()},
                                   {h: images[r] for h, r in truths.items()}))
    if not starts:
        raise DataError(f"no start in {worlds} held-out worlds has every fan action collision free")
    return starts


def history_for_test_starts(history: int) -> int:
    """Frames the test worlds' starts are drawn for: fixed, so models of different histories share starts."""
    return max(history, TEST_START_HISTORY)


def read_last(starts: list[FanStart], history: int) -> list[FanStart]:
    """The starts as a model reading `history` frames sees them: the last frames of those they were drawn for."""
    if len(starts[0].history) < history:
        raise ValueError(f"starts hold {len(starts[0].history)} history frames, {history} asked for")
    return [replace(s, history=s.history[-history:]) for s in starts]


def model_predictor(model, euler_steps: int, seed: int = 0, hide_unseen: bool = False) -> Predictor:
    """The world model: one history cache per call, and the same seeded noise for every action."""

    @torch.inference_mode()
    def predict(history: torch.Tensor, actions: torch.Tensor, seconds: float,
                fov_degrees: torch.Tensor | None = None) -> torch.Tensor:
        horizon = torch.full((len(actions),), float(seconds))
        return sample(model, model.build_cache(history, fov_degrees), actions, horizon, euler_steps,
                      torch.Generator().manual_seed(seed), shared_noise=True, hide_unseen=hide_unseen)

    return predict


def copy_last(history: torch.Tensor, actions: torch.Tensor, seconds: float, **camera) -> torch.Tensor:
    """The baseline that ignores the action: the last history latent for every action."""
    return history[:, -1].expand(len(actions), -1, -1, -1)


LATENT_FOV_DEGREES = Camera().square_fov_degrees  # what the fan's latents see across


def _cross(predicted: torch.Tensor, truth: torch.Tensor) -> np.ndarray:
    """(K, K) latent distances d(predicted_i, truth_j)."""
    return torch.stack([goal_distance(predicted, t) for t in truth], dim=1).double().numpy()


def _cross_seen(predicted: torch.Tensor, truth: torch.Tensor, seen: torch.Tensor) -> np.ndarray:
    """(K, K) latent distances over prediction i's seen columns only (`seen` (K, G))."""
    token = 1 - torch.nn.functional.cosine_similarity(predicted[:, None], truth[None], dim=2)  # (K, K, G, G)
    weight = seen[:, None, None, :].to(token.dtype)  # (K, 1, 1, G)
    return ((token * weight).sum((-1, -2)) / (weight.sum((-1, -2)) * token.shape[-2]).clamp(min=1)).double().numpy()


@dataclass
class FanScores:
    """One predictor at one horizon: per start, the distances and metrics every summary needs."""

    episodes: np.ndarray  # (S,) world of each start
    cross: np.ndarray  # (S, K, K) d(P_i, T_j)
    cross_seen: np.ndarray  # (S, K, K) d(P_i, T_j) over the columns P_i's action keeps in sight
    spread: np.ndarray  # (S, K, K) d(P_i, P_j)
    metrics: dict[str, np.ndarray]  # metric -> (S, K), each prediction against its own truth
    images: np.ndarray | None  # (S, K, S', S', 3) decoded predictions, when image metrics were asked for


def score_fan(starts: list[FanStart], predict: Predictor, representation, seconds: float,
              image_metrics: bool = True) -> FanScores:
    """Predict every fan action from every start; without `image_metrics` nothing is decoded (accuracy only)."""
    actions, rows = fan_actions(seconds), []
    for start in starts:
        predicted, truth = predict(start.history[None], actions, seconds), start.truth[seconds]
        images = representation.decode(predicted) if image_metrics else None
        metrics = all_metrics(predicted, truth, images, start.truth_images[seconds]) if image_metrics else {}
        seen = seen_columns(actions[:, 2], truth.shape[-1], LATENT_FOV_DEGREES)
        rows.append((_cross(predicted, truth), _cross_seen(predicted, truth, seen), _cross(predicted, predicted),
                     metrics, images))
    cross, cross_seen, spread, metrics, images = zip(*rows)
    return FanScores(np.array([s.episode for s in starts]), np.stack(cross), np.stack(cross_seen), np.stack(spread),
                     {k: np.stack([m[k] for m in metrics]) for k in metrics[0]},
                     np.stack(images) if image_metrics else None)


def _fan_correct(cross: np.ndarray) -> np.ndarray:
    """(S, K): the prediction of action i is strictly nearer its own truth than every other truth."""
    own = np.diagonal(cross, axis1=1, axis2=2)
    others = np.where(np.eye(cross.shape[1], dtype=bool), np.inf, cross)
    return (own < others.min(axis=2)).astype(np.float64)


def _pair_correct(cross: np.ndarray, left: int, right: int) -> np.ndarray:
    """(S, 2): left's prediction nearer left's truth than right's, and right's nearer right's than left's."""
    return np.stack([cross[:, left, left] < cross[:, left, right], cross[:, right, right] < cross[:, right, left]],
                    axis=1).astype(np.float64)


def _off_diagonal_mean(distances: np.ndarray) -> float:
    """Mean of d(i, j), i != j, over starts (S, K, K)."""
    return float(distances[:, ~np.eye(distances.shape[1], dtype=bool)].mean())


def _per_sample(values: np.ndarray, episodes: np.ndarray) -> dict:
    """Interval of (S, M) per-start values, each start's episode repeated for its M values."""
    return interval(values.ravel(), np.repeat(episodes, values.shape[1]))


def pair_accuracy(s: FanScores, pairs, seen: bool = False) -> dict:
    """Mirrored-pair accuracy over (left, right) indices into FAN, pooled, with its world-bootstrap interval;
    `seen` scores the seen columns only."""
    cross = s.cross_seen if seen else s.cross
    return _per_sample(np.concatenate([_pair_correct(cross, i, j) for i, j in pairs], axis=1), s.episodes)


def pair_table(scores: dict[float, dict[str, FanScores]]) -> str:
    """Markdown: each predictor's pair accuracy per horizon (seconds -> name -> scores), pooled and per
    mirrored pair, with world-bootstrap intervals; the turn each pair makes at that horizon in its name."""
    names = list(next(iter(scores.values())))
    lines = ["| horizon | pair | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
    for h, by_name in scores.items():
        for pair, chosen in [("pooled", list(PAIRS.values())), *((p, [ij]) for p, ij in PAIRS.items())]:
            turn = f" (±{abs(FAN[chosen[0][0]].yaw_degrees) * h:g}°)" if pair != "pooled" else ""
            cells = [pair_accuracy(by_name[name], chosen) for name in names]
            lines.append(f"| {h:g} s | {pair}{turn} | " + " | ".join(
                f"{c['mean']:.3f} [{c['low']:.3f}, {c['high']:.3f}]" for c in cells) + " |")
    return "\n".join(lines)


def _accuracies(s: FanScores) -> dict:
    """Fan and pooled pair accuracy with intervals, and the mean distance between predictions of the fan."""
    return {"fan_accuracy": _per_sample(_fan_correct(s.cross), s.episodes),
            "pair_accuracy": pair_accuracy(s, PAIRS.values()),
            "pair_accuracy_seen": pair_accuracy(s, PAIRS.values(), seen=True),
            "prediction_spread": _off_diagonal_mean(s.spread)}


def summarise_fan(starts: list[FanStart], scores: dict[str, FanScores], seconds: float) -> dict:
    """Accuracies of each predictor (method), its per-action metrics, and the gaps the fan can resolve."""
    truth = np.stack([_cross(s.truth[seconds], s.truth[seconds]) for s in starts])  # (S, K, K)
    summary = {"starts": len(starts), "episodes": len({s.episode for s in starts}),
               "oracle": {"truth_spread": _off_diagonal_mean(truth),
                          "pairs": {p: float(truth[:, i, j].mean()) for p, (i, j) in PAIRS.items()}}}
    for method, s in scores.items():
        summary[method] = {
            **_accuracies(s),
            "pairs": {p: {"accuracy": pair_accuracy(s, [pair]), "accuracy_seen": pair_accuracy(s, [pair], seen=True),
                          "prediction_distance": float(s.spread[:, pair[0], pair[1]].mean())}
                      for p, pair in PAIRS.items()},
            "actions": {a.name: {k: interval(v[:, i], s.episodes) for k, v in s.metrics.items()}
                        for i, a in enumerate(FAN)}}
    return summary


def save_fan_picture(starts: list[FanStart], predicted: np.ndarray, seconds: float, path: Path, scale: int = 2) -> Path:
    """Per start, the current view then each action's truth (top row) and prediction (bottom row), labelled."""
    blank = np.full_like(starts[0].image, 255)
    rows = [np.concatenate([framed(img) for img in row], axis=1) for s, images in zip(starts, predicted)
            for row in ([s.image, *s.truth_images[seconds]], [blank, *images])]
    image = np.concatenate(rows, axis=0).repeat(scale, 0).repeat(scale, 1)
    header = np.full((44, image.shape[1], 3), 255, np.uint8)
    def text(s, x, y):
        cv2.putText(header, s, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)

    text(f"@{seconds:g}s, per start: truths (top), predictions (bottom)", 4, 14)
    tile = image.shape[1] // (len(FAN) + 1)
    for i, name in enumerate(["now", *(a.name for a in FAN)]):
        text(name, i * tile + 4, 36)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(np.concatenate([header, image]), cv2.COLOR_RGB2BGR))
    return path


def mirror_gains(eval_set: EvalSet, predict: Predictor, representation, history: int, seconds: float,
                 limit: int = 64, seed: int = 0) -> dict:
    """Per start, true endpoint action vs its mirror at up to `limit` seeded starts that turn (in time order):
    {"psnr_gain", "latent_gain", "true_wins"} lists, "episodes" (name per start) and "turning_starts".

    A trajectory that states its camera is predicted through it (`predict(..., fov_degrees=...)`)."""
    steps, min_turn = int(round(seconds / STEP_SECONDS)), MIN_TURN_DEGREES[seconds]
    turning = [(k, now) for k, t in enumerate(eval_set.trajectories) for now in range(history - 1, len(t) - steps)
               if abs(np.degrees(relative_pose(t.poses[now], t.poses[now + steps])[2])) >= min_turn]
    chosen = sorted(turning[i] for i in np.random.default_rng(seed).permutation(len(turning))[:limit])
    gains = {"psnr_gain": [], "latent_gain": [], "true_wins": []}
    for k, now in chosen:
        t = eval_set.trajectories[k]
        true = relative_pose(t.poses[now], t.poses[now + steps])
        actions = torch.as_tensor(np.stack([true, mirror_action(true)]), dtype=torch.float32)
        camera = {} if t.fov_degrees is None else {"fov_degrees": torch.tensor([t.fov_degrees])}
        predicted = predict(t.latents[now - history + 1 : now + 1][None], actions, seconds, **camera)
        m = all_metrics(predicted, t.latents[now + steps].expand_as(predicted), representation.decode(predicted),
                        np.repeat(eval_set.images[k][now + steps][None], 2, axis=0))
        for key, value in zip(gains, (m["psnr"][0] - m["psnr"][1], m["latent_cos"][1] - m["latent_cos"][0],
                                      float(m["latent_cos"][0] < m["latent_cos"][1]))):
            gains[key].append(value)
    return {**gains, "episodes": [eval_set.trajectories[k].name for k, _ in chosen], "turning_starts": len(turning),
            "min_turn_degrees": min_turn, "steps": steps}


def summarise_mirror(gains: dict) -> dict:
    """`mirror_gains` (or several pooled) as the reports store it: n, episodes and an interval per gain."""
    episodes = np.array(gains["episodes"])
    # one episode: blocks of `steps` starts, the ones whose futures overlap (chosen is in time order)
    intervals = ({k: interval(np.array(gains[k]), episodes, block=gains["steps"])
                  for k in ("psnr_gain", "latent_gain", "true_wins")} if len(episodes) else {})
    return {"n": len(episodes), "episodes": len(set(episodes)), "turning_starts": gains["turning_starts"],
            "min_turn_degrees": gains["min_turn_degrees"], **intervals}


def mirror_test(eval_set: EvalSet, predict: Predictor, representation, history: int, seconds: float,
                limit: int = 64, seed: int = 0) -> dict:
    """True endpoint action vs its mirror at up to `limit` seeded starts that turn; gains > 0 favour the truth."""
    return summarise_mirror(mirror_gains(eval_set, predict, representation, history, seconds, limit, seed))


def counterfactual(trained, real_sets: list[EvalSet], worlds: int, euler_steps: int, history: int, seed: int = 0,
                   limit: int = 64, out: Path | None = None, horizons=HORIZONS, hide_unseen: bool = False) -> dict:
    """The `nwm eval` section: the fan with copy-last beside the model, the real mirror test, PNGs in `out`."""
    started, representation = time.perf_counter(), trained.representation
    predict = model_predictor(trained.model, euler_steps, seed, hide_unseen)
    start_history = history_for_test_starts(history)
    starts = read_last(fan_starts(representation, worlds, start_history, horizons, seed=seed), history)
    section = {"settings": {"worlds": worlds, "first_world_seed": COUNTERFACTUAL_SEED, "history": history,
                            "start_history": start_history,
                            "euler_steps": euler_steps, "hide_unseen": hide_unseen, "seed": seed,
                            "ties": "count as wrong",
                            "chance": {"fan": 1 / len(FAN), "pair": 0.5},
                            "fan": [vars(a) for a in FAN]}, "fan": {}, "mirror": {}}
    for h in tqdm(horizons, desc="counterfactual fan", unit="horizon"):
        scores = {"model": score_fan(starts, predict, representation, h),
                  "copy_last": score_fan(starts, copy_last, representation, h)}
        section["fan"][f"{h:g}s"] = summarise_fan(starts, scores, h)
        if out is not None:  # the first start of each of the first two worlds
            shown = [i for i, s in enumerate(starts) if i == 0 or s.episode != starts[i - 1].episode][:2]
            save_fan_picture([starts[i] for i in shown], scores["model"].images[shown], h,
                             out / f"counterfactual_{h:g}s.png")
    for eval_set in tqdm(real_sets, desc="mirror test", unit="dataset"):
        section["mirror"][eval_set.name] = {f"{h:g}s": mirror_test(eval_set, predict, representation, history, h,
                                                                   limit, seed) for h in horizons}
    section["seconds"] = round(time.perf_counter() - started, 1)
    return section


def counterfactual_accuracy(trained, worlds: int = 24, horizons=HORIZONS, euler_steps: int | None = None,
                            history: int | None = None, seed: int = 0, first_seed: int = COUNTERFACTUAL_SEED,
                            starts: list[FanStart] | None = None, hide_unseen: bool | None = None) -> dict:
    """Compact fan summary for tuning and ablation tables: accuracies with intervals (pooled and per pair) and
    the sharpness of the predictions (`metrics.sharpness`, mean over the fan); no real data.

    Tuning passes `first_seed=splits.SERVING_SEED`: worlds of its own, never the evaluation's. `starts` reuses
    rendered starts across calls; starts drawn for a longer history are read by their last `history` frames.
    """
    return accuracy_summary(*accuracy_scores(trained, worlds, horizons, euler_steps, history, seed, first_seed,
                                             starts, hide_unseen))


def accuracy_scores(trained, worlds: int = 24, horizons=HORIZONS, euler_steps: int | None = None,
                    history: int | None = None, seed: int = 0, first_seed: int = COUNTERFACTUAL_SEED,
                    starts: list[FanStart] | None = None, hide_unseen: bool | None = None
                    ) -> tuple[dict, list[FanStart], dict[float, FanScores]]:
    """(settings, starts, horizon -> scores) behind `counterfactual_accuracy`, kept for `paired_gain`."""
    started = time.perf_counter()
    euler_steps, history = euler_steps or trained.serving["euler_steps"], history or trained.serving["history_frames"]
    hide_unseen = trained.serving["hide_unseen"] if hide_unseen is None else hide_unseen
    starts = read_last(starts or fan_starts(trained.representation, worlds, history, horizons, seed=seed,
                                            first_seed=first_seed), history)
    predict = model_predictor(trained.model, euler_steps, seed, hide_unseen)
    scores = {h: score_fan(starts, predict, trained.representation, h) for h in horizons}
    settings = {"worlds": worlds, "first_world_seed": first_seed, "starts": len(starts), "euler_steps": euler_steps,
                "history": history, "hide_unseen": hide_unseen, "chance": {"fan": 1 / len(FAN), "pair": 0.5},
                "seconds": round(time.perf_counter() - started, 1)}
    return settings, starts, scores


def accuracy_summary(settings: dict, starts: list[FanStart], scores: dict[float, FanScores]) -> dict:
    result = dict(settings)
    for h, s in scores.items():
        truth_images = np.stack([start.truth_images[h] for start in starts])  # (S, K, S', S', 3)
        result[f"{h:g}s"] = {**_accuracies(s),
                             "sharpness": float(sharpness(s.images.reshape(-1, *s.images.shape[2:]),
                                                          truth_images.reshape(-1, *truth_images.shape[2:])).mean()),
                             "pairs": {p: pair_accuracy(s, [pair]) for p, pair in PAIRS.items()}}
    return result


def paired_gain(candidate: dict[float, FanScores], baseline: dict[float, FanScores]) -> dict:
    """Candidate minus baseline per start, on the same starts and noise, worlds resampled together: the
    interval of a difference, narrower and more honest than comparing two separate intervals."""
    gains, pairs = {}, list(PAIRS.values())
    for h, c in candidate.items():
        b = baseline[h]
        if not np.array_equal(c.episodes, b.episodes):
            raise ValueError("a paired gain needs both predictors scored on the same starts")
        pooled = [np.concatenate([_pair_correct(s.cross, i, j) for i, j in pairs], axis=1) for s in (c, b)]
        gains[f"{h:g}s"] = {"pair_accuracy": _per_sample(pooled[0] - pooled[1], c.episodes),
                            "fan_accuracy": _per_sample(_fan_correct(c.cross) - _fan_correct(b.cross), c.episodes),
                            "pairs": {p: _per_sample(_pair_correct(c.cross, i, j) - _pair_correct(b.cross, i, j),
                                                     c.episodes) for p, (i, j) in PAIRS.items()}}
    return gains


def counterfactual_markdown(section: dict) -> str:
    s = section["settings"]
    lines = ["## Counterfactual actions", "",
             f"Synthetic fan: {len(s['fan'])} actions from each start in {s['worlds']} held-out worlds (seeds "
             f"{s['first_world_seed']}+, starts drawn for {s['start_history']} history frames, the model reading the "
             f"last {s['history']}); each prediction is scored against every action's rendered truth. Chance: fan "
             f"{s['chance']['fan']:.3f}, pair {s['chance']['pair']:.1f}; ties count as wrong. d = latent distance; "
             "episode (world) bootstrap 95% intervals. Seen columns: the pair test on the columns the last frame "
             "still shows after each action's turn (the rest of a turned view is new).", ""]
    for h, f in section["fan"].items():
        model, last = f["model"], f["copy_last"]
        lines += [f"### Fan @{h}: {f['starts']} starts in {f['episodes']} worlds", "",
                  "| accuracy | model | model, seen columns | copy-last | d(T_left, T_right) | "
                  "d(P_left, P_right) model |",
                  "|---|---|---|---|---|---|",
                  f"| fan (every action) | {_fmt(model['fan_accuracy'], ci=True)} | | "
                  f"{_fmt(last['fan_accuracy'], ci=True)} | {f['oracle']['truth_spread']:.4f} (all pairs) | "
                  f"{model['prediction_spread']:.4f} (all pairs) |",
                  f"| mirrored pairs, pooled | {_fmt(model['pair_accuracy'], ci=True)} | "
                  f"{_fmt(model['pair_accuracy_seen'], ci=True)} | {_fmt(last['pair_accuracy'], ci=True)} | | |"]
        lines += [f"| {p} | {_fmt(m['accuracy'], ci=True)} | {_fmt(m['accuracy_seen'], ci=True)} | "
                  f"{_fmt(last['pairs'][p]['accuracy'], ci=True)} | {f['oracle']['pairs'][p]:.4f} | "
                  f"{m['prediction_distance']:.4f} |"
                  for p, m in model["pairs"].items()]
        lines += ["", "| action | latent cos: model | copy-last | PSNR: model | copy-last | SSIM: model | copy-last |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {a} | " + " | ".join(_fmt(method["actions"][a][k], 2 if k == "psnr" else 3)
                                           for k in METRICS for method in (model, last)) + " |"
                  for a in model["actions"]]
        lines.append("")
    if section["mirror"]:
        lines += ["### Real mirror test: true endpoint action vs its mirror (dx, -dy, -dtheta), same noise", "",
                  "| dataset | horizon | n (episodes) | turning starts | min turn | PSNR gain (true - mirror) | "
                  "latent gain (mirror - true) | true action wins |", "|---|---|---|---|---|---|---|---|"]
        blocked = False
        for name, cells in section["mirror"].items():
            for h, c in cells.items():
                values = (f"{_fmt(c['psnr_gain'], 2, True)} | {_fmt(c['latent_gain'], 4, True)} | "
                          f"{_fmt(c['true_wins'], ci=True)}" if c["n"] else "n/a | n/a | n/a")
                blocks = f"; {c['psnr_gain']['method']}" if "method" in c.get("psnr_gain", {}) else ""
                blocked = blocked or bool(blocks)
                lines.append(f"| {name} | {h} | {c['n']} ({c['episodes']}{blocks}) | {c['turning_starts']} | "
                             f"{c['min_turn_degrees']:g} deg | {values} |")
        lines.append("")
        if blocked:
            lines += ["With one episode the interval resamples blocks of consecutive starts (as many as the horizon's "
                      "steps, the starts whose futures overlap): it says how stable that episode's gain is, not how "
                      "another episode would come out.", ""]
    return "\n".join(lines) + "\n"

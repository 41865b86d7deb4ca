"""Predictor: the rolling history, request validation, and float32 vs bfloat16 serving."""

import numpy as np
import pytest
import torch

from nwm_core.data.trajectory import arc_action
from nwm_core.errors import Interrupted, RequestError
from nwm_core.serving import Predictor
from nwm_core.trained_model import TrainedModel

from tests.serving.conftest import HISTORY, actions, frames

def filled(trained: TrainedModel, dtype: str, count: int = 4) -> Predictor:
    predictor = Predictor(trained, dtype=dtype)
    for i, frame in enumerate(frames(count)):
        predictor.add_frame(frame, i * 250_000_000, np.array([0.1 * i, 0.0, 0.0]))
    return predictor


def test_bfloat16_serving_agrees_with_float32_and_leaves_the_trained_model_float32(trained):
    full, half = filled(trained, "float32"), filled(trained, "bfloat16")
    assert full.model is trained.model and half.model.dtype == torch.bfloat16
    assert trained.model.dtype == torch.float32
    expected = full.predict(actions(), return_frames=False).latents
    got = half.predict(actions(), return_frames=False).latents
    assert got.dtype == torch.float32  # latents in and out stay float32
    error = ((got - expected).norm() / expected.norm()).item()
    assert error < 0.02, error  # the bound of tests/model/test_precision.py, through the whole request
    assert "bfloat16" in half.describe() and "float32" in full.describe()


def test_the_window_fills_then_slides_one_frame_at_a_time(trained):
    predictor = Predictor(trained, dtype="float32")
    for i, frame in enumerate(frames(HISTORY + 2)):
        predictor.add_frame(frame, i * 250_000_000)
        assert predictor.history_length == min(i + 1, HISTORY)
        assert predictor.snapshot().cache.length == HISTORY  # filled by repeating the first frame
    assert predictor.snapshot().stamp_ns == (HISTORY + 1) * 250_000_000


def test_requests_before_any_frame_and_malformed_actions_are_refused_with_reasons(trained):
    predictor = Predictor(trained, dtype="float32")
    with pytest.raises(RequestError, match="not ready"):
        predictor.predict(actions())
    predictor = filled(trained, "float32")
    with pytest.raises(RequestError, match=r"\(N, S, 3\)"):
        predictor.predict(np.zeros((5, 3), np.float32))
    bad = actions()
    bad[2, 1, 0] = np.nan
    with pytest.raises(RequestError, match="NaN"):
        predictor.predict(bad)
    assert predictor.predict(actions(), return_frames=False).latents.shape[0] == 5  # and it still serves


def test_plan_passes_the_motion_prior_weight_to_cem(trained):
    """A weight far above any goal-score difference makes the held motion the one elite: the plan keeps it."""
    predictor, velocity = filled(trained, "float32"), (0.4, 0.3)
    goal = frames(1, seed=5)[0]
    held = predictor.plan(goal, num_candidates=12, top_k=1, velocity=velocity, motion_prior_weight=1e6)
    np.testing.assert_allclose(held.actions, np.broadcast_to(arc_action(*velocity, 0.25), (8, 3)), atol=1e-6)
    free = predictor.plan(goal, num_candidates=12, top_k=1, velocity=velocity, motion_prior_weight=0.0)
    assert not np.allclose(free.actions, held.actions, atol=1e-3)


def test_hide_unseen_shows_the_mean_where_the_view_is_new_but_scores_the_whole_prediction(trained):
    turning = actions(5)
    turning[:, :, 2] = np.linspace(-0.3, 0.3, 5)[:, None]  # -1.2 .. 1.2 rad over 4 steps
    goal = frames(1, seed=3)[0]
    plain, hidden = (Predictor(trained, hide_unseen=hide) for hide in (False, True))
    for predictor in (plain, hidden):
        for i, frame in enumerate(frames(4)):
            predictor.add_frame(frame, i * 250_000_000, np.array([0.1 * i, 0.0, 0.0]))
    a, b = (p.predict(turning, goal_rgb=goal) for p in (plain, hidden))
    model = plain.model
    torch.testing.assert_close(b.latents, model.hide_unseen(a.latents, torch.from_numpy(turning[..., 2].sum(1))))
    np.testing.assert_array_equal(a.scores, b.scores)  # ranking reads the model's guess at the new columns too
    assert not np.array_equal(a.frames, b.frames)
    assert Predictor(trained).hide_unseen is False  # the fixture's serving dict predates the choice: off


def stop_at_velocity_call(predictor: Predictor, monkeypatch, k: int) -> list[int]:
    """Spy on the model's velocity calls (the list it returns) and call `predictor.stop` while the k-th one runs."""
    model, calls = predictor.model, []
    real_velocity = model.velocity

    def velocity(*args, **kwargs):
        calls.append(1)
        if len(calls) == k:
            predictor.stop()
        return real_velocity(*args, **kwargs)

    monkeypatch.setattr(model, "velocity", velocity)
    return calls


def test_stop_ends_a_request_between_euler_steps_and_refuses_the_next(trained, monkeypatch):
    """Ctrl-C on the node calls `stop`: a long prediction ends at its next Euler step instead of running out."""
    predictor = filled(trained, "float32")
    calls = stop_at_velocity_call(predictor, monkeypatch, 2)  # the stop arrives while the second Euler step runs
    with pytest.raises(Interrupted, match="after 2 of 50 Euler steps"):
        predictor.predict(actions(), euler_steps=50, return_frames=False)
    assert len(calls) == 2
    with pytest.raises(Interrupted, match="after 0 of 1 Euler steps"):
        predictor.predict(actions(), euler_steps=1, return_frames=False)
    with pytest.raises(Interrupted, match="after 0 of 1 Euler steps"):
        predictor.plan(frames(1)[0], num_candidates=8, top_k=2, iterations=5, euler_steps=1)


def test_stop_ends_a_plan_at_its_next_euler_step_mid_round(trained, monkeypatch):
    """A plan stopped while its second CEM round samples ends at that round's next Euler step, not after it."""
    predictor, updates = filled(trained, "float32"), []
    calls = stop_at_velocity_call(predictor, monkeypatch, 3)  # round 1 runs Euler steps 1-2; round 2's first stops
    with pytest.raises(Interrupted, match="after 1 of 2 Euler steps"):
        predictor.plan(frames(1)[0], num_candidates=8, top_k=2, iterations=5, euler_steps=2,
                       on_iteration=lambda done, best: updates.append(done))
    assert len(calls) == 3 and updates == [1]


def test_a_goal_image_is_encoded_once_while_it_stays_among_the_recent_goals(trained):
    predictor = filled(trained, "float32")
    encoded = []
    encode = predictor.encode
    predictor.encode = lambda rgb: encoded.append(rgb.sum()) or encode(rgb)
    goal, other = frames(2, seed=5)
    first = predictor.predict(actions(3), goal_rgb=goal, return_frames=False).scores
    again = predictor.predict(actions(3), goal_rgb=goal.copy(), return_frames=False).scores  # equal bytes, new array
    assert len(encoded) == 1
    np.testing.assert_array_equal(first, again)
    changed = goal.copy()
    changed[0, 0, 0] ^= 1  # one bit off: another goal
    predictor.predict(actions(3), goal_rgb=changed, return_frames=False)
    assert len(encoded) == 2
    for i in range(Predictor.GOALS_KEPT):  # the first goal falls out of the recent ones
        predictor.encode_goal(frames(1, seed=100 + i)[0])
    predictor.predict(actions(3), goal_rgb=goal, return_frames=False)
    assert len(encoded) == 3 + Predictor.GOALS_KEPT
    predictor.plan(other, num_candidates=4, num_steps=2)
    predictor.plan(other, num_candidates=4, num_steps=2)
    assert len(encoded) == 4 + Predictor.GOALS_KEPT  # a re-plan toward the same goal encodes it no more

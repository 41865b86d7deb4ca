"""Compiled serving queries: the same predictions as eager, compiled only for the warmed request shapes."""

import copy
import threading
import time

import pytest
import torch

from nwm_core.errors import RequestError
from nwm_core.serving import Predictor
from nwm_core.serving.compiled import BackgroundCompile, RequestGate

from tests.serving.conftest import actions, frames


def count_eager_calls(predictor: Predictor) -> list:
    """Every query that falls back to the eager path appends its candidate count."""
    compiled, calls = predictor.model.compiled_queries, []
    eager = compiled.eager

    def counted(x_t, *args, **kwargs):
        calls.append(x_t.shape[0])
        return eager(x_t, *args, **kwargs)

    compiled.eager = counted
    return calls


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_compiled_queries_predict_what_eager_ones_do_for_the_warmed_count_only(trained, dtype):
    eager, compiled = Predictor(trained, dtype=dtype), Predictor(trained, dtype=dtype)
    assert compiled.compile_queries(5) > 0 and compiled.compile_queries(5) == 0  # paid once
    assert compiled.model is not trained.model and trained.model.compiled_queries is None  # a private copy
    assert "compiled for 5 candidates" in compiled.describe()
    fallbacks = count_eager_calls(compiled)
    reference = Predictor(trained, dtype="float32")
    for i, frame in enumerate(frames(4)):  # the window as first built, then sliding
        for predictor in (eager, compiled, reference):
            predictor.add_frame(frame, i * 250_000_000)
        got = compiled.predict(actions(5), return_frames=False).latents
        expected = eager.predict(actions(5), return_frames=False).latents
        exact = reference.predict(actions(5), return_frames=False).latents
        assert fallbacks == [], "a warmed request ran eagerly"
        if dtype == "float32":  # inductor only reorders float32 arithmetic
            torch.testing.assert_close(got, expected, rtol=1e-4, atol=1e-4)
        # bfloat16: the bound eager bfloat16 meets (test_predictor), compiled kernels round no worse
        assert ((got - exact).norm() / exact.norm()).item() < 0.02
    other = compiled.predict(actions(3), return_frames=False).latents  # not warmed: eager, no compile
    assert fallbacks == [3] * compiled.euler_steps
    torch.testing.assert_close(other, eager.predict(actions(3), return_frames=False).latents, rtol=0, atol=0)


def test_compile_queries_refuses_an_empty_batch(trained):
    with pytest.raises(RequestError, match="candidates to compile for must be >= 1"):
        Predictor(trained, dtype="float32").compile_queries(0)


def test_on_demand_compiles_each_new_shape_as_it_comes(trained):  # nwm eval --compile
    from nwm_core.serving.compiled import CompiledQueries

    predictor = Predictor(trained, dtype="float32")
    reference = Predictor(trained, dtype="float32")
    predictor.model = copy.deepcopy(predictor.model)
    predictor.model.compiled_queries = CompiledQueries(predictor.model, on_demand=True)
    fallbacks = count_eager_calls(predictor)
    for p in (predictor, reference):
        p.add_frame(frames(1)[0], 0)
    got = predictor.predict(actions(2), return_frames=False).latents
    assert fallbacks == [] and len(predictor.model.compiled_queries.seconds) == 1
    torch.testing.assert_close(got, reference.predict(actions(2), return_frames=False).latents, rtol=1e-4, atol=1e-4)


def answered_within(seconds: float, request):
    """The request's result, or a failure if it did not come back within `seconds` (it waited on something)."""
    result, thread = [], threading.Thread(target=lambda: result.append(request()), daemon=True)
    thread.start()
    thread.join(seconds)
    assert result, f"the request was not answered within {seconds} s"
    return result[0]


def test_background_compile_serves_eagerly_meanwhile_and_compiled_once_ready(trained):
    predictor = Predictor(trained, dtype="bfloat16")
    predictor.add_frame(frames(1)[0], 0)
    eager = predictor.predict(actions(5), return_frames=False).latents  # before any compile
    background = predictor.compile_in_background([5])
    assert background.wait([5], 300.0) and background.states == {5: "ready"} and predictor.compiled_candidates == [5]
    assert "5 ready (" in background.describe() and background.finished
    fallbacks = count_eager_calls(predictor)
    compiled = predictor.predict(actions(5), return_frames=False).latents
    assert fallbacks == []
    assert ((compiled - eager).norm() / eager.norm()).item() < 0.02

    # while another count compiles (the gate holds the compile lock as inductor's compile does), a request of a
    # ready count runs compiled and one of another count eagerly, and neither waits for the compile
    gate, compiling = threading.Event(), threading.Event()
    queries = predictor.model.compiled_queries

    def slow_compile(count: int) -> float:
        with queries._compiling:
            compiling.set()
            gate.wait(60.0)
        return 1.0

    background = BackgroundCompile(slow_compile, [7]).start()
    try:
        assert compiling.wait(10.0) and background.states == {7: "compiling"}
        answered_within(30.0, lambda: predictor.predict(actions(5), return_frames=False))
        assert fallbacks == []  # the ready count: compiled, not waiting for the lock
        answered_within(30.0, lambda: predictor.predict(actions(3), return_frames=False))
        assert fallbacks == [3] * predictor.euler_steps  # the other count: eager
        assert background.states == {7: "compiling"}  # both answered during the compile
    finally:
        gate.set()
    assert background.wait([7], 10.0) and background.states == {7: "ready"}


@pytest.mark.parametrize("before_serving", [False, True])
def test_a_background_compile_pauses_while_a_request_runs_and_resumes_after_it(trained, before_serving):
    """A compile thread in pure Python takes the GIL from an eager request after each of its torch ops (19-21x slower
    through the node, docs/bench.md): it waits the request out instead, and goes on once it is answered. A count
    compiled before serving begins runs without the pause's hook, at full speed."""
    predictor = Predictor(trained, dtype="bfloat16")
    predictor.add_frame(frames(1)[0], 0)
    stop, progress, during = threading.Event(), [], []

    def busy_compile(count: int) -> float:  # dynamo's tracing stand-in: Python calls, no wait of its own
        while not stop.is_set():
            progress.append(count)
        return 0.0

    def slowed(codec):  # lets go of the GIL for 0.2 s first, as a torch op does
        def slow(images):
            before = len(progress)
            time.sleep(0.2)
            during.append(len(progress) - before)
            return codec(images)
        return slow

    representation = predictor.representation
    representation.encode, representation.decode = slowed(representation.encode), slowed(representation.decode)
    background = BackgroundCompile(busy_compile, [1], gate=predictor.requests,
                                   before_serving=[1] if before_serving else []).start()
    try:
        while len(progress) < 1000:  # compiling
            time.sleep(0.01)
        predictor.predict(actions(2))  # decodes
        predictor.plan(frames(2)[1], num_candidates=4, iterations=1, top_k=2)  # encodes the goal, decodes
        predictor.add_frame(frames(3)[2], 1)  # encodes
        answered = len(progress)
        for _ in range(500):  # the compile goes on once they are answered
            if len(progress) > answered + 1000:
                break
            time.sleep(0.01)
    finally:
        stop.set()
    assert background.wait([1], 10.0) and background.states == {1: "ready"}
    if before_serving:
        assert len(during) == 4 and min(during) > 0  # unhooked, it ran on throughout
    else:
        # at most the one call the compile was making as each began (the hook runs before a call): millions unhooked
        assert len(during) == 4 and max(during) <= 1
        assert len(progress) > answered + 1000  # and it went on after them


def test_a_request_waiting_on_the_paused_compile_thread_is_let_through_after_the_gates_patience():
    gate = RequestGate(patience_s=0.3)
    holding, started, released = threading.Lock(), threading.Event(), threading.Event()

    def compile_holding_a_lock(count: int) -> float:  # e.g. in the middle of an import the request needs
        with holding:
            started.set()
            while not released.is_set():
                pass
        return 0.0

    background = BackgroundCompile(compile_holding_a_lock, [1], gate=gate).start()
    assert started.wait(10.0)
    with gate.request():
        time.sleep(0.05)  # the thread pauses at its next call, the lock held
        released.set()
        waiting = time.monotonic()
        assert holding.acquire(timeout=10.0)  # it resumed after the gate's patience, for the rest of this request
        waited = time.monotonic() - waiting
        holding.release()
    assert waited > 0.1  # it was paused: running, it would have let go of the lock at once
    assert background.wait([1], 10.0) and background.states == {1: "ready"}


def test_a_failed_or_canceled_background_compile_is_reported_and_leaves_eager_serving(trained):
    heard = []

    def failing(count: int) -> float:
        raise RuntimeError("no C++ compiler")

    background = BackgroundCompile(failing, [4, 2], on_done=lambda *args: heard.append(args)).start()
    assert background.wait([4, 2], 10.0)
    assert background.states == {4: "failed", 2: "failed"} and "no C++ compiler" in background.errors[4]
    assert heard == [(4, "failed", 0.0, "RuntimeError: no C++ compiler"), (2, "failed", 0.0,
                                                                        "RuntimeError: no C++ compiler")]
    started = threading.Event()

    def blocking(count: int) -> float:
        started.set()
        release.wait(10.0)
        return 2.0

    release = threading.Event()
    background = BackgroundCompile(blocking, [9, 8]).start()
    assert started.wait(10.0)
    background.cancel()
    release.set()
    assert background.wait([9, 8], 10.0) and background.states == {9: "ready", 8: "skipped"}
    assert background.describe() == "9 ready (2.0 s), 8 skipped"
    with pytest.raises(RequestError, match=">= 1"):
        Predictor(trained, dtype="float32").compile_in_background([0])


def test_a_plan_runs_its_candidates_and_its_final_prediction_compiled(trained):
    predictor = Predictor(trained, dtype="bfloat16")
    for count in (6, 1):  # CEM's candidates, then the one final prediction (a (1, 3) slice of the steps)
        predictor.compile_queries(count)
    for i, frame in enumerate(frames(2)):
        predictor.add_frame(frame, i * 250_000_000)
    fallbacks = count_eager_calls(predictor)
    predictor.plan(frames(1, seed=9)[0], num_candidates=6, num_steps=4)
    assert fallbacks == []


def test_a_camera_set_after_compiling_runs_compiled_and_warps_as_eager_does():
    from nwm_core.model import ModelConfig, WorldModel
    from nwm_core.representation import load_representation
    from nwm_core.trained_model import TrainedModel

    torch.manual_seed(1)
    representation = load_representation("pixel")
    model = WorldModel(ModelConfig.preset("tiny", latent_channels=representation.channels, anchor="yaw_warp",
                                          prediction="warp_residual", anchor_ranges=(2.0,))).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    trained = TrainedModel(model, representation, "pixel", {"history_frames": 2, "euler_steps": 1,
                                                             "action_prior": "go_stanford"})
    eager, compiled = Predictor(trained, dtype="float32"), Predictor(trained, dtype="float32")
    compiled.compile_queries(4)
    fallbacks = count_eager_calls(compiled)
    for predictor in (eager, compiled):
        predictor.add_frame(frames(1)[0], 0)
    results = []
    for fov in (None, 60.0, 110.0):
        for predictor in (eager, compiled):
            predictor.set_camera_fov(fov)
        got = compiled.predict(actions(4), return_frames=False).latents
        torch.testing.assert_close(got, eager.predict(actions(4), return_frames=False).latents, rtol=1e-4, atol=1e-4)
        results.append(got)
    assert fallbacks == [], "a camera set after compiling ran eagerly"
    assert (results[1] - results[2]).abs().max() > 1e-2  # the cameras warp differently

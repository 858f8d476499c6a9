"""Batched inference across sandbox sessions: the same actions as each session alone."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from conftest import ROOT

from app.inference import BatchedPredictor, Predictors
from app.sim import checkpoint_contents, load_controller
from pdp.motion.library import MotionLibrary
from pdp.sim.reference import ReferenceTable
from pdp.sim.tracking import TrackingSim

TEXT = ROOT / "checkpoints" / "text.pt"
PROMPTS = ["a person walks forward", "a person kicks", "a person punches"]


def _rows(steps: int) -> list[list[dict]]:
    """Three characters' observation rows for ``steps`` steps (their own reference walks)."""
    table = ReferenceTable.build(MotionLibrary.default().get("walk"), 1 / 30, horizon_s=10)
    sim = TrackingSim([table], 3, threads=1, seed=0, observe_after_step=False)
    sim.reset(np.ones(3, dtype=bool), clip=np.zeros(3, dtype=int), start=np.array([0, 11, 23]))
    out = []
    for _ in range(steps):
        rows = sim.state_rows()
        out.append([{k: v[i:i + 1] for k, v in rows.items()} for i in range(3)])
        sim.step(sim.reference("qpos", 1)[:, 7:])
    sim.close()
    return out


def _controllers(predictor=None):
    out = []
    for seed, prompt in enumerate(PROMPTS):
        c = load_controller(TEXT, predictor)
        c.reset(1, seed)
        c.set_prompt(prompt)
        out.append(c)
    return out


@pytest.mark.parametrize("taking_turns", [False, True])
def test_sessions_batched_in_one_forward_pass_act_as_each_would_alone(taking_turns):
    """Each session in its own thread, as the sandbox's are; taking turns at the interpreter
    (``app.loop.Turns``, as the server's sessions do), a session waiting for its batch lets its
    turn go, so the others' calls still join the batch."""
    import contextlib

    from app.loop import Turns

    rows = _rows(6)
    alone = _controllers()
    expected = [[c.act(r) for c, r in zip(alone, step)] for step in rows]
    turns = Turns() if taking_turns else None
    shared = Predictors(checkpoint_contents, turns=turns)
    batched = _controllers(shared.predictor(TEXT))
    got = [[None] * 3 for _ in rows]

    def session(i: int) -> None:
        for t, step in enumerate(rows):
            with turns.held() if turns is not None else contextlib.nullcontext():
                got[t][i] = batched[i].act(step[i])

    threads = [threading.Thread(target=session, args=(i,)) for i in range(3)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=60)
    stats = shared.stats()["text"]
    shared.close()
    for t in range(len(rows)):
        for i in range(3):
            np.testing.assert_allclose(got[t][i], expected[t][i], atol=1e-4)
    # Each session's own prompt and random stream: their actions differ from one another.
    assert not np.allclose(expected[0][0], expected[0][1])
    # They met in batches (a caller holding its turn while it waited would be alone in each: 1.0).
    assert stats["rows"] == 3 * len(rows) and stats["rows_per_batch"] > (1.2 if taking_turns else 1.5)


def test_an_expert_is_not_batched_and_a_failing_batch_reaches_every_caller():
    import torch

    shared = Predictors(checkpoint_contents)
    assert shared.predictor(ROOT / "checkpoints" / "experts" / "walk.pt") is None

    class Broken(torch.nn.Module):
        def predict(self, obs, text=None, **_):
            raise RuntimeError("out of memory")

    b = BatchedPredictor(Broken(), window_s=0.01)
    errors = []

    def call():
        try:
            b.predict(torch.zeros(1, 4, 3))
        except RuntimeError as e:
            errors.append(str(e))

    threads = [threading.Thread(target=call) for _ in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=10)
    b.close()
    assert errors == ["out of memory"] * 2
    with pytest.raises(RuntimeError, match="stopped"):
        b.predict(torch.zeros(1, 4, 3))
    shared.close()


def test_the_denoiser_in_onnx_runtime_predicts_what_torch_does():
    import torch

    from pdp.policy.checkpoint import policy_from
    from pdp.policy.runtime import OnnxDenoiser, accelerated

    model, _ = policy_from(checkpoint_contents(TEXT), TEXT)
    fast = accelerated(model)
    assert isinstance(fast.net, OnnxDenoiser) and not isinstance(model.net, OnnxDenoiser)  # the original untouched
    g = torch.Generator().manual_seed(3)
    obs = torch.randn(5, model.net_cfg.obs_horizon, model.net_cfg.obs_dim, generator=g)
    text = torch.randn(5, model.net_cfg.text_dim, generator=g)
    noise = torch.randn(5, model.net_cfg.action_horizon, model.net_cfg.action_dim, generator=g)
    want = model.predict(obs, text, noise=noise, steps=3, sampler="ddim")
    got = fast.predict(obs, text, noise=noise, steps=3, sampler="ddim")
    np.testing.assert_allclose(got.numpy(), want.numpy(), atol=1e-5)
    expert_like = type("M", (), {"kind": "mlp"})()
    assert accelerated(expert_like) is expert_like  # only diffusion policies are exported


@pytest.mark.parametrize("prediction", ["sample", "epsilon"])
def test_the_fused_ddim_graph_samples_what_the_diffusers_scheduler_does(prediction):
    """One ONNX call per prediction (``OnnxSampler``) against the model's own loop through the
    diffusers DDIM scheduler, for both prediction types, at batch sizes other than the traced
    one; DDPM (noise at every step) keeps the model's loop."""
    import torch

    from pdp.policy.models import DiffusionConfig, DiffusionModel
    from pdp.policy.runtime import OnnxSampler, accelerated
    from pdp.policy.transformer import TransformerConfig

    torch.manual_seed(0)
    cfg = TransformerConfig(obs_dim=7, action_dim=5, obs_horizon=2, action_horizon=3, emb=32, encoder_layers=1,
                            decoder_layers=1, heads=2, text_dim=6)
    model = DiffusionModel(cfg, DiffusionConfig(prediction=prediction, sampler="ddim", inference_steps=4)).eval()
    model.fit_normalizers(torch.randn(50, 2, 7) * 3 + 1, torch.randn(50, 3, 5) * 0.5)
    fast = accelerated(model)
    g = torch.Generator().manual_seed(1)
    for batch in (1, 6):
        obs, text = torch.randn(batch, 2, 7, generator=g), torch.randn(batch, 6, generator=g)
        noise = torch.randn(batch, 3, 5, generator=g)
        for steps in (2, 4):
            want = model.predict(obs, text, noise=noise, steps=steps, sampler="ddim")
            got = fast.predict(obs, text, noise=noise, steps=steps, sampler="ddim")
            np.testing.assert_allclose(got.numpy(), want.numpy(), atol=1e-5)
            assert not torch.equal(want, model.predict(obs, text, noise=noise + 0.5, steps=steps, sampler="ddim"))
    assert sorted(fast._samplers) == [(2, 1.0), (4, 1.0)]
    assert all(isinstance(s, OnnxSampler) for s in fast._samplers.values())
    ddpm = fast.predict(obs, text, steps=4, sampler="ddpm", generator=torch.Generator().manual_seed(5))
    again = model.predict(obs, text, steps=4, sampler="ddpm", generator=torch.Generator().manual_seed(5))
    np.testing.assert_allclose(ddpm.numpy(), again.numpy(), atol=1e-5)


def test_turns_let_one_thread_in_at_a_time_and_let_go_while_released():
    from app.loop import Turns

    turns, order = Turns(), []
    a_in, b_in = threading.Event(), threading.Event()

    def b() -> None:
        with turns.held():
            order.append("b in")
            b_in.set()

    with turns.held():
        order.append("a in")
        th = threading.Thread(target=b)
        th.start()
        assert not b_in.wait(0.2)  # b waits for the turn
        with turns.released():
            assert b_in.wait(10)  # released: b takes its turn meanwhile
        order.append("a back")
    th.join(timeout=10)
    with turns.released():  # not held by this thread: nothing to let go
        pass
    assert order == ["a in", "b in", "a back"]


def test_the_default_capacity_is_what_the_measured_costs_keep_at_real_time():
    from app.capacity import PROBE_BATCH, Costs, sessions_for

    period = 1000 / 30
    # A policy batch of 1 at 3 ms, of 8 at 9 ms; 1.5 ms of physics a session; 2 cores, one
    # interpreter, which the sessions take in turns: their ticks add up on it.
    n = sessions_for(Costs(step_ms=1.5, policy_ms=3.0, policy_batch_ms=9.0, period_ms=period, cores=2))
    policy = lambda k: 3.0 + 6.0 * (k - 1) / (PROBE_BATCH - 1)  # noqa: E731
    assert n * 1.5 + policy(n) <= 0.8 * period < (n + 1) * 1.5 + policy(n + 1)
    assert n == sessions_for(Costs(step_ms=1.5, policy_ms=3.0, policy_batch_ms=9.0, period_ms=period, cores=16))
    # Per-session inference (batch 8 costs 8 x batch 1) carries fewer; a slow machine still one.
    assert sessions_for(Costs(step_ms=1.5, policy_ms=7.0, policy_batch_ms=56.0, period_ms=period, cores=2)) < n
    assert sessions_for(Costs(step_ms=80.0, policy_ms=0.0, policy_batch_ms=0.0, period_ms=period, cores=1)) == 1


def test_the_capacity_is_measured_on_the_machine(tmp_path):
    from app.bench import session_with_view, throwaway_server
    from app.capacity import measure, sessions_for
    from app.store import RecordingStore

    shared = Predictors(checkpoint_contents)
    server = throwaway_server()
    probe = session_with_view(server, str(TEXT), "probe", RecordingStore(tmp_path), shared)
    costs = measure(probe, ticks=5)
    probe.stop()
    server.stop()
    shared.close()
    assert costs.step_ms > 0 and costs.policy_batch_ms > 0 and costs.policy_ms > 0 and costs.cores >= 1
    assert 1 <= sessions_for(costs) <= 32


def test_guidance_moves_the_prediction_from_the_null_caption_the_way_the_text_does():
    """Classifier-free guidance: at scale 1 the plain prediction; at w the null-text (zeros)
    prediction plus w times the text's difference from it, in the model's own loop and the
    fused ONNX graph alike; a config's scale is the one used when a caller sets none."""
    import dataclasses

    import torch

    from pdp.policy.models import DiffusionConfig, DiffusionModel, guided
    from pdp.policy.runtime import accelerated
    from pdp.policy.transformer import TransformerConfig

    torch.manual_seed(0)
    cfg = TransformerConfig(obs_dim=7, action_dim=5, obs_horizon=2, action_horizon=3, emb=32, encoder_layers=1,
                            decoder_layers=1, heads=2, text_dim=6)
    model = DiffusionModel(cfg, DiffusionConfig(sampler="ddim", inference_steps=4)).eval()
    model.fit_normalizers(torch.randn(50, 2, 7) * 3 + 1, torch.randn(50, 3, 5) * 0.5)
    g = torch.Generator().manual_seed(1)
    x, o, text = torch.randn(4, 3, 5, generator=g), torch.randn(4, 2, 7, generator=g), torch.randn(4, 6, generator=g)
    k = torch.full((4,), 7)
    with torch.no_grad():
        cond, null = model.net(x, k, o, text), model.net(x, k, o, torch.zeros_like(text))
        torch.testing.assert_close(guided(model.net, x, k, o, text, 1.0), cond)
        torch.testing.assert_close(guided(model.net, x, k, o, text, 3.0), null + 3.0 * (cond - null),
                                   atol=1e-5, rtol=1e-5)
    noise = torch.randn(4, 3, 5, generator=g)
    plain = model.predict(o, text, noise=noise, steps=4, sampler="ddim")
    steered = model.predict(o, text, noise=noise, steps=4, sampler="ddim", guidance=3.0)
    assert not torch.allclose(plain, steered)
    fast = accelerated(model)
    np.testing.assert_allclose(fast.predict(o, text, noise=noise, steps=4, sampler="ddim", guidance=3.0).numpy(),
                               steered.numpy(), atol=1e-5)
    model.diffusion = dataclasses.replace(model.diffusion, guidance=3.0)  # a checkpoint's own scale
    torch.testing.assert_close(model.predict(o, text, noise=noise, steps=4, sampler="ddim"), steered)

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from pdp.data.dataset import STEP_FIELDS, DatasetWriter, Episode
from pdp.checkpoint import CheckpointError
from pdp.policy.checkpoint import load_policy
from pdp.policy.models import CVAEModel, DiffusionConfig, DiffusionModel, MLPModel
from pdp.policy.normalizer import RangeNormalizer
from pdp.policy.policy import SequencePolicy
from pdp.policy.train import BCTrainer, TrainConfig, autocast
from pdp.policy.transformer import DiffusionTransformer, TransformerConfig

SMALL = dict(obs_dim=6, action_dim=3, obs_horizon=2, action_horizon=3, emb=32, encoder_layers=1, decoder_layers=2)


def test_range_normalizer():
    x = torch.tensor([[0.0, 5.0, 1.0], [2.0, 7.0, 1.0]])
    n = RangeNormalizer(3).fit(x)
    y = n.normalize(x)
    assert torch.allclose(y[:, :2], torch.tensor([[-1.0, -1.0], [1.0, 1.0]]))
    assert torch.allclose(y[:, 2], torch.zeros(2))  # a constant dimension is only shifted
    assert torch.allclose(n.unnormalize(y), x)
    assert {"lo", "hi"} <= set(n.state_dict())


def test_decoder_is_causal_over_the_action_sequence():
    torch.manual_seed(0)
    net = DiffusionTransformer(TransformerConfig(**SMALL)).eval()
    obs, k = torch.randn(2, 2, 6), torch.tensor([3, 7])
    a = torch.randn(2, 3, 3)
    b = a.clone()
    b[:, 2] += 5.0  # change only the last action token
    out_a, out_b = net(a, k, obs), net(b, k, obs)
    assert torch.allclose(out_a[:, :2], out_b[:, :2], atol=1e-5)
    assert not torch.allclose(out_a[:, 2], out_b[:, 2], atol=1e-3)


def test_text_conditioning_block_b():
    torch.manual_seed(0)
    net = DiffusionTransformer(TransformerConfig(**SMALL, text_dim=8)).eval()
    a, k, obs = torch.randn(1, 3, 3), torch.tensor([2]), torch.randn(1, 2, 6)
    assert not torch.allclose(net(a, k, obs, torch.randn(1, 8)), net(a, k, obs, torch.randn(1, 8)))
    with pytest.raises(ValueError, match="text embedding"):
        net(a, k, obs)


def test_seeded_regression_value():
    torch.manual_seed(0)
    model = DiffusionModel(TransformerConfig(**SMALL))
    g = torch.Generator().manual_seed(0)
    obs, act = torch.randn(4, 2, 6, generator=g), torch.randn(4, 3, 3, generator=g)
    model.fit_normalizers(obs, act)
    model.eval()
    loss = model.loss(obs, act, generator=torch.Generator().manual_seed(1)).item()
    assert loss == pytest.approx(REGRESSION_LOSS, rel=1e-4)


REGRESSION_LOSS = 0.9360535144805908  # torch 2.14.1, CPU: a changed network changes this


def _linear_task(n=512):
    g = torch.Generator().manual_seed(0)
    obs = torch.rand(n, 2, 6, generator=g) * 2 - 1
    w = torch.randn(6, 3, generator=g)
    act = (obs[:, -1] @ w)[:, None].repeat(1, 3, 1)
    return obs, act


@pytest.mark.parametrize("kind,precision", [("diffusion", "fp32"), ("mlp", "fp32"), ("cvae", "fp32"),
                                            ("diffusion", "bf16")])
def test_models_learn_a_simple_mapping(kind, precision):
    torch.set_num_threads(1)
    torch.manual_seed(0)
    cfg = TransformerConfig(**{**SMALL, "attn_dropout": 0.0})
    model = {"diffusion": lambda: DiffusionModel(cfg, DiffusionConfig(train_steps=10, inference_steps=10)),
             "mlp": lambda: MLPModel(cfg), "cvae": lambda: CVAEModel(cfg, latent=4, beta=1e-3)}[kind]()
    obs, act = _linear_task()
    model.fit_normalizers(obs, act)
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(300):
        idx = torch.randint(0, len(obs), (64,), generator=g)
        with autocast(precision):  # bf16: as `pdp train --precision bf16` runs the forward pass
            loss = model.loss(obs[idx], act[idx], generator=g, next_obs=obs[idx, -1])
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    pred = model.predict(obs[:64], generator=torch.Generator().manual_seed(0))
    err = (pred - act[:64]).abs().mean().item()
    assert err < 0.25 * act.abs().mean().item(), err
    if kind == "diffusion":  # DDIM in fewer steps still lands near the data
        fast = model.predict(obs[:64], steps=3, sampler="ddim", generator=torch.Generator().manual_seed(0))
        assert (fast - act[:64]).abs().mean().item() < 0.35 * act.abs().mean().item()


def test_sequence_policy_timing():
    calls = []

    class Fake(MLPModel):
        def predict(self, obs, text=None, **kw):
            calls.append(obs.clone())
            return torch.arange(3 * 3, dtype=torch.float32).view(1, 3, 3) + len(calls) * 100

    model = Fake(TransformerConfig(**SMALL))
    policy = SequencePolicy(model, execute=2)
    first = policy.act(np.ones(6))
    assert np.allclose(first, [100, 101, 102]) and len(calls) == 1
    assert torch.allclose(calls[0][0, 0], calls[0][0, 1])  # history padded with the first observation
    assert np.allclose(policy.act(np.zeros(6)), [103, 104, 105]) and len(calls) == 1
    assert np.allclose(policy.act(np.zeros(6)), [200, 201, 202]) and len(calls) == 2  # executed 2, predicts again
    policy.reset()
    policy.act(np.zeros(6))
    assert len(calls) == 3
    with pytest.raises(ValueError, match="execute"):
        SequencePolicy(model, execute=4)


def test_a_restarted_episode_of_a_batch_refills_its_history_from_its_next_observation():
    """A collection restarts its envs one by one: the restarted one's history is its new
    episode's first observation, the others' run on."""

    class Oldest(MLPModel):  # predicts the oldest observation of each history
        def predict(self, obs, text=None, **kw):
            return obs[:, :1, :3]

    model = Oldest(TransformerConfig(**SMALL))
    policy = SequencePolicy(model)
    assert model.net_cfg.obs_horizon == 2
    policy.act(np.full((2, 6), 0.0))
    policy.act(np.full((2, 6), 1.0))
    policy.restart(1)
    a = policy.act(np.full((2, 6), 9.0))  # histories [1, 9] and [9, 9]
    assert np.allclose(a[0], 1.0) and np.allclose(a[1], 9.0)
    a = policy.act(np.full((2, 6), 7.0))  # [9, 7] both: the restart held for one step only
    assert np.allclose(a, 9.0)


# ----------------------------------------------------------------------------- training on a dataset
@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    return _tiny(tmp_path_factory.mktemp("ds") / "d.zarr", ("walk", "run"))


@pytest.fixture(scope="module")
def tiny_text_dataset(tmp_path_factory):
    """Three clips, one of them one-shot (kick), each with its caption."""
    return _tiny(tmp_path_factory.mktemp("ds3") / "d.zarr", ("walk", "run", "kick"))


def _tiny(path, clips):
    rng = np.random.default_rng(0)
    captions = {c: [f"a person {c}s"] for c in clips}
    w = DatasetWriter(path, {"strategy": "noisy-clean", "noise": 0.1, "control_dt": 1 / 30, "clips": list(clips),
                             "captions": captions})
    for e in range(6):
        n = 20
        steps = {k: rng.normal(size=(n, *shape)).astype(dtype) for k, (shape, dtype) in STEP_FIELDS.items()}
        q = rng.normal(size=(n, 15, 4))
        steps["body_quat"] = (q / np.linalg.norm(q, axis=-1, keepdims=True)).astype("float32")
        rq = rng.normal(size=(n, 4, 15, 4))
        steps["ref_body_quat"] = (rq / np.linalg.norm(rq, axis=-1, keepdims=True)).astype("float32")
        steps["qpos"][:, 3:7] = steps["body_quat"][:, 0]
        steps["clip"] = np.full(n, e % len(clips), dtype="int16")
        w.add(Episode(steps, clip=e % len(clips)))
    return path


def _cfg(ds, out, **kw):
    return TrainConfig(dataset=str(ds), out=str(out), task="push", steps=8, batch=16, emb=32, encoder_layers=1,
                       decoder_layers=1, checkpoint_every_s=1e9, **kw)


def test_checkpoint_holds_everything_and_loads_safely(tiny_dataset, tmp_path):
    out = tmp_path / "p.pt"
    BCTrainer(_cfg(tiny_dataset, out)).run(progress=False)
    ck = torch.load(out, weights_only=True)
    assert ck["format"] == "pdp-policy" and ck["task"] == "push" and ck["policy"] == "diffusion"
    assert {"model", "ema", "net", "diffusion", "dataset_meta", "train"} <= set(ck)
    assert "obs_norm.lo" in ck["model"] and ck["dataset_meta"]["strategy"] == "noisy-clean"
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tb = EventAccumulator(str(tmp_path / "p.tb"))  # the loss curve beside p.csv, for TensorBoard
    tb.Reload()
    assert [e.step for e in tb.Scalars("loss")] == [8]
    lineage = ck["lineage"]  # what it was made from and how: the dataset and one sitting of 8 steps
    assert lineage["parent"]["file"] == Path(tiny_dataset).name
    assert [(x["counter"], x["from"], x["to"]) for x in lineage["sittings"]] == [("steps", 0, 8)]
    assert lineage["sittings"][0]["config"]["steps"] == 8
    model, _ = load_policy(out)
    raw, _ = load_policy(out, ema=False)
    assert not torch.equal(next(model.parameters()), next(raw.parameters()))  # EMA differs from raw weights
    bad = tmp_path / "bad.pt"
    bad.write_bytes(out.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="bad.pt"):
        load_policy(bad)
    torch.save({"format": "pdp-expert"}, tmp_path / "expert.pt")
    with pytest.raises(CheckpointError, match="expected a 'pdp-policy'"):
        load_policy(tmp_path / "expert.pt")


def test_cvae_trains_on_a_dataset_with_its_beta(tiny_dataset, tmp_path):
    out = tmp_path / "c.pt"
    BCTrainer(dataclass_replace(_cfg(tiny_dataset, out), policy="cvae", beta=0.5)).run(progress=False)
    model, ck = load_policy(out)
    assert ck["policy"] == "cvae" and model.beta == 0.5
    assert model.predict(torch.zeros(2, 4, model.net_cfg.obs_dim)).shape == (2, 1, 28)


def test_text_policy_records_its_encoder(tiny_dataset, tmp_path):
    out = tmp_path / "t.pt"
    trainer = BCTrainer(dataclass_replace(_cfg(tiny_dataset, out), task="text", action_horizon=4))
    # Each sample is conditioned on a caption of its own clip.
    trainer.gen.manual_seed(5)
    idx = torch.randint(0, len(trainer.win.obs_index), (trainer.cfg.batch,), generator=trainer.gen).numpy()
    trainer.gen.manual_seed(5)
    text = trainer.batch()[2]
    clip = trainer.text_of_row[trainer.win.obs_index[idx, -1]]
    assert len(set(clip.tolist())) == 2 and torch.equal(text, trainer.text_table[clip])  # one caption per clip here
    trainer.run(progress=False)
    _, ck = load_policy(out)
    assert ck["text_encoder"]["name"] == "minilm" and ck["text_encoder"]["dim"] == 384
    assert ck["net"]["text_dim"] == 384 and ck["net"]["action_horizon"] == 4


def test_text_dropout_trains_the_null_caption_that_guidance_needs(tiny_dataset, tmp_path):
    """With ``text_dropout`` about that share of a batch's windows see the null text (zeros) and
    the rest their caption; without it a policy refuses guidance, with it the guided policy
    acts through the controller and the result names its scale."""
    from pdp.policy.controller import PolicyController

    with pytest.raises(ValueError, match="text task"):
        _cfg(tiny_dataset, tmp_path / "x.pt", text_dropout=0.2)  # a push policy has no caption to drop
    with pytest.raises(ValueError, match="text_dropout"):
        dataclass_replace(_cfg(tiny_dataset, tmp_path / "x.pt"), task="text", text_dropout=1.0)
    out = tmp_path / "cfg.pt"
    trainer = BCTrainer(dataclass_replace(_cfg(tiny_dataset, out), task="text", text_dropout=0.3, batch=400))
    text = trainer.batch()[2]
    null = (text == 0).all(1)
    assert 0.2 < null.float().mean() < 0.4, null.float().mean()
    assert (text[~null].norm(dim=1) > 0.5).all()  # the others keep their whole caption embedding
    trainer.run(progress=False)
    plain = tmp_path / "plain.pt"
    BCTrainer(dataclass_replace(_cfg(tiny_dataset, plain), task="text")).run(progress=False)
    with pytest.raises(CheckpointError, match="text-dropout"):
        PolicyController(plain, guidance=2.0)
    assert PolicyController(plain).guidance == 1.0
    guided = PolicyController(out, guidance=2.0)
    assert guided.guidance == 2.0
    guided.reset(2)
    obs_dim = guided.model.net_cfg.obs_dim
    o = torch.randn(2, 4, obs_dim)
    text = torch.from_numpy(np.stack([guided._encode("a person walks")] * 2))
    noise = torch.randn(2, guided.model.net_cfg.action_horizon, 28)
    a1 = guided.model.predict(o, text, noise=noise, steps=3, sampler="ddim", guidance=1.0)
    a2 = guided.model.predict(o, text, noise=noise, steps=3, sampler="ddim", guidance=2.0)
    assert not torch.allclose(a1, a2)


def dataclass_replace(cfg, **kw):
    import dataclasses

    return dataclasses.replace(cfg, **kw)


def test_resume_matches_an_uninterrupted_run(tiny_dataset, tmp_path):
    straight = BCTrainer(_cfg(tiny_dataset, tmp_path / "a.pt"))
    straight.run(progress=False)
    first = BCTrainer(_cfg(tiny_dataset, tmp_path / "b.pt"))
    for _ in range(3):
        first.train_step()
    first.save()
    resumed = BCTrainer(_cfg(tiny_dataset, tmp_path / "b.pt"), resume=True)
    assert resumed.step == 3
    resumed.run(progress=False)
    for p, q in zip(straight.model.parameters(), resumed.model.parameters()):
        assert torch.equal(p, q)


def test_bf16_training_runs_under_autocast_and_older_runs_resume(tiny_dataset, tmp_path):
    losses = {}
    for name, precision in (("fp32", "fp32"), ("again", "fp32"), ("bf16", "bf16")):
        trainer = BCTrainer(_cfg(tiny_dataset, tmp_path / f"{name}.pt", precision=precision))
        torch.manual_seed(0)  # the same dropout: only the precision differs
        losses[name] = trainer.train_step()
        if name == "fp32":
            fp32 = trainer
    assert losses["fp32"] == losses["again"] and losses["bf16"] != losses["fp32"] and np.isfinite(losses["bf16"])
    bf16 = trainer
    assert all(p.dtype == torch.float32 for p in bf16.model.parameters())
    # A checkpoint written before the precision option existed resumes as fp32.
    fp32.save()
    ck = torch.load(tmp_path / "fp32.pt", weights_only=True)
    del ck["train"]["config"]["precision"]
    torch.save(ck, tmp_path / "fp32.pt")
    assert BCTrainer(_cfg(tiny_dataset, tmp_path / "fp32.pt"), resume=True).step == 1
    with pytest.raises(ValueError, match="precision"):
        _cfg(tiny_dataset, tmp_path / "c.pt", precision="fp16")


def test_dropout_reaches_the_network_and_older_runs_keep_theirs(tiny_dataset, tmp_path):
    """Dropout draws from torch's global generator, the diffusion noise from the trainer's:
    with dropout 0 two different global seeds give the same loss, with 0.1 they do not."""
    losses = {}
    for drop in (0.0, 0.1):
        for seed in (1, 2):
            trainer = BCTrainer(_cfg(tiny_dataset, tmp_path / f"d{drop}-{seed}.pt", dropout=drop))
            torch.manual_seed(seed)
            losses[drop, seed] = trainer.train_step()
    assert losses[0.0, 1] == losses[0.0, 2] and losses[0.1, 1] != losses[0.1, 2]
    trainer.save()
    ck = torch.load(tmp_path / "d0.1-2.pt", weights_only=True)
    assert ck["net"]["attn_dropout"] == 0.1
    del ck["train"]["config"]["dropout"]  # a run from before the option: it had 0.1 and resumes so
    torch.save(ck, tmp_path / "d0.1-2.pt")
    assert BCTrainer(_cfg(tiny_dataset, tmp_path / "d0.1-2.pt", dropout=0.1), resume=True).step == 1
    with pytest.raises(ValueError, match=r"dropout 0\.1 \(now 0\.0\)"):  # not with today's default
        BCTrainer(_cfg(tiny_dataset, tmp_path / "d0.1-2.pt"), resume=True)
    with pytest.raises(ValueError, match="dropout"):
        _cfg(tiny_dataset, tmp_path / "c.pt", dropout=1.0)


def test_torchrun_two_cpu_ranks_end_identical(tiny_dataset, tmp_path):
    worker = Path(__file__).with_name("ddp_worker.py")
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port",
                        str(29500 + np.random.randint(1000)), str(worker), str(tiny_dataset), str(tmp_path / "ddp.pt"),
                        str(tmp_path / "params")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    a, b = torch.load(tmp_path / "params.0"), torch.load(tmp_path / "params.1")
    assert torch.equal(a, b)
    assert (tmp_path / "ddp.pt").exists()


def test_scheduler_identities():
    """Noise a sample, then denoise it with the true target: DDPM's and DDIM's steps return it."""
    from pdp.policy.models import make_scheduler

    g = torch.Generator().manual_seed(0)
    x0 = torch.rand(4, 3, 5, generator=g) * 2 - 1
    noise = torch.randn(x0.shape, generator=g)
    for sampler in ("ddpm", "ddim"):
        for prediction in ("sample", "epsilon"):
            cfg = DiffusionConfig(prediction=prediction, sampler=sampler)
            sched = make_scheduler(cfg, sampler)
            sched.set_timesteps(cfg.train_steps)
            k = sched.timesteps[0]
            x = sched.add_noise(x0, noise, k.expand(4))
            a_bar = sched.alphas_cumprod[k]
            assert torch.allclose(x, a_bar.sqrt() * x0 + (1 - a_bar).sqrt() * noise, atol=1e-6)
            for t in sched.timesteps:
                # The exact target at every step: the clean sample, or the noise that x holds.
                a_bar = sched.alphas_cumprod[t]
                eps = (x - a_bar.sqrt() * x0) / (1 - a_bar).sqrt()
                pred = x0 if prediction == "sample" else eps
                x = sched.step(pred, t, x, generator=g).prev_sample
            assert torch.allclose(x, x0, atol=1e-4), (sampler, prediction)


def test_bench_policy_cli(tiny_dataset, tmp_path, capsys):
    import json

    from pdp.cli import main

    out = tmp_path / "p.pt"
    BCTrainer(_cfg(tiny_dataset, out)).run(progress=False)
    assert main(["bench", "policy", str(out), "--repeat", "2", "--train-steps", "3", "--json", str(tmp_path / "b.json")]) == 0
    r = json.loads((tmp_path / "b.json").read_text())
    rows = {(row["sampler"], row["steps"]): row for row in r["rows"]}
    assert rows[("ddim", 2)]["ms_per_action"] > 0 and rows[("ddpm", 10)]["ms_per_action"] > 0
    assert rows[("ddpm", 100)]["ms_per_action"] is None  # beyond the 10 training steps
    assert rows[("ddim-onnx", 3)]["ms_per_prediction"] > 0 and ("ddim-onnx", 100) not in rows  # the served path
    assert {(t["precision"], t["threads"]) for t in r["training"]} >= {("fp32", 1), ("bf16", 1)}
    assert r["train_samples_per_s"] == max(t["samples_per_s"] for t in r["training"]) > 0
    assert "ms/action" in capsys.readouterr().out
    # Sampling steps beyond the 10 it was trained with: one message naming the range, not a
    # scheduler's traceback from inside the first action.
    from pdp.policy.controller import load_controller

    with pytest.raises(CheckpointError, match="sampling steps 25 out of range.*1 to 10"):
        load_controller(out, steps=25, sampler="ddim")
    assert main(["eval", "--checkpoint", str(out), "--task", "track", "--episodes", "1", "--seconds", "0.1",
                 "--sampling-steps", "0", "--quiet"]) != 0
    assert "sampling steps 0 out of range" in capsys.readouterr().err


def test_text_policy_rolls_out_per_prompt_and_embeds_each_prompt_once(tiny_text_dataset, tmp_path, monkeypatch):
    from pdp.eval.prompts import evaluate_text, read_prompts
    from pdp.policy.controller import PolicyController, load_controller

    out = tmp_path / "t.pt"
    BCTrainer(dataclass_replace(_cfg(tiny_text_dataset, out), task="text", action_horizon=4)).run(progress=False)
    actor = load_controller(out, steps=2, sampler="ddim")
    assert actor.uses_prompt and actor.prompt == "a person walks"  # the first clip's caption by default
    actor.reset(1, 0)
    for _ in range(3):
        actor.set_prompt("somebody is running fast")
    # A paraphrase conditions the policy through its nearest training caption...
    assert actor.taken_as == "a person runs" and actor.caption_for("a person strolls") == ("walk", "a person walks")
    assert np.array_equal(actor.policy.text.numpy()[0], actor._encode("a person runs"))
    # ...and every text is encoded once: the three captions and the two prompts.
    assert len(actor._embeddings) == 5
    free = load_controller(out, snap_prompts=False, steps=2, sampler="ddim")
    free.reset(1, 0)
    free.set_prompt("somebody is running fast")
    assert free.taken_as == "somebody is running fast"
    assert np.array_equal(free.policy.text.numpy()[0], free._encode("somebody is running fast"))
    asked = []
    monkeypatch.setattr(PolicyController, "set_prompt",
                        lambda self, p, _f=PolicyController.set_prompt: (asked.append(p), _f(self, p)))
    r = evaluate_text(out, {"a person walks": "walk", "someone runs": "run", "a person kicks": "kick"}, episodes=2,
                      seconds=3.0, steps=2)
    assert set(r["prompts"]) == {"a person walks", "someone runs", "a person kicks"}
    assert sum(sum(row.values()) for row in r["confusion"].values()) == 6
    rates = [v["success_rate"] for v in r["prompts"].values()]
    assert r["success_rate"] == pytest.approx(np.mean(rates))
    assert all(v["success_rate"] <= 1.0 - v["fall_rate"] for v in r["prompts"].values())  # a fall is no success
    # A one-shot prompt lasts its clip (1.53 s), then the walking caption has the last second.
    kick = r["prompts"]["a person kicks"]
    assert (kick["prompt_seconds"], kick["seconds"]) == (46 / 30, 76 / 30) and r["prompts"]["someone runs"]["seconds"] == 3
    assert asked == ["a person walks", "someone runs", "a person kicks", ""]
    # A prompt lasts as the clip it is taken as asks, as in the sandbox: the kick's caption asked of a
    # cyclic clip (a misread paraphrase) kicks once and walks on, and is judged over the kick.
    misread = evaluate_text(out, {"a person kicks": "run"}, episodes=1, seconds=3.0, steps=2)["prompts"]
    assert (misread["a person kicks"]["prompt_seconds"], misread["a person kicks"]["seconds"]) == (46 / 30, 76 / 30)
    # Walking on longer after it (--walk-after): the episode grows by that much, and its card's command says so.
    from pdp.eval.cards import policy_command, text_section

    longer = evaluate_text(out, {"a person kicks": "kick"}, episodes=1, seconds=3.0, steps=2, walk_after_s=1.2)
    assert longer["prompts"]["a person kicks"]["seconds"] == pytest.approx(82 / 30) and longer["walk_after_s"] == 1.2
    assert "--walk-after 1.2 " in policy_command("t.pt", longer) and "--walk-after" not in policy_command("t.pt", r)
    assert "1.2 s of walking" in text_section("cmd", longer) and "1 s of walking" in text_section("cmd", r)
    with pytest.raises(ValueError, match="walk after a one-shot prompt"):
        evaluate_text(out, {"a person kicks": "kick"}, episodes=1, seconds=3.0, steps=2, walk_after_s=-1.0)
    (tmp_path / "p.json").write_text('{"a person dances": "dance_a"}')
    (tmp_path / "p.txt").write_text("# clip<TAB>prompt\nkick\ta person kicks\n")
    assert read_prompts(tmp_path / "p.json") == {"a person dances": "dance_a"}
    assert read_prompts(tmp_path / "p.txt") == {"a person kicks": "kick"}
    (tmp_path / "bad.txt").write_text("kick a person kicks\n")
    with pytest.raises(ValueError, match="bad.txt:1"):
        read_prompts(tmp_path / "bad.txt")


def test_prompt_alternatives_and_the_caption_margin(tiny_dataset, tmp_path):
    from pdp.eval.prompts import alternatives, entry_clip, evaluate_text, read_prompts
    from pdp.policy.controller import load_controller

    (tmp_path / "p.txt").write_text("dance_a|dance_b\ta person dances\nwalk\ta person walks\n")
    prompts = read_prompts(tmp_path / "p.txt")
    assert prompts == {"a person dances": "dance_a|dance_b", "a person walks": "walk"}
    assert alternatives("dance_a|dance_b") == ["dance_a", "dance_b"] and alternatives("walk") == ["walk"]
    out = tmp_path / "t.pt"
    BCTrainer(dataclass_replace(_cfg(tiny_dataset, out), task="text", action_horizon=4)).run(progress=False)
    actor = load_controller(out, steps=2, sampler="ddim")
    # The margin: the nearest caption's cosine minus the nearest other clip's.
    e = actor._encode("someone runs fast")
    cos = {t: float(np.dot(e, actor._encode(t)) / np.linalg.norm(e) / np.linalg.norm(actor._encode(t)))
           for t in ("a person walks", "a person runs")}
    assert actor.caption_margin("someone runs fast") == pytest.approx(cos["a person runs"] - cos["a person walks"],
                                                                      abs=1e-5)
    assert actor.caption_margin("a person runs") > actor.caption_margin("a person moves")
    r = evaluate_text(out, {"a person walks": "run|walk", "a person runs": "dance_a", "a person crawls": "crawl"},
                      episodes=2, seconds=2.0, steps=2)
    walk, run = r["prompts"]["a person walks"], r["prompts"]["a person runs"]
    # No standing motion leads into a crawl: its episodes start crawling, the others walking.
    assert (walk["start"], run["start"], r["prompts"]["a person crawls"]["start"]) == ("walk", "walk", "crawl")
    assert entry_clip("crawl", "walk") == "crawl" and entry_clip("dance_a|dance_b", "walk") == "walk"
    assert entry_clip("kick", "walk") == "walk" and entry_clip("walk", "walk") == "walk"
    # Success is "no fall and judged one of the alternatives".
    for v, ok in ((walk, {"run", "walk"}), (run, {"dance_a"})):
        assert v["success_rate"] <= sum(n for j, n in v["judged"].items() if j in ok) / 2
        assert "margin" in v
    with pytest.raises(ValueError, match="'nosuch'"):
        evaluate_text(out, {"a person walks": "walk|nosuch"}, episodes=1, seconds=1.0, steps=2)


def test_each_episode_of_a_batch_can_hold_its_own_prompt(tiny_dataset, tmp_path, monkeypatch):
    from pdp.policy.controller import load_controller

    out = tmp_path / "t.pt"
    BCTrainer(dataclass_replace(_cfg(tiny_dataset, out), task="text", action_horizon=4)).run(progress=False)
    actor = load_controller(out, steps=2, sampler="ddim")
    actor.reset(3, 0)
    actor.set_prompts(["someone runs fast", "", "a person walks"])
    assert actor.prompt_clips == ["run", "walk", "walk"]
    assert actor.taken_as_each == ["a person runs", "a person walks", "a person walks"]
    seen = []
    real = actor.policy.predictor
    monkeypatch.setattr(actor.policy, "predictor", lambda o, text, **kw: (seen.append(text.clone()), real(o, text, **kw))[1])
    obs = np.zeros((3, actor.model.net_cfg.obs_dim), dtype=np.float32)
    actor.policy.act(obs)
    want = np.stack([actor._encode(t) for t in actor.taken_as_each])
    np.testing.assert_allclose(seen[0].numpy(), want, atol=1e-6)  # row i conditions episode i
    actor.reset(2, 0)
    actor.policy.set_text(want)  # three embeddings for a batch of two
    with pytest.raises(ValueError, match="3 text embeddings for a batch of 2"):
        actor.policy.act(obs[:2])


def test_a_chain_scores_each_prompt_and_counts_a_fall_at_the_transition_into_its_prompt():
    from pdp.character import CONTROL_DT
    from pdp.eval.chain import Stretch, score_chains

    class Judge:
        def __init__(self, labels):
            self.labels = iter(labels)

        def classify(self, features):
            return next(self.labels)

    prompts = {"a person kicks": "kick", "a person dances": "dance_a|dance_b", "a person runs": "run"}
    chains = [[Stretch("a person runs", 0, 60, 30, 60, None), Stretch("a person kicks", 60, 120, 60, 100, 100),
               Stretch("a person dances", 120, 180, 150, 180, None)],
              [Stretch("a person dances", 0, 60, 30, 60, None), Stretch("a person runs", 60, 120, 90, 120, None),
               Stretch("a person kicks", 120, 180, 120, 160, 160)]]
    body = np.zeros((2, 180, 15, 3))
    body[..., 2] = 0.9
    body[1, 70:, 0, 2] = 0.2  # the second episode falls under its second prompt (from 70)
    quat = np.tile([1.0, 0, 0, 0], (2, 180, 1))
    r = score_chains(chains, prompts, body, quat, np.full((2, 180), 0.9), Judge(["run", "kick", "dance_b", "walk"]))
    assert r["no_fall_rate"] == 0.5
    assert r["transitions"] == {"dance_a|dance_b -> run": 1, "kick -> dance_a|dance_b": 1, "run -> kick": 1,
                                "start -> dance_a|dance_b": 1, "start -> run": 1}
    assert r["falls_per_transition"] == {"dance_a|dance_b -> run": 1}
    assert r["fall_after_s"] == {"dance_a|dance_b -> run": [round(10 * CONTROL_DT, 2)]}  # 10 steps into the run
    p = r["prompts"]
    assert (p["a person runs"]["stretches"], p["a person runs"]["successes"], p["a person runs"]["falls"]) == (2, 1, 1)
    assert p["a person dances"]["successes"] == 1 and p["a person dances"]["judged"] == {"dance_b": 1, "walk": 1}
    assert p["a person kicks"]["stretches"] == 1  # the fallen episode's kick never came
    assert r["success_rate"] == 3 / 6  # run, kick, dance of the first; the second's walk-judged dance and the rest fail


def test_the_chained_text_evaluation_runs_a_tiny_policy_through_reachable_prompts(tiny_dataset, tmp_path, capsys):
    from pdp.cli import main
    from pdp.eval.chain import draw_chain
    from pdp.motion.library import MotionLibrary
    from pdp.motion.stitch import allowed

    lib = MotionLibrary.default()
    prompts = {"a person walks": "walk", "a person runs": "run", "a person kicks": "kick", "a person crawls": "crawl"}
    rng = np.random.default_rng(0)
    seen = []
    for _ in range(20):
        c = draw_chain(list(prompts), prompts, lib, rng, chain=5, prompt_s=(1.0, 2.0))
        assert [s.start for s in c[1:]] == [s.end for s in c[:-1]]
        assert all(a.prompt != b.prompt for a, b in zip(c, c[1:]))
        assert "a person crawls" not in [s.prompt for s in c]  # no standing motion leads into a crawl
        here = "walk"
        for s in c:
            assert allowed(here, prompts[s.prompt]) or prompts[s.prompt] == here
            seen.append((here, prompts[s.prompt]))
            here = "walk" if s.walk_from is not None else prompts[s.prompt]
        kicks = [s for s in c if s.prompt == "a person kicks"]
        assert all(s.walk_from - s.start == 46 and s.judged_to == s.walk_from for s in kicks)
    # A run prompt taken as the kick's caption is timed as a kick, and walking follows it.
    misread = draw_chain(list(prompts), prompts, lib, np.random.default_rng(1), chain=5, prompt_s=(1.0, 2.0),
                         taken={"a person runs": "kick"})
    runs = [s for s in misread if s.prompt == "a person runs"]
    assert runs and all(s.walk_from is not None and s.walk_from - s.start == 46 for s in runs)
    # A walk prompt comes after walking too (the start, or the walk after a kick): not only after a run.
    assert ("walk", "walk") in seen and ("run", "walk") in seen and ("walk", "kick") in seen
    out = tmp_path / "t.pt"
    BCTrainer(dataclass_replace(_cfg(tiny_dataset, out), task="text", action_horizon=4)).run(progress=False)
    (tmp_path / "p.txt").write_text("walk\ta person walks\nrun\ta person runs\n")
    assert main(["eval", "--checkpoint", str(out), "--task", "text", "--chain", "3", "--episodes", "2",
                 "--prompt-seconds", "1", "1.5", "--prompts", str(tmp_path / "p.txt"), "--sampling-steps", "2",
                 "--json", str(tmp_path / "c.json"), "--quiet"]) == 0
    import json

    r = json.loads((tmp_path / "c.json").read_text())
    assert set(r) >= {"no_fall_rate", "prompts", "falls_per_transition", "transitions", "margins"}
    assert r["chain"] == 3 and r["episodes"] == 2
    # walk and run alternate (a cyclic prompt does not follow itself): run, walk, run or walk, run, walk.
    assert set(r["transitions"]) <= {"start -> run", "run -> walk", "walk -> run"}
    assert "chains of 3 prompts" in capsys.readouterr().out


@pytest.mark.parametrize("has_bf16", [False, True])
def test_train_warns_that_bf16_is_emulated_on_a_cpu_without_it(tiny_dataset, tmp_path, monkeypatch, capsys, has_bf16):
    from pdp import cli
    from pdp.policy import train

    monkeypatch.setattr(train, "cpu_has_bf16", lambda: has_bf16)
    assert cli.main(["train", "--dataset", str(tiny_dataset), "--out", str(tmp_path / "p.pt"), "--task", "push",
                     "--steps", "2", "--batch", "8", "--emb", "32", "--encoder-layers", "1", "--decoder-layers", "1",
                     "--precision", "bf16", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert ("no bfloat16 instructions" in err) is not has_bf16, err


def test_a_warm_start_takes_the_policys_weights_and_refuses_another_network(tiny_dataset, tmp_path):
    """``init``: the fine-tune starts from the given policy's weights and normalizers (its first
    loss is the trained policy's, not a random network's) and names it in the lineage."""
    trained = tmp_path / "trained.pt"
    BCTrainer(dataclass_replace(_cfg(tiny_dataset, trained), steps=60)).run(progress=False)
    fresh = BCTrainer(_cfg(tiny_dataset, tmp_path / "fresh.pt"))
    warm = BCTrainer(_cfg(tiny_dataset, tmp_path / "warm.pt", init=str(trained)))
    source = torch.load(trained, weights_only=True)["model"]
    assert all(torch.equal(v, source[k]) for k, v in warm.model.state_dict().items())
    assert not all(torch.equal(v, source[k]) for k, v in fresh.model.state_dict().items())
    assert all(torch.equal(v, source[k]) for k, v in warm.ema.module.state_dict().items())
    torch.manual_seed(0)
    warm_loss = warm.train_step()
    torch.manual_seed(0)
    assert warm_loss < fresh.train_step()
    warm.run(progress=False)
    assert torch.load(tmp_path / "warm.pt", weights_only=True)["lineage"]["parent"]["init"]["file"] == "trained.pt"
    with pytest.raises(ValueError, match="trained.pt: its network"):
        BCTrainer(dataclass_replace(_cfg(tiny_dataset, tmp_path / "wide.pt", init=str(trained)), emb=64))
    with pytest.raises(ValueError, match="a diffusion policy"):
        BCTrainer(_cfg(tiny_dataset, tmp_path / "mlp.pt", init=str(trained), policy="mlp"))


def test_the_shipped_text_policy_takes_everyday_paraphrases_as_their_skills():
    """configs/prompts_snap_dev.txt: 45 paraphrases no caption or evaluation prompt holds. The
    shipped policy's nearest-caption snapping takes at least 40 to one of their skills (42 when
    written; a rule that ignored the prompt would get about 5)."""
    from pdp.eval.prompts import alternatives, read_prompts
    from pdp.policy.controller import load_controller

    actor = load_controller(Path(__file__).resolve().parents[1] / "checkpoints" / "text.pt")
    dev = read_prompts(Path(__file__).resolve().parents[1] / "configs" / "prompts_snap_dev.txt")
    evaluated = read_prompts(Path(__file__).resolve().parents[1] / "configs" / "prompts_text.txt")
    assert len(dev) == 45 and not set(dev) & ({t for _, t in actor.caption_pairs} | set(evaluated))
    hits = [actor.caption_for(text)[0] in alternatives(clip) for text, clip in dev.items()]
    assert sum(hits) >= 40, [t for t, h in zip(dev, hits) if not h]
    # Every skill is reached by at least four of its five.
    for clip in set(dev.values()):
        assert sum(h for (t, c), h in zip(dev.items(), hits) if c == clip) >= 4, clip

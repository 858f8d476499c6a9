"""`pdp bench policy CKPT`: milliseconds per action on one core (the torch samplers, and DDIM as
the sandbox serves it, one ONNX Runtime call a prediction: ``ddim-onnx``) and training samples
per second."""

from __future__ import annotations

import os
import platform
import time

import torch

from pdp.policy.checkpoint import load_policy
from pdp.policy.runtime import accelerated
from pdp.policy.train import PRECISIONS, autocast, make_optimizer

STEPS = (1, 2, 3, 5, 10, 100)  # 3: the DDIM steps the sandbox acts with
SERVED_STEPS = (1, 3)
"""DDIM steps timed as the sandbox serves them (each a graph traced first: 4 s for 3 steps of
``push.pt``, 15 s for 10)."""


def _time(fn, repeat: int) -> float:
    fn()  # warm-up
    start = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - start) / repeat


@torch.no_grad()
def bench_policy(path: str, *, repeat: int = 20, train_steps: int = 40, batch: int = 256) -> dict:
    model, ck = load_policy(path)
    cfg = model.net_cfg
    torch.set_num_threads(1)
    obs = torch.zeros(1, cfg.obs_horizon, cfg.obs_dim)
    text = torch.zeros(1, cfg.text_dim) if cfg.text_dim else None
    rows = []
    samplers = ("ddpm", "ddim") if model.kind == "diffusion" else ("direct",)
    for sampler in samplers:
        for steps in STEPS if model.kind == "diffusion" else (1,):
            if model.kind == "diffusion" and steps > model.diffusion.train_steps:
                rows.append({"sampler": sampler, "steps": steps, "ms_per_action": None,
                             "note": f"more than the {model.diffusion.train_steps} training steps"})
                continue
            kw = {"steps": steps, "sampler": sampler} if model.kind == "diffusion" else {}
            sec = _time(lambda: model.predict(obs, text, **kw), repeat)
            rows.append({"sampler": sampler, "steps": steps, "ms_per_prediction": 1000 * sec,
                         "ms_per_action": 1000 * sec / cfg.action_horizon})
    served = accelerated(model)
    if served is not model:  # what the sandbox runs: each DDIM prediction one ONNX Runtime call
        for steps in (s for s in SERVED_STEPS if s <= model.diffusion.train_steps):
            sec = _time(lambda: served.predict(obs, text, steps=steps, sampler="ddim"), repeat)
            rows.append({"sampler": "ddim-onnx", "steps": steps, "ms_per_prediction": 1000 * sec,
                         "ms_per_action": 1000 * sec / cfg.action_horizon})
    # One thread and all (up to 2): what a second intra-op thread buys at this network's size.
    threads = sorted({1, min(2, os.cpu_count() or 1)})
    training = []
    for p in PRECISIONS:
        for n in threads:
            torch.set_num_threads(n)
            training.append({"precision": p, "threads": n, "samples_per_s": _train_rate(model, cfg, p, batch, train_steps)})
    best = max(training, key=lambda t: t["samples_per_s"])
    return {"checkpoint": str(path), "policy": model.kind, "task": ck["task"],
            "parameters": sum(p.numel() for p in model.parameters()), "net": ck["net"], "rows": rows,
            "training": training, "train_samples_per_s": best["samples_per_s"],
            "train_batch": batch, "train_best": {"precision": best["precision"], "threads": best["threads"]},
            "machine": f"{platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}"}


def _train_rate(model, cfg, precision: str, batch: int, steps: int) -> float:
    """Training samples per second of ``model`` on random batches (``pdp train``'s step but
    for drawing the batch and the EMA update, ~3.5 ms of ~100 together on the text policy)."""
    with torch.enable_grad():
        model.train()
        opt = make_optimizer(model, 1e-5, 1e-3)
        o = torch.randn(batch, cfg.obs_horizon, cfg.obs_dim)
        a = torch.randn(batch, cfg.action_horizon, cfg.action_dim)
        t = torch.randn(batch, cfg.text_dim) if cfg.text_dim else None
        nxt = torch.randn(batch, cfg.obs_dim)

        def step():
            with autocast(precision):
                loss = model.loss(o, a, t, next_obs=nxt)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()

        return batch / _time(step, max(3, steps))


def format_table(r: dict) -> str:
    lines = [f"{r['checkpoint']}: {r['policy']} ({r['parameters'] / 1e6:.2f} M parameters, emb {r['net']['emb']}, "
             f"{r['net']['encoder_layers']}+{r['net']['decoder_layers']} layers, To={r['net']['obs_horizon']}, "
             f"Ta={r['net']['action_horizon']})",
             f"{'sampler':<10} {'steps':>5} {'ms/action (1 core)':>20} {'ms/prediction':>14}"]
    for row in r["rows"]:
        if row["ms_per_action"] is None:
            lines.append(f"{row['sampler']:<10} {row['steps']:>5} {'n/a (' + row['note'] + ')':>20}")
            continue
        lines.append(f"{row['sampler']:<10} {row['steps']:>5} {row['ms_per_action']:>20.2f} {row['ms_per_prediction']:>14.2f}")
    drop = r["net"].get("attn_dropout", 0.1)
    lines.append(f"training, batch {r['train_batch']}, dropout {drop:g} ({r['machine']}):")
    for t in r["training"]:
        lines.append(f"  {t['precision']:<5} {t['threads']} thread{'s' if t['threads'] > 1 else ' '} "
                     f"{t['samples_per_s']:>8,.0f} samples/s")
    return "\n".join(lines)

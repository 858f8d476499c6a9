"""The network-size table's measurements of a trained policy (its parameters, training
throughput and final loss from its log, and the time it takes per action on one core), and
the training time a policy's log records."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np


def training_seconds(log: Path) -> float:
    """Training seconds in a policy's CSV log (the sittings' last wall_s, summed); 0 without one."""
    if not log.exists():
        return 0.0
    total, prev = 0.0, 0.0
    with log.open() as f:
        for row in csv.DictReader(f):
            wall = float(row["wall_s"])
            if wall < prev:  # a new sitting restarts the clock
                total += prev
            prev = wall
    return total + prev


def network_bench(ckpt: Path, *, batch: int, sampling_steps: int, sampler: str, repeat: int = 20) -> dict:
    """A trained policy's ``parameters``, training ``samples_per_s`` (its log's steps of
    ``batch`` over its training time), ``final_loss`` (the mean of the log's last 10 rows) and
    ``ms_per_action`` (one prediction on one core, over the actions it plans)."""
    import torch

    from pdp.policy.bench import _time
    from pdp.policy.checkpoint import load_policy

    log_path = ckpt.with_suffix(".csv")
    with log_path.open() as f:
        log = list(csv.DictReader(f))
    model, _ = load_policy(ckpt)
    cfg = model.net_cfg
    obs = torch.zeros(1, cfg.obs_horizon, cfg.obs_dim)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with torch.no_grad():
            seconds = _time(lambda: model.predict(obs, None, steps=sampling_steps, sampler=sampler), repeat)
    finally:
        torch.set_num_threads(threads)
    return {"parameters": sum(p.numel() for p in model.parameters()),
            "samples_per_s": float(log[-1]["step"]) * batch / max(training_seconds(log_path), 1e-9),
            "final_loss": float(np.mean([float(r["loss"]) for r in log[-10:]])),
            "ms_per_action": 1e3 * seconds / cfg.action_horizon}

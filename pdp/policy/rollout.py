"""Running a behaviour-cloned policy in simulation, one Policy per env, batched stepping.

The policy outputs absolute PD targets; the tracking envs expect residuals around the
reference, so each step converts targets to residuals with the envs' action scale. The
observation is built from the live state with the same function as from dataset rows.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import torch

from pdp.data.collect import state_rows
from pdp.data.observations import observation
from pdp.expert.task import body_distance
from pdp.expert.train import build_tables
from pdp.expert.vecenv import PushConfig, TaskConfig, VecTrackingEnv
from pdp.policy.checkpoint import load_policy
from pdp.policy.policy import SequencePolicy

FAIL_DISTANCE = 0.5


@torch.no_grad()
def evaluate_policy(path, *, clips: list[str] | None = None, episodes: int = 20, seconds: float = 10.0,
                    seed: int = 0, pushes: bool = False, **predict_kwargs) -> dict:
    """Success rate (mean body distance to the reference under 0.5 m throughout) and MPJPE of a
    policy tracking its dataset's clips from random start times."""
    model, ck = load_policy(path)
    torch.set_num_threads(1)
    task = ck["task"]
    clip_names = tuple(clips or ck["dataset_meta"]["clips"])
    tables = build_tables(clip_names, 1.0 / 30.0, seconds)
    cfg = TaskConfig(terminate_distance=np.inf, horizon_s=seconds, push=PushConfig(enabled=pushes))
    venv = VecTrackingEnv(tables, episodes, config=cfg, threads=min(2, os.cpu_count() or 1), seed=seed)
    if not pushes:
        venv.next_push[:] = np.inf
    policies = [SequencePolicy(model, seed=seed + i, **predict_kwargs) for i in range(episodes)]
    limit = np.array([venv._max_steps[c][j] for c, j in zip(venv.clip, venv.start)])
    active = np.ones(episodes, dtype=bool)
    failed = np.zeros(episodes, dtype=bool)
    err, frames = 0.0, 0
    for step in range(int(limit.max())):
        obs = observation(task, state_rows(venv))
        targets = np.stack([p.act(o) for p, o in zip(policies, obs)])
        result = venv.step((targets - venv._ref("qpos", 1)[:, 7:]) / cfg.action_scale)
        mean_d, _ = body_distance(result.body_pos, result.ref_body_pos)
        now_failed = active & (mean_d > FAIL_DISTANCE)
        failed |= now_failed
        tracked = active & ~now_failed
        b, r = result.body_pos, result.ref_body_pos
        local = np.linalg.norm((b - b[:, :1]) - (r - r[:, :1]), axis=-1).mean(-1)
        err += float(local[tracked].sum())
        frames += int(tracked.sum())
        active &= ~now_failed & (step + 1 < limit)
        if not active.any():
            break
    venv.close()
    return {"success_rate": float(np.mean(~failed)), "mpjpe_mm": 1000.0 * err / max(1, frames),
            "episodes": episodes, "clips": list(clip_names), "task": task, "checkpoint": str(path),
            "predict": dataclasses.asdict(model.diffusion) if hasattr(model, "diffusion") else None}

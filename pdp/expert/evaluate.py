"""Evaluating an expert: success rate and tracking errors over episodes from random clip times.

An episode runs the clip's full length from its start time (cyclic clips: 10 s of looping)
with the expert's deterministic action (plus optional Gaussian action noise, and optionally
one random horizontal pelvis push). It fails when the mean distance between the bodies and
their reference exceeds 0.5 m at any step (the PHC criterion); it survives when the pelvis
never drops below the fall height (0.5 m), the criterion for pushes. Errors are averaged over the
tracked frames of all episodes, up to a failure: root-relative MPJPE compares body positions
relative to the pelvis, global MPJPE the world positions (mm).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import torch

from pdp.character import TOTAL_MASS
from pdp.expert.checkpoint import EXPERT_FORMAT, CheckpointError, load_checkpoint
from pdp.expert.ppo import ActorCritic
from pdp.expert.task import body_distance
from pdp.expert.vecenv import VecTrackingEnv
from pdp.sim.env import GRAVITY

FAIL_DISTANCE = 0.5
PUSH_DURATION = 0.3


def load_expert(path: str | Path):
    """(model, config) of an expert file (or a run folder holding expert.pt)."""
    from pdp.expert.train import ExpertConfig, build_model

    path = Path(path)
    if path.is_dir():
        path = path / "expert.pt"
    ck = load_checkpoint(path, expect=EXPERT_FORMAT)
    try:
        cfg = ExpertConfig.from_dict(ck["config"])
        model = build_model(cfg, int(ck["obs_size"]))
        model.load_state_dict(ck["model"])
    except (KeyError, TypeError, RuntimeError) as e:
        raise CheckpointError(f"{path}: an expert file from an incompatible version ({e})") from None
    model.eval()
    return model, cfg


@torch.no_grad()
def evaluate_expert(path: str | Path, *, episodes: int = 100, action_noise: float = 0.0, push_fraction: float = 0.0,
                    seed: int = 0, clips: list[str] | None = None, model: ActorCritic | None = None,
                    cfg=None) -> dict:
    from pdp.expert.train import build_tables

    if model is None:
        model, cfg = load_expert(path)
    torch.set_num_threads(1)
    clip_names = tuple(clips) if clips else cfg.clips
    task_cfg = dataclasses.replace(cfg.task, terminate_distance=np.inf)
    tables = build_tables(clip_names, 1.0 / 30.0, cfg.task.horizon_s)
    venv = VecTrackingEnv(tables, episodes, config=task_cfg, threads=min(2, os.cpu_count() or 1), seed=seed)
    rng = np.random.default_rng(seed + 1)
    # Starts spread over the clips in proportion to their length, each at a random time.
    clip_idx = rng.choice(len(tables), size=episodes, p=venv._weights)
    starts = np.array([rng.integers(tables[c].num_starts) for c in clip_idx])
    venv.reset(np.ones(episodes, dtype=bool), clip=clip_idx, start=starts)
    venv.next_push[:] = np.inf
    limit = np.array([tables[c].max_steps[j] for c, j in zip(clip_idx, starts)])
    push_step = np.full(episodes, -1)
    if push_fraction > 0:
        # One push per episode at a random time, leaving 6 s to recover where the clip allows.
        earliest = np.minimum(30, limit - 1)  # 1 s in
        latest = np.maximum(earliest + 1, limit - 180)
        push_step = rng.integers(earliest, latest)
        push_angle = rng.uniform(-np.pi, np.pi, episodes)
    active = np.ones(episodes, dtype=bool)  # still tracking
    alive = np.ones(episodes, dtype=bool)  # not fallen (runs on after tracking fails)
    failed = np.zeros(episodes, dtype=bool)
    fell = np.zeros(episodes, dtype=bool)
    err_local, err_global, frames = 0.0, 0.0, 0
    length = np.zeros(episodes, dtype=int)
    obs = venv.observe()
    for step in range(int(limit.max())):
        for i in np.flatnonzero(alive & (push_step == step)):
            f = push_fraction * TOTAL_MASS * GRAVITY
            venv.envs[i].push(f * np.array([np.cos(push_angle[i]), np.sin(push_angle[i])]), PUSH_DURATION)
        action = model.act(torch.from_numpy(obs)).numpy()
        if action_noise > 0:
            action = action + rng.normal(0.0, action_noise, size=action.shape)
        result = venv.step(action)
        body, ref = result.body_pos, result.ref_body_pos  # the state this step reached
        mean_d, _ = body_distance(body, ref)
        now_failed = active & (mean_d > FAIL_DISTANCE)
        failed |= now_failed
        tracked = active & ~now_failed
        loc = np.linalg.norm((body - body[:, :1]) - (ref - ref[:, :1]), axis=-1).mean(-1)
        glob = np.linalg.norm(body - ref, axis=-1).mean(-1)
        err_local += float(loc[tracked].sum())
        err_global += float(glob[tracked].sum())
        frames += int(tracked.sum())
        length += active
        now_fell = alive & (body[:, 0, 2] < venv.envs[0].config.fall_height)
        fell |= now_fell
        active &= ~now_failed & (step + 1 < limit)
        alive &= ~now_fell & (step + 1 < limit)
        obs = result.obs
        if not alive.any():
            break
    venv.close()
    return {
        "success_rate": float(np.mean(~failed)),
        "survival_rate": float(np.mean(~fell)),
        "mpjpe_mm": 1000.0 * err_local / max(1, frames),
        "g_mpjpe_mm": 1000.0 * err_global / max(1, frames),
        "episode_length_s": float(length.mean() / 30.0),
        "episodes": int(episodes),
        "clips": list(clip_names),
        "action_noise": action_noise,
        "push_fraction": push_fraction,
        "seed": seed,
        "checkpoint": str(path),
    }


def format_result(r: dict) -> str:
    return (f"{', '.join(r['clips'])}: success {100 * r['success_rate']:.1f} % of {r['episodes']} episodes "
            f"(survival {100 * r['survival_rate']:.1f} %), "
            f"MPJPE {r['mpjpe_mm']:.1f} mm (global {r['g_mpjpe_mm']:.1f} mm), "
            f"mean episode {r['episode_length_s']:.2f} s "
            f"(action noise {r['action_noise']}, push {r['push_fraction']})")

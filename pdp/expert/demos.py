"""Demonstrations for an expert in training: observations, and the actions to take at them.

Some starts an expert never recovers from, though a search over corrections of its actions
finds episodes that do (``scripts/start_feasibility.py``): PPO's exploration, white noise at
each step, did not find the way out. The search records its best corrected episode as a
demonstration; ``pdp train-expert --demos`` adds a behaviour-cloning term on the actor's mean at
those observations to PPO's loss (``PPOConfig.demo_coef``), so the policy gets through the start
and PPO goes on from there.

A file holds raw observations (the policy normalizes them itself) and actions in policy units.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pdp.checkpoint import CheckpointError, load_checkpoint, save_atomic

DEMO_FORMAT = "pdp-expert-demos"


def save_demos(path: str | Path, obs: np.ndarray, actions: np.ndarray, meta: dict) -> Path:
    """Write (T, D) observations and (T, A) actions, with what recorded them, atomically."""
    import torch

    obs, actions = np.asarray(obs, dtype=np.float32), np.asarray(actions, dtype=np.float32)
    if obs.ndim != 2 or actions.ndim != 2 or len(obs) != len(actions) or not len(obs):
        raise ValueError(f"demonstrations need (T, D) observations and (T, A) actions, "
                         f"got {obs.shape}, {actions.shape}")
    return save_atomic({"format": DEMO_FORMAT, "version": 1, "obs": torch.from_numpy(obs),
                        "actions": torch.from_numpy(actions), "meta": meta}, path)


def load_demos(paths: tuple[str, ...] | list[str], obs_size: int, act_size: int) -> dict:
    """The demonstrations of ``paths``, concatenated: {"obs": (M, obs_size), "actions": (M, act_size)}
    float32 tensors. A file whose sizes are not the policy's is a clear error naming it."""
    import torch

    obs, actions = [], []
    for path in paths:
        d = load_checkpoint(path, expect=DEMO_FORMAT)
        o, a = d.get("obs"), d.get("actions")
        if not (isinstance(o, torch.Tensor) and isinstance(a, torch.Tensor) and o.ndim == 2 and a.ndim == 2
                and len(o) == len(a)):
            raise CheckpointError(f"{path}: its obs and actions are not (T, D) and (T, A) tensors of one length")
        if o.shape[1] != obs_size or a.shape[1] != act_size:
            raise CheckpointError(f"{path}: demonstrations of {o.shape[1]} observation and {a.shape[1]} action values; "
                                  f"this expert has {obs_size} and {act_size} (record them with an expert of the "
                                  "same task settings)")
        obs.append(o.float())
        actions.append(a.float())
    return {"obs": torch.cat(obs), "actions": torch.cat(actions)}

"""Windows for behaviour cloning: To observations of history and Ta actions ahead.

For a step t of an episode [start, end) the window holds the observations of steps
t-To+1 .. t and the actions of steps t .. t+Ta-1. Near the episode's start the history
repeats its first step; near the end the action sequence repeats its last action, and a
mask marks those padded actions (the paper's convention: the policy sees real history and
learns to hold the last action).
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Windows:
    obs_index: np.ndarray  # (N, To) rows of the observation history, oldest first
    action_index: np.ndarray  # (N, Ta) rows of the actions to predict
    action_valid: np.ndarray  # (N, Ta) False where the action is padding past the episode end


def windows(episode_starts: np.ndarray, episode_ends: np.ndarray, obs_horizon: int, action_horizon: int) -> Windows:
    """One window per step of every episode (episodes given as [start, end) row bounds)."""
    if obs_horizon < 1 or action_horizon < 1:
        raise ValueError(f"horizons must be >= 1, got To={obs_horizon}, Ta={action_horizon}")
    lengths = episode_ends - episode_starts
    t = np.concatenate([np.arange(s, e) for s, e in zip(episode_starts, episode_ends)]) if len(lengths) else np.zeros(0, int)
    start = np.repeat(episode_starts, lengths)
    end = np.repeat(episode_ends, lengths)
    obs = np.maximum(t[:, None] + np.arange(-obs_horizon + 1, 1), start[:, None])
    raw = t[:, None] + np.arange(action_horizon)
    act = np.minimum(raw, end[:, None] - 1)
    return Windows(obs, act, raw < end[:, None])

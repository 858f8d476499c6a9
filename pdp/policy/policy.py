"""The one Policy contract the sandbox, the evaluator and the collector drive.

    policy.reset()                      # new episode: clear history and queued actions
    action = policy.act(observation)    # (Do,) -> (Da,), once per control step

Timing, for observation horizon To, prediction horizon Ta and Te executed actions:

    step:         t-3  t-2  t-1   t    t+1  t+2 ...
    observations:  o    o    o    o                    <- the last To observations (padded by
    predicted:                    a    a    a  ...        repeating the first one)
    executed:                     a    a  (Te of the Ta, then predict again)

An action sequence is predicted when the queue is empty; the next Te actions of it are
executed one per step.
"""

from __future__ import annotations

import collections
from typing import Protocol

import numpy as np
import torch


class Policy(Protocol):
    obs_horizon: int
    action_horizon: int

    def reset(self) -> None: ...

    def act(self, observation: np.ndarray) -> np.ndarray: ...


class SequencePolicy:
    """A BC model (``predict(obs (1, To, Do), text) -> (1, Ta, Da)``) behind the Policy contract."""

    def __init__(self, model, *, execute: int | None = None, text_embedding: np.ndarray | None = None,
                 seed: int = 0, predictor=None, **predict_kwargs) -> None:
        """``predictor``: what computes the predictions (``model.predict``'s signature; default
        the model itself), e.g. a server's batch of every session's calls of one control tick."""
        self.model = model.eval()
        self.predictor = predictor or self.model.predict
        cfg = model.net_cfg
        self.obs_horizon, self.action_horizon = cfg.obs_horizon, cfg.action_horizon
        self.execute = execute or cfg.action_horizon
        if not 1 <= self.execute <= self.action_horizon:
            raise ValueError(f"execute must be in [1, {self.action_horizon}], got {self.execute}")
        self.predict_kwargs = predict_kwargs
        self.generator = torch.Generator().manual_seed(seed)
        self.set_text(text_embedding)
        self.reset()

    def set_text(self, embedding: np.ndarray | None) -> None:
        """The task's text embedding (computed once per prompt, not every step): (D,) for the
        whole batch, or (N, D), one per episode. The queued actions are dropped, so the next
        step predicts anew under it."""
        if embedding is None:
            self.text = None
        else:
            e = torch.as_tensor(np.asarray(embedding), dtype=torch.float32)
            self.text = e.reshape(1, -1) if e.ndim == 1 else e
        self.queue: collections.deque = collections.deque()

    def reset(self) -> None:
        self.history: collections.deque = collections.deque(maxlen=self.obs_horizon)
        self.queue = collections.deque()
        self.fresh: set[int] = set()

    def restart(self, i: int) -> None:
        """Episode ``i`` of the batch starts anew (a collection restarts its envs one by one):
        its history refills from its next observation, as a first step's does. The queued
        actions of the whole batch are dropped, so the next step predicts anew."""
        self.fresh.add(int(i))
        self.queue = collections.deque()

    def act(self, observation: np.ndarray) -> np.ndarray:
        """The next action (Da,) for one observation (Do,), or (N, Da) for a batch of N
        episodes stepped together (N, Do): one prediction serves the whole batch."""
        obs = np.asarray(observation, dtype=np.float32)
        batch = obs if obs.ndim == 2 else obs[None]
        if not self.history:
            self.history.extend([batch] * self.obs_horizon)
        else:
            self.history.append(batch)
            if self.fresh:
                anew = np.zeros(len(batch), dtype=bool)
                anew[sorted(self.fresh)] = True
                self.history = collections.deque([np.where(anew[:, None], batch, h) for h in self.history],
                                                 maxlen=self.obs_horizon)
        self.fresh = set()
        if not self.queue:
            o = torch.from_numpy(np.stack(self.history, axis=1))  # (N, To, Do)
            text = None if self.text is None else self.text.expand(len(o), -1) if len(self.text) == 1 else self.text
            if text is not None and len(text) != len(o):
                raise ValueError(f"{len(text)} text embeddings for a batch of {len(o)} episodes")
            if getattr(self.model, "kind", "") == "diffusion":  # this episode's own noise, wherever it is denoised
                noise = torch.randn((len(o), self.model.net_cfg.action_horizon, self.model.net_cfg.action_dim),
                                    generator=self.generator)
                seq = self.predictor(o, text, generator=self.generator, noise=noise, **self.predict_kwargs)
            else:
                seq = self.predictor(o, text, generator=self.generator, **self.predict_kwargs)
            seq = seq.numpy()
            self.queue.extend(seq[:, : self.execute].transpose(1, 0, 2))  # Te arrays of (N, Da)
        action = self.queue.popleft().astype(np.float64)
        return action if obs.ndim == 2 else action[0]

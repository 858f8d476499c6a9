"""A PPO expert behind the controller contract (``pdp.sim.controller``): it observes the
simulator's rows through its own tracking observation and adds its residual action to the
reference's next pose."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from pdp.checkpoint import load_checkpoint
from pdp.expert.checkpoint import EXPERT_FORMAT, expert_file, expert_from
from pdp.sim import terms


class ExpertController:
    """An expert file's deterministic policy: absolute PD targets = the reference's next joint
    angles + ``action_scale`` x its mean action."""

    uses_prompt = False

    def __init__(self, path: str | Path, *, contents: dict | None = None) -> None:
        """``contents``: the file's dict when the caller read it already (else it is read)."""
        path = expert_file(path)
        self.path = str(path)
        ck = load_checkpoint(path, expect=EXPERT_FORMAT) if contents is None else contents
        self.model, self.config = expert_from(ck, path)
        self.clips = list(self.config.clips)
        self.tracking = self.config.tracking
        self.tracks_any = not self.tracking.phase  # the reference ahead alone: any clip (the universal tracker)
        self.action_scale = self.config.action_scale

    def reset(self, n: int = 1, seed: int = 0) -> None:
        """Nothing to clear: an expert keeps no history (its observation is the state and the
        reference ahead)."""

    def restart(self, i: int) -> None:
        """Nothing to clear for episode ``i`` either."""

    def features(self, rows: dict[str, np.ndarray]) -> np.ndarray:
        """(N, D) the expert's observation of the rows (``terms.observation``)."""
        ahead = [k - 1 for k in terms.LOOKAHEAD]  # rows hold the reference 1, 2, ... steps ahead
        flag = rows["push_flag"] if self.tracking.push.enabled else None
        return terms.observation(rows["qpos"], rows["qvel"], rows["body_pos"], rows["ref_qpos"][:, ahead],
                                 rows["ref_body_pos"][:, ahead], rows["phase"] if self.tracking.phase else None, flag,
                                 self.tracking.heading)

    @torch.no_grad()
    def residual(self, obs: np.ndarray) -> np.ndarray:
        """(N, 28) the mean action (policy units) for observations ``obs``."""
        return self.model.act(torch.from_numpy(obs)).numpy().astype(np.float64)

    def targets(self, rows: dict[str, np.ndarray], residual: np.ndarray) -> np.ndarray:
        """(N, 28) PD targets of a residual action (policy units) around the next reference pose."""
        return rows["ref_qpos"][:, 0, 7:] + self.action_scale * residual

    def act(self, rows: dict[str, np.ndarray]) -> np.ndarray:
        return self.targets(rows, self.residual(self.features(rows)))

"""The training curriculum: where an expert's training episodes start. Only training passes it
to the tracking simulator (``TrainingStarts`` is its start sampler); whoever else drives an
expert (evaluation, collection, the sandbox) picks its own starts.

- **Entries**: a share of the episodes start in a pose of another clip and enter this motion,
  as a text policy does when the prompt changes.
- **Failure focus**: a share of the random starts go shortly before where recent episodes
  failed (``FailureFocus``).
- **Blended starts**: some focused starts begin between the reference's state and one the
  expert reached there itself (``VisitedStates``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pdp.motion.rotations import quat_slerp
from pdp.sim.reference import ReferenceTable, entry_start
from pdp.sim.tracking import Start, TrackingSim


@dataclasses.dataclass(frozen=True)
class CurriculumConfig:
    """Where training episodes start."""

    entry_clips: tuple[str, ...] = ()
    """Clips whose poses start ``entry_fraction`` of the episodes: the character, in a pose of
    one of them (any frame, with its velocities), enters this expert's motion, as a text policy
    does when the prompt changes; a one-shot clip's reference then starts at its beginning."""
    entry_fraction: float = 0.0
    focus_fraction: float = 0.0
    """Fraction of the random resets that start shortly before a frame where recent training
    episodes failed, drawn in proportion to those failures (``FailureFocus``), instead of at a
    uniform random frame: practice goes where the expert still falls (dance_b's second hop),
    not to the stretches it already follows. 0: off."""
    focus_lead_s: float = 1.0
    """Such a start lies uniformly up to this long before its counted frame."""
    focus_on: str = "failure"
    """The frame a failed episode counts at: "failure", the frame where it lost the reference
    (practice leads up to the hard stretch), or "start", the frame it started from. Some starts
    fail however the expert got there before: dance_b's expert follows its second hop from
    every other start but falls from those at 1.03-1.20 s, a pose and speed (turning +0.84
    rad/s) unlike its own on the way there (-0.8 to -1.7 rad/s), and these starts end within
    0.75 s, so practice from them is about 0.8 % of the samples unless they are drawn again.
    (3.4 M samples of it did not cure those: PPO found next to no successful episode there.)"""
    blend_starts: float = 0.0
    """Fraction of the focused starts (``focus_fraction``) that begin between the reference's
    state at their frame and a state the expert itself reached there in an earlier training
    episode (``VisitedStates``), at a uniform random weight: stepping stones from the states the
    expert handles to the reference's own, which it may not (dance_b's expert follows its second
    hop from its own state at 1.10 s, and from halfway to the reference's, but not from the
    reference's, whose pelvis is rolled 15 deg the other way). 0: off."""

    def __post_init__(self) -> None:
        if not 0 <= self.focus_fraction <= 1:
            raise ValueError(f"focus_fraction must be in [0, 1], got {self.focus_fraction}")
        if not self.focus_lead_s >= 0:
            raise ValueError(f"focus_lead_s must be >= 0, got {self.focus_lead_s}")
        if not 0 <= self.blend_starts <= 1:
            raise ValueError(f"blend_starts must be in [0, 1], got {self.blend_starts}")
        if self.blend_starts > 0 and self.focus_fraction == 0:
            raise ValueError("blend_starts > 0 blends the focused starts: set focus_fraction too")
        if self.focus_on not in ("failure", "start"):
            raise ValueError(f"focus_on must be 'failure' or 'start', got {self.focus_on!r}")
        if not 0 <= self.entry_fraction <= 1:
            raise ValueError(f"entry_fraction must be in [0, 1], got {self.entry_fraction}")
        if self.entry_fraction > 0 and not self.entry_clips:
            raise ValueError("entry_fraction > 0 needs entry_clips to take the start poses from")


class FailureFocus:
    """Where recent training episodes failed (or started from, ``CurriculumConfig.focus_on``): a
    count per start frame of every clip (a cyclic clip's failure frame taken modulo its cycle, a
    one-shot clip's clipped to its last start), each count decaying by ``DECAY`` per later
    failure, so it holds about the last ``MEMORY`` failures and follows the expert as it
    improves."""

    MEMORY = 2000
    DECAY = 1.0 - 1.0 / MEMORY

    def __init__(self, tables: list[ReferenceTable], lead_steps: int) -> None:
        self.tables, self.lead_steps = tables, lead_steps
        self.offset = np.cumsum([0] + [t.num_starts for t in tables])
        self.counts = np.zeros(self.offset[-1])

    def record(self, clip: np.ndarray, frame: np.ndarray) -> None:
        """Failures of clips ``clip`` (indices) at reference frames ``frame``."""
        n = np.array([self.tables[c].num_starts for c in clip])
        loop = np.array([self.tables[c].loop for c in clip], dtype=bool)
        f = np.where(loop, frame % n, np.minimum(frame, n - 1))
        self.counts *= self.DECAY ** len(f)
        np.add.at(self.counts, self.offset[clip] + f, 1.0)

    def draw(self, c: int, rng: np.random.Generator) -> int | None:
        """A start frame of clip ``c`` up to ``lead_steps`` before a failure drawn in proportion
        to the counts; None while the clip has none."""
        counts = self.counts[self.offset[c]:self.offset[c + 1]]
        total = counts.sum()
        if total <= 0:
            return None
        f = int(rng.choice(len(counts), p=counts / total)) - int(rng.integers(self.lead_steps + 1))
        return f % len(counts) if self.tables[c].loop else max(f, 0)


def blend_state(ref_qpos: np.ndarray, ref_qvel: np.ndarray, qpos: np.ndarray, qvel: np.ndarray,
                w: float) -> tuple[np.ndarray, np.ndarray]:
    """The state a fraction ``w`` of the way from the reference's (``ref_qpos``, ``ref_qvel``) to
    another at the same frame: the pelvis over the reference's (x, y), its height, the joint
    angles and all velocities interpolated, its orientation slerped."""
    q = (1.0 - w) * ref_qpos + w * qpos
    q[:2] = ref_qpos[:2]
    q[3:7] = quat_slerp(ref_qpos[None, 3:7], qpos[None, 3:7], np.array([w]))[0]
    return q, (1.0 - w) * ref_qvel + w * qvel


class VisitedStates:
    """The latest state the expert reached at each start frame of every clip, for
    ``CurriculumConfig.blend_starts``: taken from episodes at least ``MIN_STEPS`` steps after
    their start (so not the reference's own state) while they track (mean body distance under
    ``TRACKING_M``), on a clip's first pass (frames below its number of starts: later cycles
    of a loop are moved by its cycle transform), not entering from another clip's pose."""

    MIN_STEPS = 15
    TRACKING_M = 0.2

    def __init__(self, tables: list[ReferenceTable], nq: int, nv: int) -> None:
        self.offset = np.cumsum([0] + [t.num_starts for t in tables])
        self.num_starts = np.diff(self.offset)
        self.qpos = np.zeros((self.offset[-1], nq))
        self.qvel = np.zeros((self.offset[-1], nv))
        self.seen = np.zeros(self.offset[-1], dtype=bool)

    def record(self, clip, frame, step_count, mean_dist, entering, qpos, qvel) -> None:
        keep = ((step_count >= self.MIN_STEPS) & (frame < self.num_starts[clip]) & (mean_dist < self.TRACKING_M)
                & ~entering)
        k = self.offset[clip[keep]] + frame[keep]
        self.qpos[k], self.qvel[k], self.seen[k] = qpos[keep], qvel[keep], True

    def get(self, c: int, j: int) -> tuple[np.ndarray, np.ndarray] | None:
        k = self.offset[c] + j
        return (self.qpos[k], self.qvel[k]) if self.seen[k] else None

    def state(self) -> dict:
        return {"qpos": self.qpos.copy(), "qvel": self.qvel.copy(), "seen": self.seen.copy()}

    def load(self, state: dict | None) -> None:
        if state is not None:  # states saved before blend starts: none visited
            self.qpos, self.qvel = np.array(state["qpos"]), np.array(state["qvel"])
            self.seen = np.array(state["seen"], dtype=bool)


class TrainingStarts:
    """The curriculum as the tracking simulator's start sampler (``pdp.sim.tracking``)."""

    def __init__(self, config: CurriculumConfig, tables: list[ReferenceTable], entry_tables: list[ReferenceTable],
                 *, dt: float, nq: int, nv: int) -> None:
        """``entry_tables``: the poses that ``config.entry_fraction`` of the random resets start
        from (the reference tables of ``config.entry_clips``)."""
        if config.entry_fraction > 0 and not entry_tables:
            raise ValueError("config.entry_fraction > 0: pass entry_tables (the poses to start from)")
        self.config, self.entry_tables = config, entry_tables
        self.focus = FailureFocus(tables, round(config.focus_lead_s / dt))
        self.visited = VisitedStates(tables, nq, nv)

    def draw(self, sim: TrackingSim, rng: np.random.Generator, clip: int | None = None) -> Start:
        cfg = self.config
        c = int(rng.choice(len(sim.tables), p=sim.clip_weights)) if clip is None else clip
        table = sim.tables[c]
        if cfg.entry_fraction > 0 and rng.uniform() < cfg.entry_fraction:
            return Start(c, entry_start(table, rng), enter=True)
        if cfg.focus_fraction > 0 and rng.uniform() < cfg.focus_fraction:
            j = self.focus.draw(c, rng)
            if j is not None:
                state = None
                if cfg.blend_starts > 0 and rng.uniform() < cfg.blend_starts:
                    visited = self.visited.get(c, j)
                    if visited is not None:
                        state = blend_state(table.qpos[j], table.qvel[j], *visited, rng.uniform())
                return Start(c, j, state=state)
        return Start(c, int(rng.integers(table.num_starts)))

    def after_step(self, sim: TrackingSim, mean_dist: np.ndarray, terminated: np.ndarray) -> None:
        cfg = self.config
        if cfg.blend_starts > 0:
            qpos = np.stack([e.data.qpos for e in sim.envs])
            qvel = np.stack([e.data.qvel for e in sim.envs])
            self.visited.record(sim.clip, sim.start + sim.step_count, sim.step_count, mean_dist, sim.entering,
                                qpos, qvel)
        if cfg.focus_fraction > 0 and terminated.any():
            at = sim.start if cfg.focus_on == "start" else sim.start + sim.step_count
            self.focus.record(sim.clip[terminated], at[terminated])

    def state(self) -> dict:
        """Saved beside the simulator's state (the keys of run checkpoints since focus and
        blended starts)."""
        return {"focus": self.focus.counts.copy(), "visited": self.visited.state()}

    def load(self, state: dict) -> None:
        self.focus.counts = np.array(state.get("focus", np.zeros_like(self.focus.counts)), dtype=float)
        self.visited.load(state.get("visited"))

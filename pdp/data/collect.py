"""Stochastic data collection: roll experts out with action noise, record state and action.

Strategies (the paper's Table of sampling strategies):
    noisy-clean  execute the expert's action plus noise, record the clean action (PDP's);
    clean-clean  execute and record the clean action;
    noisy-noisy  execute and record the noisy action.
Actions are recorded as absolute PD targets (rad), what the behaviour-cloned policy outputs.
Recovery episodes start from the reference with the root moved and turned by a random
offset, so the data also covers getting back onto the motion (the paper's extension of DASS).
Transition episodes (for text-to-motion) start from a pose of another clip of the collection,
put where the expert's reference stands and facing its way: the expert goes from that motion
into its own, which is what a text policy must do when the prompt changes.
With an actor (a behaviour-cloned policy), the actor's actions are executed and the expert's
clean action is recorded (DAgger): the rows lie where the policy itself goes, its own mistakes
included, each labelled with what the expert would do there. A text actor is prompted with a
caption of the clip each env's reference stands for.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from pdp.character import CONTROL_DT
from pdp.data.dataset import DatasetWriter, Episode
from pdp.expert.controller import ExpertController
from pdp.motion.library import MotionLibrary
from pdp.motion.rotations import quat_mul, quat_to_mat
from pdp.motion.stitch import random_sequences, segment_clips
from pdp.sim.controller import Controller
from pdp.sim.reference import ReferenceTable, build_tables, entry_start
from pdp.sim.tracking import TrackingSim

STRATEGIES = ("noisy-clean", "clean-clean", "noisy-noisy")


@dataclasses.dataclass(frozen=True)
class CollectConfig:
    """A collection run."""

    strategy: str = "noisy-clean"
    noise: float = 0.1
    """Gaussian action noise (expert action units; x action_scale 0.5 = 0.05 rad on the PD
    targets, about the paper's 0.12 in normalized action units for our joints' ranges)."""
    episodes: int = 100
    """Episodes in all, split evenly over the experts."""
    episode_seconds: float = 5.0
    recovery_fraction: float = 0.2
    """Share of episodes that start from an offset root."""
    recovery_offset_m: float = 0.2
    recovery_yaw_deg: float = 20.0
    recovery_seconds: float = 2.0
    transition_fraction: float = 0.0
    """Share of episodes that start from a pose of another clip of the collection (text data)."""
    transition_seconds: float = 3.0
    entry_from: tuple[str, ...] = ()
    """The clips whose poses transition episodes start from (empty: the collection's clips). Text
    data wants the entries a prompt change makes, from the standing motions: no standing motion
    is entered from a crawl."""
    entry_anchor_s: float | None = None
    """Seconds the reference's pelvis follows the character's after a transition episode's start
    (``TrackingConfig.entry_anchor_s``; None: as the expert was trained). Longer gives the
    expert time to speed up into a faster motion, a walk into a run."""
    sequences: int = 0
    """Episodes run along this many random stitched sequences over each expert's clips
    (``pdp.motion.stitch``; an expert of several clips, the universal tracker) instead of along
    the clips: each row is labelled with the clip its reference frame stands for, a bridge with
    the clip it leads into, so text data shows how to get into each motion from the others."""
    sequence_seconds: float = 20.0
    sequence_seed: int = 2
    """Sequence i is drawn with seed ``sequence_seed * 100_000 + i`` (``pdp.motion.stitch``)."""
    caption_lead_s: float = 0.0
    """With ``sequences``: the last this many seconds of a cyclic clip before a bridge into another
    are labelled with the clip the bridge leads into (``pdp.motion.stitch.segment_clips``)."""
    clips: tuple[str, ...] = ()
    """Only these of the experts' clips (empty: all): an expert of several clips (the universal
    tracker) runs along just these, and its sequences stitch just these."""
    failure_margin_s: float = 1.0
    """Rows this long before a failure are dropped (the expert's actions there are bad)."""
    drop_failed: bool = False
    """Drop an episode in which the expert lost the reference whole: the data holds only the
    motions and transitions it got through (an expert that fails often, the universal tracker
    on random stitched windows, leaves data that is mostly the lead-up to failures)."""
    balance_clips: bool = False
    """Share the episodes out so that every clip gets about the same recorded time (start
    probability in inverse proportion to an episode's mean length), instead of in proportion to
    its start frames (which gives a 4.4 s spin five times a 0.8 s run's data, and a one-shot kick,
    ending after 1.5 s, less still). Not with ``sequences``."""
    actor: str = ""
    """The file of the policy whose actions are executed in place of the expert's (the
    ``actor`` passed to ``collect``; empty: the expert's own): the expert labels the states the
    policy visits. Noise, if any, is added to the actor's actions."""
    retime_s: float = 0.0
    """With an actor: at every step, each env's reference clock moves to the frame nearest the
    character's state, from the frame before now up to this many seconds ahead
    (``TrackingSim.retime``; 0: the reference keeps its own clock). A policy that sees no
    reference (text) keeps a clock of its own; the expert then labels the motion where the
    character is in it, instead of asking it to catch up with the reference's time."""
    anchor_actor: bool = False
    """With an actor: the reference is moved and turned under the character at every step of
    every episode (``TrackingConfig.anchor_always``), so a stitched sequence can be labelled along the
    path of a text policy that walks its own way (else it ends once the character is 0.5 m off)."""
    num_envs: int = 32
    seed: int = 0

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy must be one of {', '.join(STRATEGIES)}, got {self.strategy!r}")
        if self.noise < 0:
            raise ValueError(f"noise must be >= 0, got {self.noise}")
        if not 0 <= self.recovery_fraction <= 1:
            raise ValueError(f"recovery_fraction must be in [0, 1], got {self.recovery_fraction}")
        if not 0 <= self.transition_fraction <= 1 - self.recovery_fraction:
            raise ValueError(f"transition_fraction must be in [0, 1 - recovery_fraction], got {self.transition_fraction}")
        if self.episodes < 1 or self.num_envs < 1:
            raise ValueError("episodes and num_envs must be >= 1")
        object.__setattr__(self, "clips", tuple(self.clips))
        object.__setattr__(self, "entry_from", tuple(self.entry_from))
        if self.entry_from and not self.transition_fraction > 0:
            raise ValueError(f"entry_from ({', '.join(self.entry_from)}) names where transition episodes start; "
                             "give a transition_fraction above 0 too")
        if self.entry_anchor_s is not None and self.entry_anchor_s < 0:
            raise ValueError(f"entry_anchor_s must be >= 0, got {self.entry_anchor_s}")
        if self.caption_lead_s < 0:
            raise ValueError(f"caption_lead_s must be >= 0, got {self.caption_lead_s}")
        if self.sequences < 0 or (self.sequences and not self.sequence_seconds > 0):
            raise ValueError(f"sequences must be >= 0 and sequence_seconds positive, got {self.sequences}, "
                             f"{self.sequence_seconds}")
        if self.actor and self.strategy == "noisy-noisy":
            raise ValueError(f"actor ({self.actor}) executes its own actions and the expert's are recorded; "
                             "noisy-noisy would record the actor's: use noisy-clean or clean-clean")
        if self.retime_s < 0 or (self.retime_s > 0 and not self.actor):
            raise ValueError(f"retime_s ({self.retime_s}) moves the reference's clock to where an actor's "
                             "character is: give it (>= 0) with an actor")
        if self.anchor_actor and not self.actor:
            raise ValueError("anchor_actor moves the reference under an actor's character: give an actor with it")
        if self.balance_clips and self.sequences:
            raise ValueError("balance_clips shares episodes out over clips; with sequences the episodes run "
                             "along stitched sequences instead: give one or the other")


def balanced_weights(tables: list[ReferenceTable]) -> np.ndarray:
    """Start probabilities under which every table gets the same expected recorded steps: in
    inverse proportion to the mean length of an episode from its start frames."""
    mean_steps = np.array([t.max_steps[:t.num_starts].mean() for t in tables], dtype=float)
    w = 1.0 / np.maximum(mean_steps, 1.0)
    return w / w.sum()


def offset_root(qpos: np.ndarray, qvel: np.ndarray, rng: np.random.Generator, offset_m: float,
                yaw_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """The state moved and turned about the vertical through its pelvis by a random offset (up to
    ``offset_m`` away, ``yaw_deg`` turned): a recovery episode's start."""
    q, v = qpos.copy(), qvel.copy()
    r = offset_m * np.sqrt(rng.uniform())
    a = rng.uniform(-np.pi, np.pi)
    yaw = np.radians(rng.uniform(-yaw_deg, yaw_deg))
    qz = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    q[3:7] = quat_mul(qz, q[3:7])
    q[:2] += r * np.array([np.cos(a), np.sin(a)])
    v[:3] = quat_to_mat(qz) @ v[:3]  # world linear velocity turns with the body
    return q, v


WRITE_EVERY = 32
"""Finished episodes are written this many at a time, one write per field (an episode at a time
took 0.27 s, measured beside a training); a killed collection loses at most these, and every
episode written before stays readable."""


class _Recorder:
    """Per-env buffers of the current episode's rows."""

    def __init__(self, n: int) -> None:
        self.rows: list[list[dict]] = [[] for _ in range(n)]

    def add(self, i: int, row: dict) -> None:
        self.rows[i].append(row)

    def take(self, i: int, keep: int) -> dict[str, np.ndarray] | None:
        rows, self.rows[i] = self.rows[i][:keep], []
        if not rows:
            return None
        return {k: np.stack([r[k] for r in rows]) for k in rows[0]}


def expert_clips(expert: ExpertController, cfg: CollectConfig, path: str | Path) -> list[str]:
    """The clips of ``expert`` this collection runs along: all of them, or those in ``cfg.clips``
    (for an expert that tracks any clip, the universal tracker, any library clip there)."""
    if cfg.clips and expert.tracks_any:
        unknown = [c for c in cfg.clips if c not in MotionLibrary.default()]
        if unknown:
            raise ValueError(f"{', '.join(unknown)}: not a clip of the motion library (`pdp clips` lists them)")
        return list(cfg.clips)
    own = [c for c in expert.clips if not cfg.clips or c in cfg.clips]
    if not own:
        raise ValueError(f"{path} tracks none of the clips asked for ({', '.join(cfg.clips)}); it tracks "
                         f"{', '.join(expert.clips)}")
    return own


def actor_prompts(actor: Controller, clips: list[str]) -> dict[str, list[str]]:
    """The captions a text actor is prompted with for each of the collection's clips (its own
    training captions); a clip it has none of is an error that names it."""
    missing = [c for c in clips if not actor.captions.get(c)]
    if missing:
        raise ValueError(f"the actor knows no caption of {', '.join(missing)} (it was trained on "
                         f"{', '.join(actor.clips)}): collect just its clips (--clips)")
    return {c: list(actor.captions[c]) for c in clips}


@torch.no_grad()
def collect_from_expert(expert_path: str | Path, writer: DatasetWriter, cfg: CollectConfig, *, episodes: int,
                        expert_index: int, clip_ids: dict[str, int], seed: int, progress=None,
                        start_poses: list | None = None, actor: Controller | None = None) -> int:
    """Run ``episodes`` episodes of one expert into ``writer``; returns the rows written.
    ``start_poses``: reference tables whose poses transition episodes start from; ``actor``: the
    controller whose actions are executed (``CollectConfig.actor``), the expert's recorded."""
    expert = ExpertController(expert_path)
    torch.set_num_threads(1)
    tracking = dataclasses.replace(expert.tracking, terminate_distance=np.inf, horizon_s=cfg.episode_seconds)
    if cfg.entry_anchor_s is not None:
        tracking = dataclasses.replace(tracking, entry_anchor_s=cfg.entry_anchor_s)
    if cfg.anchor_actor:
        tracking = dataclasses.replace(tracking, anchor_always=True)
    own = expert_clips(expert, cfg, expert_path)
    tables = build_tables(own, CONTROL_DT, cfg.episode_seconds)
    frame_clip = None  # per table: the clip id each reference frame stands for (stitched sequences)
    if cfg.sequences:
        if len(own) < 2:
            raise ValueError(f"{expert_path}: tracks only {own[0]} here; --sequences stitches an expert's clips, "
                             "give an expert of several (the universal tracker) and at least two of its clips")
        seqs = random_sequences(MotionLibrary.default(), own, cfg.sequences,
                                seconds=cfg.sequence_seconds, seed=cfg.sequence_seed)
        tables = [ReferenceTable.build(q, CONTROL_DT, horizon_s=cfg.episode_seconds) for q in seqs]
        frame_clip = [np.array([clip_ids[c] for c in segment_clips(q, len(t.qpos), cfg.caption_lead_s)],
                               dtype=np.int16) for q, t in zip(seqs, tables)]
    n = min(cfg.num_envs, episodes)
    sim = TrackingSim(tables, n, config=tracking, seed=seed)  # uniform starts: the collection chooses its own
    if cfg.balance_clips:
        sim.clip_weights = balanced_weights(tables)
    rng = np.random.default_rng(seed + 7)
    lo, hi = sim.envs[0].model.actuator_ctrlrange.T
    margin = int(round(cfg.failure_margin_s / sim.dt))
    recorder = _Recorder(n)
    started, finished, rows_written = 0, 0, 0
    pending: list[Episode] = []

    def flush() -> None:
        if pending:
            writer.add_block({f: np.concatenate([e.steps[f] for e in pending]) for f in pending[0].steps},
                             [len(e) for e in pending], [e.clip for e in pending], [e.kind for e in pending],
                             [e.expert for e in pending])
            pending.clear()
    kind = np.zeros(n, dtype=int)
    limit = np.zeros(n, dtype=int)

    def begin(i: int) -> None:
        nonlocal started
        started += 1
        mask = np.eye(n, dtype=bool)[i]
        sim.reset(mask)
        u = rng.uniform()
        kind[i] = 1 if u < cfg.recovery_fraction else 2 if u < cfg.recovery_fraction + cfg.transition_fraction else 0
        if kind[i] == 2 and not start_poses:
            kind[i] = 0
        if kind[i] == 2:  # a one-shot action is entered from its beginning, as when a prompt asks for it
            sim.reset(mask, clip=sim.clip.copy(), start=np.full(n, entry_start(tables[sim.clip[i]], rng)))
        base = sim.max_steps(sim.clip[i], sim.start[i])
        seconds = {0: np.inf, 1: cfg.recovery_seconds, 2: cfg.transition_seconds}[int(kind[i])]
        if frame_clip is not None:  # a sequence runs to its end: its episodes last episode_seconds
            seconds = min(seconds, cfg.episode_seconds)
        limit[i] = min(base, int(round(seconds / sim.dt))) if np.isfinite(seconds) else base
        if kind[i] == 1:
            d = sim.envs[i].data
            sim.reset_to_state(i, *offset_root(d.qpos, d.qvel, rng, cfg.recovery_offset_m, cfg.recovery_yaw_deg))
        elif kind[i] == 2:
            sim.enter(i, start_poses, rng)

    names = {i: c for c, i in clip_ids.items()}
    captions = actor_prompts(actor, own) if actor is not None and actor.uses_prompt else None
    prompt_of: list[tuple[int, str] | None] = [None] * n  # per env: (clip id, caption) it is prompted with
    if actor is not None:
        actor.reset(n, seed)
    for i in range(n):
        begin(i)
    running = np.ones(n, dtype=bool)
    steps = np.zeros(n, dtype=int)

    def row_clip(i: int) -> int:
        if frame_clip is None:
            return clip_ids[tables[sim.clip[i]].name]
        labels = frame_clip[sim.clip[i]]
        return int(labels[min(int(sim.frame[i]), len(labels) - 1)])

    ahead = int(round(cfg.retime_s / sim.dt))
    while running.any():
        if ahead > 0:
            sim.retime(running, ahead)
        state = sim.state_rows()
        clean = expert.act(state)  # absolute PD targets
        behaviour = clean
        if actor is not None:
            if captions is not None:
                labels = [row_clip(i) for i in range(n)]
                if any(p is None or p[0] != c for p, c in zip(prompt_of, labels)):
                    prompt_of = [p if p is not None and p[0] == c else (c, str(rng.choice(captions[names[c]])))
                                 for p, c in zip(prompt_of, labels)]
                    actor.set_prompts([p[1] for p in prompt_of])
            behaviour = actor.act(state)
        noisy = behaviour + rng.normal(0.0, cfg.noise, size=clean.shape) * expert.action_scale if cfg.noise > 0 \
            else behaviour
        execute = behaviour if cfg.strategy == "clean-clean" else noisy
        record = noisy if cfg.strategy == "noisy-noisy" else clean
        for i in np.flatnonzero(running):
            row = {k: v[i] for k, v in state.items()}
            row["action"] = np.clip(record[i], lo, hi)
            row["executed"] = np.clip(execute[i], lo, hi)
            row["clip"] = np.int16(row_clip(i))
            recorder.add(i, row)
        result = sim.step(execute)
        steps += 1
        mean_d = np.linalg.norm(result.body_pos - result.ref_body_pos, axis=-1).mean(-1)
        failed = running & (mean_d > 0.5)
        ended = running & (failed | (steps >= limit))
        for i in np.flatnonzero(ended):
            keep = 0 if failed[i] and cfg.drop_failed else len(recorder.rows[i]) - (margin if failed[i] else 0)
            data = recorder.take(i, keep)
            if data is not None:
                # the rows' own label: sim.step has already restarted an env whose episode ran out,
                # on another clip perhaps
                clip = int(data["clip"][0])
                pending.append(Episode(data, clip=clip, kind=int(kind[i]), expert=expert_index))
                rows_written += len(data["action"])
                if len(pending) >= WRITE_EVERY:
                    flush()
            finished += 1
            if progress is not None:
                progress.update(1)
            if started < episodes:
                begin(i)
                steps[i] = 0
                prompt_of[i] = None  # a caption drawn anew for the next episode
                if actor is not None:
                    actor.restart(i)
            else:
                running[i] = False
    flush()
    sim.close()
    return rows_written


def collect(experts: list[str | Path], out: str | Path, cfg: CollectConfig, *, progress: bool = True,
            actor: Controller | None = None) -> dict:
    """Collect ``cfg.episodes`` episodes from the experts into the dataset at ``out``;
    ``actor``: the controller of ``cfg.actor`` (the policy that acts while the experts label)."""
    if bool(cfg.actor) != (actor is not None):
        raise ValueError("give the actor's controller and its file (CollectConfig.actor) together")
    lib = MotionLibrary.default()
    clips: list[str] = []
    for path in experts:
        clips += [c for c in expert_clips(ExpertController(path), cfg, path) if c not in clips]
    missing = [c for c in cfg.clips if c not in clips]
    if missing:
        raise ValueError(f"no expert of {', '.join(map(str, experts))} tracks {', '.join(missing)}; "
                         f"they track {', '.join(clips)}")
    meta = {"strategy": cfg.strategy, "noise": cfg.noise, "control_dt": CONTROL_DT, "clips": clips,
            "captions": {c: lib.captions(c) for c in clips if c in lib},
            "experts": [str(p) for p in experts], "config": dataclasses.asdict(cfg),
            "action": "absolute PD targets (rad), JOINT_NAMES order",
            "state": "qpos/qvel MuJoCo; body_pos/body_vel world m, m/s; body_quat world wxyz"}
    writer = DatasetWriter(out, meta)
    clip_ids = {c: i for i, c in enumerate(writer.meta["clips"])}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.episodes, unit="episodes")
    start, rows = time.perf_counter(), 0
    per = np.array_split(np.arange(cfg.episodes), len(experts))
    unknown = [c for c in cfg.entry_from if c not in lib]
    if unknown:
        raise ValueError(f"entry_from: {', '.join(unknown)} is not a clip of the motion library (`pdp clips` lists "
                         "them)")
    sources = cfg.entry_from or tuple(clips)
    poses = build_tables(sources, CONTROL_DT, cfg.transition_seconds) if cfg.transition_fraction > 0 else None
    for k, (path, share) in enumerate(zip(experts, per)):
        if len(share):
            rows += collect_from_expert(path, writer, cfg, episodes=len(share), expert_index=k, clip_ids=clip_ids,
                                        seed=cfg.seed + 1000 * k + writer.num_episodes, progress=bar,
                                        start_poses=poses, actor=actor)
    if bar is not None:
        bar.close()
    return {"episodes": writer.num_episodes, "rows": writer.rows, "rows_added": rows,
            "seconds": time.perf_counter() - start}

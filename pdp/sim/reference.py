"""Reference sources: motions precomputed on the control grid, so a rollout step only indexes arrays.

A ``ReferenceTable`` is built from any ``MotionClip``: a library clip or its variant
(``walk:mirrored``, ``spin:x1.25``), an imported or uploaded file, or a sequence stitched from
several clips. The tracking simulator (``pdp.sim.tracking``) reads its references from a list
of them; a text policy, which follows a prompt and no reference, is given one cyclic clip whose
frames only supply start poses.

Episodes start on the control grid (reference state initialization at frame ``j``), and step
``k`` of an episode reads frame ``j + k``. A cyclic clip's table runs past its end (the loop
carried on by the clip's cycle transform) for ``horizon_s`` seconds plus the look-ahead; a
one-shot clip's episodes end with the clip.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np

from pdp.character import END_EFFECTORS, BODY_NAMES
from pdp.motion.clip import MotionClip
from pdp.motion.kinematics import ForwardKinematics
from pdp.motion.io import load_any
from pdp.motion.library import MotionLibrary

EE_INDEX = np.array([BODY_NAMES.index(n) for n in END_EFFECTORS])


@dataclasses.dataclass
class ReferenceTable:
    """One clip sampled every ``dt`` seconds.

    Attributes:
        qpos: (F, 35) reference qpos.  qvel: (F, 34).  body_pos: (F, 15, 3) world.
        body_quat: (F, 15, 4) world orientations (w x y z).
        com: (F, 3) centre of mass.  com_vel: (F, 3).  phase: (F,) in [0, 1).
        num_starts: episodes start at frames [0, num_starts).
        max_steps: (num_starts,) steps an episode from each start may run.
        duration: the clip's length (s); a cyclic clip's reference wraps at it.
        bridge: (F,) whether each frame lies in a stitched sequence's bridge (all False for a clip).
    """

    name: str
    dt: float
    loop: bool
    qpos: np.ndarray
    qvel: np.ndarray
    body_pos: np.ndarray
    body_quat: np.ndarray
    com: np.ndarray
    com_vel: np.ndarray
    phase: np.ndarray
    num_starts: int
    max_steps: np.ndarray
    duration: float
    bridge: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.bridge is None:
            self.bridge = np.zeros(len(self.qpos), dtype=bool)

    @classmethod
    def build(cls, clip: MotionClip, dt: float, *, horizon_s: float = 10.0, lookahead: int = 4) -> ReferenceTable:
        clip_steps = max(1, int(round(clip.duration / dt)))
        if clip.loop:
            horizon = int(round(horizon_s / dt))
            num_starts = clip_steps
            frames = num_starts + horizon + lookahead + 1
            max_steps = np.full(num_starts, horizon)
        else:
            # Start anywhere but the last 0.5 s; the episode ends at the clip's end.
            num_starts = max(1, clip_steps - int(round(0.5 / dt)))
            frames = clip_steps + lookahead + 1
            max_steps = clip_steps - np.arange(num_starts)
        t = np.arange(frames) * dt
        qpos = clip.sample_qpos(t)
        qvel = clip.sample_qvel(t)
        fk = ForwardKinematics()
        body_pos, body_quat, com = [], [], []
        for q in qpos:
            fk.data.qpos[:] = q
            mujoco.mj_kinematics(fk.model, fk.data)
            mujoco.mj_comPos(fk.model, fk.data)
            body_pos.append(fk.data.xpos[fk.ids.bodies].copy())
            body_quat.append(fk.data.xquat[fk.ids.bodies].copy())
            com.append(fk.data.subtree_com[fk.ids.root].copy())
        com = np.array(com)
        phase = (t % clip.duration) / clip.duration if clip.loop else np.minimum(t / clip.duration, 1.0)
        bridge = np.zeros(frames, dtype=bool)
        k = np.clip(np.round(t * clip.fps).astype(int), 0, clip.num_frames - 1)  # the clip frame of each step
        for seg in clip.segments:
            if seg.bridge:
                bridge |= (k >= seg.start) & (k < seg.end)
        return cls(name=clip.name, dt=dt, loop=clip.loop, qpos=qpos, qvel=qvel, body_pos=np.array(body_pos),
                   body_quat=np.array(body_quat),
                   com=com, com_vel=np.gradient(com, dt, axis=0), phase=phase, num_starts=num_starts,
                   max_steps=max_steps.astype(int), duration=float(clip.duration), bridge=bridge)


CLIP_FILES = (".npz", ".bvh", ".txt", ".json")
"""Suffixes of the clip files a reference may be read from (``pdp.motion.io.load_any``)."""


def _file_of(name: str) -> str | None:
    """The clip file a reference name reads (``walk.bvh``, ``walk.bvh:mirrored``), or None."""
    base = name.split(":")[0]
    return base if Path(base).suffix.lower() in CLIP_FILES else None


def reference_library(names, lib: MotionLibrary | None = None) -> MotionLibrary:
    """The library (default: ``MotionLibrary.default``) with the clip files among ``names``
    added under their paths, so that a file takes variants (``z_walk.bvh:mirrored``) and
    stitched sequences draw from it as from a library clip."""
    lib = lib or MotionLibrary.default()
    files = sorted({f for f in map(_file_of, names) if f is not None and f not in lib.names()})
    if not files:
        return lib
    lib = lib.copy()
    for f in files:
        lib.add(dataclasses.replace(load_any(f), name=f))
    return lib


def library_clip(name: str, lib: MotionLibrary | None = None) -> MotionClip:
    """A library clip by name, variants included (``MotionLibrary.get``: ``walk:mirrored``,
    ``spin:x1.35``), or a clip file (``seq.npz`` from ``pdp stitch``, a ``.bvh``), which keeps
    its own name and takes variants too (``z_walk.bvh:mirrored``)."""
    if _file_of(name) == name:
        return load_any(name)
    return reference_library([name], lib).get(name)


def build_tables(clips, dt: float, horizon_s: float, lib: MotionLibrary | None = None) -> list[ReferenceTable]:
    """The reference tables of library clips or clip files (names or variants) on the control grid ``dt``."""
    lib = reference_library(clips, lib)
    return [ReferenceTable.build(library_clip(c, lib), dt, horizon_s=horizon_s) for c in clips]


ENTRY_STEPS = 8
"""Episodes entering a one-shot clip start its reference within its first 8 steps."""


def entry_start(table: ReferenceTable, rng: np.random.Generator) -> int:
    """Where an episode entering ``table``'s clip from another motion starts it: a one-shot clip
    at its beginning (within ENTRY_STEPS), a cyclic one anywhere."""
    return int(rng.integers(table.num_starts if table.loop else min(table.num_starts, ENTRY_STEPS)))

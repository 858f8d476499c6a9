"""What a session simulates: a library clip played kinematically, or the physics character
driven by a loaded expert or policy. Both expose the same small interface (``reset``,
``step``, ``pose``) so the session, the view and the benchmark do not care which it is."""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path

import mujoco
import numpy as np

from pdp.character import CONTROL_DT, ModelIds, load_model
from pdp.checkpoint import read_checkpoint
from pdp.eval.contacts import carried_contacts
from pdp.expert.checkpoint import expert_file
from pdp.eval.metrics import down
from pdp.eval.prompts import prompt_steps, start_clip
from pdp.motion.library import MotionLibrary
from pdp.policy.controller import load_controller as controller_of
from pdp.sim.env import push_force as horizontal_push
from pdp.sim.reference import ReferenceTable
from pdp.sim.tracking import TrackingSim

AMBIGUOUS_MARGIN = 0.05
"""A prompt whose nearest training caption is less than this (cosine) ahead of another clip's
is ambiguous: the panel says which other skill it nearly asked for."""

SESSION_SECONDS = 600.0  # a cyclic reference runs this long, then the character starts the clip again


@dataclasses.dataclass
class Pose:
    """One tick's state for drawing, publishing and recording."""

    time: float  # simulated seconds since the last reset
    clip_time: float  # the reference's time within its clip
    qpos: np.ndarray  # (35,)
    qvel: np.ndarray  # (34,)
    body_pos: np.ndarray  # (15, 3) world
    body_quat: np.ndarray  # (15, 4) wxyz
    ref_qpos: np.ndarray
    ref_body_pos: np.ndarray
    ref_body_quat: np.ndarray
    contacts: list[tuple[str, np.ndarray]]  # (foot, world position) touching the floor now
    push_force: np.ndarray  # (2,) N, zero when not pushed
    fallen: bool = False


def checkpoint_contents(path: str | Path) -> dict:
    """A checkpoint file's dict, read once per server for all its sessions (again only when the
    file changed: its modification time or size)."""
    path = expert_file(path)
    stat = path.stat() if path.exists() else None
    return _read_once(str(path.resolve()), (stat.st_mtime_ns, stat.st_size) if stat else None)


@functools.lru_cache(maxsize=32)
def _read_once(path: str, stamp: tuple[int, int] | None) -> dict:
    return read_checkpoint(path)


def load_controller(path: str | Path, predictor=None):
    """The controller of an expert file or a policy checkpoint, with a fast sampler for policies
    (DDIM in 3 steps); ``predictor``: who denoises a policy's actions (``app.inference``: the
    server's batch of every session's calls; default the session's own model)."""
    controller = controller_of(path, contents=checkpoint_contents(path), steps=3, sampler="ddim", predictor=predictor)
    controller.reset(1, 0)
    return controller


def _clip_time(table: ReferenceTable, frame: int, duration: float, loop: bool, dt: float) -> float:
    t = frame * dt
    return t % duration if loop and duration > 0 else min(t, duration)


class KinematicSim:
    """A library clip played on the character (no physics, no policy)."""

    physics = False
    uses_prompt = False
    has_reference = True
    tracks_any = True  # it plays any clip of its library
    prompt_taken_as = ""

    def __init__(self, library: MotionLibrary, clip: str = "walk") -> None:
        self.library = library
        self.clips = list(library.names())
        self.model = load_model()
        self.data = mujoco.MjData(self.model)
        self.ids = ModelIds.of(self.model)
        self.dt = CONTROL_DT
        self.name = "kinematic"
        self.reset(clip)

    def reset(self, clip: str | None = None, clip_time: float = 0.0) -> None:
        if clip is not None:
            self.clip = self.library.get(clip).name
        self.time, self.clip_time = 0.0, float(clip_time)

    def step(self) -> dict[str, float]:
        clip = self.library.get(self.clip)
        self.time += self.dt
        self.clip_time = (self.clip_time + self.dt) % clip.duration if clip.duration > 0 else 0.0
        return {}

    @property
    def duration(self) -> float:
        return self.library.get(self.clip).duration

    def push(self, force: np.ndarray, duration: float) -> None:
        raise ValueError("the kinematic viewer has no physics to push: load an expert or a policy (--checkpoint)")

    def targets(self) -> np.ndarray:
        return self.library.get(self.clip).sample_qpos(self.clip_time)[7:]

    def push_force(self) -> np.ndarray:
        return np.zeros(2)

    def pose(self) -> Pose:
        clip = self.library.get(self.clip)
        self.data.qpos[:] = clip.sample_qpos(self.clip_time)
        mujoco.mj_kinematics(self.model, self.data)
        qpos, body = self.data.qpos.copy(), self.data.xpos[self.ids.bodies].copy()
        quat = self.data.xquat[self.ids.bodies].copy()
        return Pose(self.time, self.clip_time, qpos, clip.sample_qvel(self.clip_time), body, quat, qpos, body, quat,
                    [], np.zeros(2))

    def close(self) -> None:
        pass


class PhysicsSim:
    """The simulated character tracking a library clip with an expert or a policy, one control
    step per ``step``; the reference runs alongside (the ghost)."""

    physics = True

    def __init__(self, checkpoint: str | Path, library: MotionLibrary, clip: str | None = None, *,
                 extra_clips: tuple[str, ...] = (), predictor=None) -> None:
        """``extra_clips``: library clips beyond the checkpoint's own (stitched sequences, imported
        files) that a controller tracking any reference (``tracks_any``) offers too;
        ``predictor``: a shared batch of policy predictions (``load_controller``)."""
        self.checkpoint = str(checkpoint)
        self.name = Path(checkpoint).stem
        self.controller = load_controller(checkpoint, predictor)
        # The landings after pushes it learnt from, if it carries them.
        self.training_contacts = carried_contacts(checkpoint_contents(checkpoint))
        self.uses_prompt = self.controller.uses_prompt
        self.tracks_any = self.controller.tracks_any
        self.clips = list(self.controller.clips)
        if self.controller.tracks_any:
            self.clips += [c for c in extra_clips if c not in self.clips]
        if self.uses_prompt:
            # A text policy follows its prompt, not a reference: one cyclic clip gives the start pose.
            self.clips = [start_clip(self.clips, library)]
        self.has_reference = not self.uses_prompt
        clip = clip if clip in self.clips else self.clips[0]
        tracking = dataclasses.replace(self.controller.tracking, terminate_distance=np.inf, horizon_s=SESSION_SECONDS)
        self.tables = [ReferenceTable.build(library.get(c), CONTROL_DT, horizon_s=SESSION_SECONDS) for c in self.clips]
        self.library = library
        self._one_shot_steps: int | None = None  # steps left of a one-shot clip's prompt
        self._rivals: tuple[str | None, tuple[str, float] | None] = (None, None)  # prompt_rivals's answer
        # The controller observes the rows before its next action: no expert observation after a step.
        self.tracker = TrackingSim(self.tables, 1, config=tracking, threads=1, observe_after_step=False)
        self.env = self.tracker.envs[0]
        self.dt = self.tracker.dt
        self._action = np.zeros(self.env.model.nu)
        self.reset(clip)

    @property
    def clip(self) -> str:
        return self.clips[int(self.tracker.clip[0])]

    @property
    def duration(self) -> float:
        return self.library.get(self.clip).duration

    def reset(self, clip: str | None = None, clip_time: float = 0.0) -> None:
        c = self.clips.index(clip) if clip in self.clips else int(self.tracker.clip[0])
        start = int(np.clip(round(clip_time / self.dt), 0, self.tables[c].num_starts - 1))
        self.tracker.reset(np.ones(1, dtype=bool), clip=np.array([c]), start=np.array([start]))
        self.tracker.no_random_pushes()
        prompt = self.prompt
        self.controller.reset(1, 0)
        self.set_prompt(prompt)
        self._action = self.tracker.reference("qpos")[0, 7:].copy()

    def push(self, force: np.ndarray, duration: float) -> None:
        self.env.push(np.asarray(force, dtype=float), duration)

    def set_prompt(self, text: str) -> None:
        """A text policy's prompt (embedded once per distinct prompt); others ignore it. A prompt
        for a one-shot clip (a kick) lasts the clip's length, as in the evaluation; then the
        policy's first clip's caption (walking) takes over again."""
        if self.uses_prompt:
            self.controller.set_prompt(text)
            clip = self.controller.prompt_clip
            self._one_shot_steps = prompt_steps(self.library.get(clip), self.dt) if clip in self.library else None

    @property
    def prompt(self) -> str:
        return getattr(self.controller, "prompt", "")

    def prompt_rivals(self) -> tuple[str, float] | None:
        """For an ambiguous prompt (its nearest clip less than ``AMBIGUOUS_MARGIN`` ahead of the
        next): the next clip and the margin; else None. Worked out once per prompt."""
        if not self.uses_prompt:
            return None
        if self._rivals[0] != self.prompt:
            ranked = self.controller.nearest_clips(self.prompt)
            close = len(ranked) > 1 and ranked[0][1] - ranked[1][1] < AMBIGUOUS_MARGIN
            self._rivals = (self.prompt, (ranked[1][0], ranked[0][1] - ranked[1][1]) if close else None)
        return self._rivals[1]

    @property
    def prompt_taken_as(self) -> str:
        """The training caption that conditions a text policy for the prompt ("" for others)."""
        return getattr(self.controller, "taken_as", "") if self.uses_prompt else ""

    def push_force(self) -> np.ndarray:
        """The horizontal force (N) the next step applies to the pelvis."""
        return self.env.push_force[:2]

    def step(self) -> dict[str, float]:
        """One control step; milliseconds per stage."""
        t0 = time.perf_counter()
        rows = self.tracker.state_rows()
        t1 = time.perf_counter()
        targets = self.controller.act(rows)
        t2 = time.perf_counter()
        self._action = targets[0].copy()
        result = self.tracker.step(targets)
        if result.terminated[0] or result.truncated[0]:  # a clip that plays once ended: it started again
            prompt = self.prompt
            self.controller.reset(1, 0)
            self.set_prompt(prompt)
        elif self._one_shot_steps is not None:
            self._one_shot_steps -= 1
            if self._one_shot_steps <= 0:  # the kick is done: walk on
                self.set_prompt("")
        t3 = time.perf_counter()
        return {"observation": 1e3 * (t1 - t0), "policy": 1e3 * (t2 - t1), "physics": 1e3 * (t3 - t2)}

    def targets(self) -> np.ndarray:
        """The PD targets (rad) of the last step."""
        return self._action

    def pose(self) -> Pose:
        e, v = self.env, self.tracker
        d = e.data
        table = self.tables[int(v.clip[0])]
        frame = int(v.start[0] + v.step_count[0])
        clip = self.library.get(self.clip)
        force = self.push_force()
        ref_body_pos = v.reference("body_pos")[0]
        fallen = down(e.pelvis_height, ref_body_pos[0, 2])  # a getup's reference lies on the floor at first
        return Pose(float(v.step_count[0] * self.dt), _clip_time(table, frame, clip.duration, clip.loop, self.dt),
                    d.qpos.copy(), d.qvel.copy(), d.xpos[e.ids.bodies].copy(), d.xquat[e.ids.bodies].copy(),
                    v.reference("qpos")[0], ref_body_pos, v.reference("body_quat")[0],
                    [(c.foot, c.pos) for c in e.contacts()], force, bool(fallen))

    def close(self) -> None:
        self.tracker.close()


def push_force(direction_deg: float, fraction: float) -> np.ndarray:
    """The horizontal force (N) of a push of ``fraction`` of body weight towards ``direction_deg``."""
    return horizontal_push(np.radians(direction_deg), fraction)

"""One sandbox session: one character, its own thread, its own commands.

A browser tab (or an API client) owns a session. The session thread is the only one that
touches its simulation: it applies queued commands between ticks, steps physics and the
policy at the control rate paced to the wall clock (slowing down without a backlog when the
machine is too slow), logs foot contacts since the last push, records, and draws into its
view (if it has one) and publishes a snapshot for the HTTP API.
"""

from __future__ import annotations

import dataclasses
import functools
import threading
import time
from pathlib import Path

import numpy as np

from pdp.character import BODY_NAMES
from pdp.motion.clip import ClipError
from pdp.motion.library import MotionLibrary
from pdp.motion.rotations import yaw

from app import commands as cmd
from app.loop import PacedPlayer
from app.recorder import Recorder
from app.sim import KinematicSim, PhysicsSim, push_force
from app.store import RecordingStore
from app.uploads import import_upload

PROMPT_SETTLE_S = 0.4  # a prompt typed in the GUI applies once typing pauses this long


@dataclasses.dataclass(frozen=True)
class SessionConfig:
    fall_reset_s: float = 1.5  # a fallen character starts again after this long (<= 0: never)
    max_contacts: int = 400  # touchdowns kept for the contact plot
    # A session stepping slower than this fraction of its speed is flagged "behind real time"
    # (/api/state, the panel, /api/health): its character moves visibly in slow motion.
    behind_below: float = 0.9
    # Clips added to the library beyond the shipped ones (pdp-sandbox --clip-file: stitched
    # sequences, imported files): a checkpoint that tracks any reference offers them too.
    extra_clips: tuple[str, ...] = ()


def heading(quat: np.ndarray) -> float:
    """Yaw (rad) of a wxyz orientation (its x axis's on the ground)."""
    return float(yaw(quat))


class ContactLog:
    """Foot touchdowns since the last push, in the character frame at that push (x forward,
    y left, origin under the pelvis)."""

    def __init__(self, max_points: int = 400) -> None:
        self.max_points = max_points
        self.points: list[tuple[str, float, float, float]] = []  # foot, x, y, seconds after the push
        self.version = 0
        self._down = {"left": False, "right": False}
        self.set_frame(np.zeros(3), 0.0, 0.0)

    def set_frame(self, pelvis: np.ndarray, yaw: float, t: float, push: tuple[float, float] | None = None) -> None:
        """Start a new log in the frame of ``pelvis`` (world) facing ``yaw``, at time ``t``;
        ``push``: (direction from the facing (deg), fraction of body weight) of the push it follows."""
        self.origin, self.t0, self.push = np.asarray(pelvis[:2], dtype=float), t, push
        c, s = np.cos(yaw), np.sin(yaw)
        self.rot = np.array([[c, s], [-s, c]])  # world xy -> frame xy
        self.clear()

    def clear(self) -> None:
        self.points = []
        self.version += 1

    def update(self, contacts: list[tuple[str, np.ndarray]], t: float) -> None:
        for foot in ("left", "right"):
            at = [p for f, p in contacts if f == foot]
            if at and not self._down[foot]:
                x, y = self.rot @ (np.mean(at, axis=0)[:2] - self.origin)
                self.points.append((foot, float(x), float(y), float(t - self.t0)))
                del self.points[: -self.max_points]
                self.version += 1
            self._down[foot] = bool(at)


class Session(PacedPlayer):
    """A character driven by one of the loaded checkpoints (or the kinematic viewer)."""

    def __init__(self, session_id: str, library: MotionLibrary, checkpoints: dict[str, str], store: RecordingStore,
                 *, clip: str | None = None, config: SessionConfig = SessionConfig(), view=None,
                 predictors=None, turns=None) -> None:
        """``predictors``: the server's shared policy batches (``app.inference.Predictors``);
        without them each session runs its policy's forward passes itself. ``turns``: the
        server's ``app.loop.Turns``, taken for each tick."""
        super().__init__(f"session-{session_id}", turns=turns)
        self.id, self.library, self.store, self.config = session_id, library, store, config
        self.checkpoints = dict(checkpoints)  # name -> path, in the order given
        self._sims: dict[str, object] = {}
        self.predictors = predictors
        self.uploads: tuple[str, ...] = ()  # clips this session's user brought (uploads)
        self.upload_note = ""  # what the last upload did, for the panel
        self.sim = self._sim(next(iter(self.checkpoints), None), clip)
        self.period = self.sim.dt
        self.view = view
        self.paused, self.speed, self.prompt = False, 1.0, ""
        self._pending_prompt: tuple[str, float] | None = None
        self._single_steps = 0
        self.recorder: Recorder | None = None
        self.last_recording: dict | None = None
        self.contacts = ContactLog(config.max_contacts)
        self.pushes, self.resets, self.steps = 0, 0, 0
        self.rtf, self.stage_ms = 0.0, {}
        self.behind = False  # the last full second ran below config.behind_below of real time
        self._paused_in_window = False
        self.fallen_since: float | None = None
        self.created = time.time()
        self._window = (time.perf_counter(), 0.0)
        self._closed = threading.Event()
        self.pose = self.sim.pose()
        self.contacts.set_frame(self.pose.body_pos[0], heading(self.pose.body_quat[0]), 0.0)
        if view is not None:
            view.build(self)
        self._publish()

    # ----------------------------------------------------------------------------- sims
    @property
    def checkpoint(self) -> str:
        return self.sim.name

    def _sim(self, name: str | None, clip: str | None):
        if name is None:
            return KinematicSim(self.library, clip or "walk")
        if name not in self._sims:
            path = self.checkpoints[name]
            self._sims[name] = PhysicsSim(path, self.library, clip, extra_clips=self.config.extra_clips + self.uploads,
                                          predictor=self.predictors.predictor(path) if self.predictors else None)
        sim = self._sims[name]
        sim.reset(clip if clip in sim.clips else None)
        return sim

    def training_contacts(self) -> tuple[str, list[tuple[str, float, float, float]]] | None:
        """The landings the checkpoint learnt from after the push condition nearest the last push
        (a label and the points), when the checkpoint carries them (``pdp contacts``)."""
        from pdp.eval.contacts import as_points, nearest_condition
        from pdp.eval.runner import PUSH_DURATION

        carried = getattr(self.sim, "training_contacts", None)
        if not carried or self.contacts.push is None:
            return None
        c = nearest_condition(carried, *self.contacts.push)
        if c is None:
            return None
        return (f"trained on: push {c['direction_deg']:g} deg, {100 * c['fraction']:g} % for {PUSH_DURATION:g} s",
                as_points(c))

    def prompt_suggestions(self, fallback: list[str]) -> list[str]:
        """A text policy's own captions (what it was trained on), else ``fallback``."""
        if not self.sim.uses_prompt:
            return list(fallback)
        captions = getattr(self.sim.controller, "captions", {})
        return [c for clip in self.sim.controller.clips for c in captions.get(clip, [])] or list(fallback)

    @property
    def uses_prompt(self) -> bool:
        return self.sim.uses_prompt

    @property
    def prompt_in_effect(self) -> str:
        """A text policy's prompt (what was typed, or its walking caption before anyone typed and
        after a one-shot prompt's action); for other checkpoints the prompt typed (recorded only)."""
        return self.sim.prompt if self.sim.uses_prompt else self.prompt

    # ----------------------------------------------------------------------------- commands
    def apply(self, c) -> None:
        if isinstance(c, cmd.Push):
            yaw = heading(self.pose.body_quat[0])
            direction = c.direction_deg + (np.degrees(yaw) if c.relative else 0.0)
            self.sim.push(push_force(direction, c.fraction), c.duration)
            self.pushes += 1
            relative = (direction - np.degrees(yaw)) % 360.0
            self.contacts.set_frame(self.pose.body_pos[0], yaw, self.pose.time, push=(float(relative), c.fraction))
        elif isinstance(c, cmd.Reset):
            self._reset(c.clip)
        elif isinstance(c, cmd.Seek):
            self.sim.reset(None, c.time)
            self._after_reset()
        elif isinstance(c, cmd.Pause):
            self.paused = c.paused
        elif isinstance(c, cmd.Step):
            self._single_steps += 1
        elif isinstance(c, cmd.Speed):
            self.speed = float(np.clip(c.factor, *cmd.SPEEDS))
            self.period = self.sim.dt / self.speed
        elif isinstance(c, cmd.Prompt):
            self._pending_prompt = (c.text, time.perf_counter() + c.settle)
        elif isinstance(c, cmd.UseCheckpoint) and c.name in self.checkpoints and c.name != self.checkpoint:
            self.sim = self._sim(c.name, self.sim.clip)
            self.period = self.sim.dt / self.speed
            if self.sim.uses_prompt and self.prompt:
                self.sim.set_prompt(self.prompt)
            self._after_reset()
        elif isinstance(c, cmd.Record):
            saved = self._record(c.on)
            if c.reply is not None and not c.reply.done():
                c.reply.set_result(saved)
        elif isinstance(c, cmd.ClearContacts):
            self.contacts.clear()
        elif isinstance(c, cmd.Upload):
            try:
                clip, inferred = import_upload(c.filename, c.data, set(self.library.names()))
                self.add_clip(clip)
                self.upload_note = f"{c.filename}: tracking it as **{clip.name}**" + (f" ({inferred})" if inferred else "")
            except (ClipError, ValueError) as e:
                self.upload_note = f"Not added: {e}"
        elif isinstance(c, cmd.AddClip):
            try:
                self.add_clip(c.clip)
                outcome = list(self.sim.clips)
                self._publish()  # the reply's reader sees the session on the new clip, not the last tick's state
            except ValueError as e:
                outcome = e
            if c.reply is not None and not c.reply.done():
                c.reply.set_result(outcome)

    def add_clip(self, clip) -> None:
        """Put ``clip`` in this session's picker (its own copy of the library: other sessions do
        not see it) and switch to it. ValueError when the checkpoint follows only its own clips."""
        if not self.sim.tracks_any:
            raise ValueError(f"{self.checkpoint} follows only its own clips ({', '.join(self.sim.clips)}); switch "
                             "to a checkpoint that tracks any reference (the universal tracker, a tracking policy) "
                             "or start pdp-sandbox --kinematic to play the clip")
        self.library = self.library.copy()
        self.library.add(clip)
        self.uploads += (clip.name,)
        name = self.checkpoint if self.sim.physics else None
        for sim in self._sims.values():
            sim.close()
        self._sims.clear()
        self.sim = self._sim(name, clip.name)
        self.period = self.sim.dt / self.speed
        if self.sim.uses_prompt and self.prompt:
            self.sim.set_prompt(self.prompt)
        self._after_reset()

    def _reset(self, clip: str | None = None) -> None:
        self.sim.reset(clip if clip in self.sim.clips else None)
        self._after_reset()

    def _after_reset(self) -> None:
        self.resets += 1
        self.fallen_since = None
        self.pose = self.sim.pose()
        self.contacts.set_frame(self.pose.body_pos[0], heading(self.pose.body_quat[0]), self.pose.time)

    def _set_prompt(self, text: str) -> None:
        self.prompt = text
        if self.sim.uses_prompt:
            self.sim.set_prompt(text)

    def _record(self, on: bool) -> dict | None:
        """Start, or stop and save, the recording; the summary of the one saved (else None)."""
        if on and self.recorder is None:
            self.recorder = Recorder(checkpoint=self.sim.name, clip=self.sim.clip, dt=self.sim.dt, session=self.id)
        elif not on and self.recorder is not None:
            rec, self.recorder = self.recorder, None
            if rec.steps:
                self.last_recording = self.store.save(rec)
                return self.last_recording
        return None

    # ----------------------------------------------------------------------------- loop
    def tick(self) -> None:
        began = time.perf_counter()
        if self._pending_prompt is not None and time.perf_counter() >= self._pending_prompt[1]:
            self._set_prompt(self._pending_prompt[0])
            self._pending_prompt = None
        start, sim_seconds = self._window
        self._paused_in_window |= self.paused
        if not self.paused or self._single_steps:
            self._single_steps = max(0, self._single_steps - 1)
            force = self.sim.push_force()  # what this step applies, recorded with its outcome
            self.stage_ms = self.sim.step()
            self.steps += 1
            sim_seconds += self.sim.dt
            self.pose = self.sim.pose()
            self.contacts.update(self.pose.contacts, self.pose.time)
            if self.recorder is not None:
                p = self.pose
                self.recorder.add(time=p.time, qpos=p.qpos, qvel=p.qvel, action=self.sim.targets(),
                                  contacts=p.contacts, push_force=force, prompt=self.prompt_in_effect)
            self._check_fall()
        if self.view is not None:
            t0 = time.perf_counter()
            self.view.draw(self)
            self.stage_ms = {**self.stage_ms, "scene": 1e3 * (time.perf_counter() - t0)}
        now = time.perf_counter()
        if now - start > 1.0:
            self.rtf = sim_seconds / (now - start)
            # Paused (or single-stepping) on purpose is not behind; at half speed, 0.5 is on time.
            self.behind = not self._paused_in_window and self.rtf < self.config.behind_below * self.speed
            self._paused_in_window = False
            start, sim_seconds = now, 0.0
        self._window = (start, sim_seconds)
        self.stage_ms = {**self.stage_ms, "tick": 1e3 * (time.perf_counter() - began)}  # the whole tick but its publishing
        self._publish()

    def _check_fall(self) -> None:
        if not self.pose.fallen:
            self.fallen_since = None
            return
        now = time.perf_counter()
        self.fallen_since = self.fallen_since or now
        if self.config.fall_reset_s > 0 and now - self.fallen_since > self.config.fall_reset_s:
            self._reset(None)

    def stop(self) -> None:
        """Stop the thread; a recording in progress is saved (and a stop still queued hears of it)."""
        super().stop()
        if self._closed.is_set():
            return
        self._closed.set()
        saved = self._record(False)
        while not self.commands.empty():
            c = self.commands.get_nowait()
            if isinstance(c, cmd.Record) and c.reply is not None and not c.reply.done():
                c.reply.set_result(saved if not c.on else None)
        for sim in {id(s): s for s in [*self._sims.values(), self.sim]}.values():
            sim.close()

    @property
    def closed(self) -> bool:
        return self._closed.is_set()

    # ----------------------------------------------------------------------------- state
    def _publish(self) -> None:
        p = self.pose
        self.publish({
            "session": self.id, "mode": "physics" if self.sim.physics else "kinematic",
            "checkpoint": self.checkpoint, "checkpoints": list(self.checkpoints),
            "clip": self.sim.clip, "clips": list(self.sim.clips), "duration": self.sim.duration,
            "time": p.time, "clip_time": p.clip_time, "paused": self.paused, "speed": self.speed,
            "real_time_factor": self.rtf, "behind_real_time": self.behind, "policy_ms": self.stage_ms.get("policy", 0.0),
            "stage_ms": dict(self.stage_ms), "control_hz": 1.0 / self.sim.dt, "steps": self.steps,
            "pushing": bool(np.any(p.push_force)), "push_force": p.push_force.tolist(), "pushes": self.pushes,
            "resets": self.resets, "fallen": p.fallen, "prompt": self.prompt_in_effect, "uses_prompt": self.uses_prompt,
            "prompt_taken_as": self.sim.prompt_taken_as,
            "prompt_ambiguous_with": (self.sim.prompt_rivals() or (None,))[0] if self.sim.uses_prompt else None,
            "recording": self.recorder is not None, "recorded_steps": self.recorder.steps if self.recorder else 0,
            "last_recording": self.last_recording,
            # Arrays and functions of this tick's values: lists only when a snapshot is asked for.
            "qpos": p.qpos, "reference_qpos": p.ref_qpos, "body_names": BODY_NAMES_LIST,
            "body_pos": p.body_pos, "reference_body_pos": p.ref_body_pos,
            "contacts": functools.partial(_contacts, tuple(p.contacts)),
            "contacts_since_push": functools.partial(_landings, tuple(self.contacts.points)),
        })


BODY_NAMES_LIST = list(BODY_NAMES)


def _contacts(contacts: tuple) -> list[dict]:
    return [{"foot": f, "pos": pos.tolist()} for f, pos in contacts]


def _landings(points: tuple) -> list[dict]:
    return [{"foot": f, "x": x, "y": y, "t": t} for f, x, y, t in points]


def checkpoint_names(paths: list[str]) -> dict[str, str]:
    """Short unique names (file stems, then parent/stem) for the given checkpoint files."""
    out: dict[str, str] = {}
    for path in paths:
        p = Path(path)
        name = p.stem if p.suffix else p.name
        if name in out:
            name = f"{p.parent.name}/{name}"
        out[name] = str(path)
    return out
